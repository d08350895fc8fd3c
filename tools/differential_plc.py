"""Differential test of the PLC program: `scara_mailbox.il` on the soft PLC against the Python model.

Random command sequences (hypothesis) go into both in lockstep, in virtual time: good and bad
words, out-of-order, repeated and zero sequence numbers, table downloads while a chunk runs,
heartbeats that stop (watchdog), the E-stop circuit, lost pulses, resets. After every scan the
status words of the two are compared:

- exactly: version, fault, ack/done/running/queued sequence numbers, command result, segment
  index, io bits, axis states and errors, and the positions whenever the axes are at rest;
- while the axes move, the positions within one scan's pulses: the program starts a segment (after
  the first) one scan after its boundary, the model exactly on it;
- not at all: the PLC heartbeat D101 (scan count against time/scan).

A write reaches the program at its next scan, so the model gets it at that scan's time, with the
writes between two scans in the program's order (tables, whose busy check is the emulator's and
happens at the write, then inputs and lost pulses, heartbeat and watchdog words, commands); the
model takes a write in before the events due at its instant that the program runs after it.

`python tools/differential_plc.py --examples 2000` runs a long search; the test suite runs a short
one with a fixed seed (tests/test_plc_differential.py).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

import numpy as np
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

from hil.plc.emulator import MailboxMachine
from hil.plc.modbus_server import WriteRefused
from hil.plc.pulses import SegmentTable, pulse_frequencies_hz
from hil.plc.registers import (
    BANKS,
    COMMAND_FIRST,
    FIELDS,
    STATUS_FIRST,
    STATUS_WORDS,
    AxisState,
    Command,
    int32_to_words,
    words_to_int32,
)
from hil.plc.softplc import DEVICE, PROGRAM_PATH, Program, SoftPlc

SCAN_S = 0.001
T0_S = 100.0
# The order in which the program takes in what arrived between two scans. Tables first: whether
# a bank may be written is decided at the write, before the next scan sees any input.
RANK = {"table": 0, "input": 1, "heartbeat": 2, "command": 3}
POSITION = slice(FIELDS["position"].d - STATUS_FIRST, FIELDS["position"].last + 1 - STATUS_FIRST)
HEARTBEAT = FIELDS["plc_heartbeat"].d - STATUS_FIRST
AXIS_STATE = FIELDS["axis_state"].d - STATUS_FIRST
MAX_COUNT = 150  # pulses per segment and axis in the random tables


class Disagreement(AssertionError):
    """The program and the model showed different status words after a scan."""


class Lockstep:
    """The soft PLC and the model side by side, and the PC's bookkeeping, at scan `k`."""

    def __init__(self, program: Program):
        self.program = program
        self.k = 0
        self.plc = SoftPlc(self.program, now_s=T0_S, scan_s=SCAN_S)
        self.model = MailboxMachine(now_s=T0_S, scan_s=SCAN_S)
        self.seq = 0
        self.heartbeat = 0
        self.segment_ms = 0
        self.planned = np.zeros(4, dtype=np.int64)  # where the last accepted START ends
        self.tables: dict[int, SegmentTable] = {}
        self.max_hz = 0
        self.log: list[str] = []
        self._after_start: tuple[int, np.ndarray] | None = None  # (seq, end) of a START not yet answered
        self._commanded_k = -1  # the last scan interval a command was written in
        self._estop_k = -1  # the last scan interval the E-stop circuit changed in
        self._model_inbox: list[tuple[int, int, Callable[[float], None]]] = []  # for the next scan

    @property
    def t_s(self) -> float:
        return T0_S + self.k * SCAN_S

    # ------------------------------------------------------------ the PC's writes

    def _to_model(self, rank: str, fn: Callable[[float], None]) -> None:
        self._model_inbox.append((RANK[rank], len(self._model_inbox), fn))

    def _write(self, d: int, words, rank: str) -> None:
        words = [int(w) & 0xFFFF for w in words]
        try:
            self.plc.write_words("D", d, words, self.t_s)
            ours = None
        except WriteRefused as error:
            ours = error.code
        k = self.k

        def model_write(t_s: float) -> None:
            try:
                self.model.write_words(d, words, t_s)
                theirs = None
            except WriteRefused as error:
                theirs = error.code
            if ours != theirs:
                raise Disagreement(f"scan {k}: write D{d} x{len(words)}: program {ours}, model {theirs}\n"
                                   + "\n".join(self.log[-30:]))
        self._to_model(rank, model_write)

    def apply(self, action: tuple) -> None:
        """One PC action at the current scan time (taken in by the program at its next scan)."""
        kind = action[0]
        if kind in ("arm", "segment_ms", "command", "seq_only") and self._commanded_k == self.k:
            # The program sees the command words as they are at its scan, the model acts on every
            # write: a PC never writes twice between two scans here (over Modbus a request takes longer).
            self.scan()
        if kind == "estop" and self._estop_k == self.k:
            self.scan()  # the E-stop circuit does not open and close again within one scan
        if kind in ("command", "seq_only"):
            self._commanded_k = self.k
        if kind == "estop":
            self._estop_k = self.k
        self.log.append(f"scan {self.k}: {action}")
        if kind == "wait":
            for _ in range(action[1]):
                self.scan()
        elif kind == "beat":
            self.heartbeat = (self.heartbeat + 1) & 0xFFFF
            self._write(FIELDS["pc_heartbeat"].d, [self.heartbeat], "heartbeat")
        elif kind == "arm":
            self._write(FIELDS["heartbeat_timeout_ms"].d, [action[1]], "heartbeat")
        elif kind == "segment_ms":
            self.segment_ms = action[1]
            self._write(FIELDS["segment_ms"].d, [action[1]], "command")
        elif kind == "load":
            self._load(action[1], action[2], action[3])
        elif kind == "command":
            self._command(*action[1:])
        elif kind == "seq_only":
            self.seq = self.seq % 0xFFFF + 1
            self._write(FIELDS["cmd_seq"].d, [self.seq], "command")
        elif kind in ("estop", "vacuum"):
            name = "estop_ok" if kind == "estop" else "vacuum_switch"
            self.plc.set_input(name, action[1], self.t_s)  # type: ignore[arg-type]
            self._to_model("input", lambda t_s: self.model.set_input(name, action[1], t_s))  # type: ignore[arg-type]
        elif kind == "drop":
            self.plc.drop_pulses(action[1], action[2])

            def drop(t_s: float) -> None:
                self.model.advance(t_s, before_rank=0)
                self.model.drop_pulses(action[1], action[2])
            self._to_model("input", drop)

    def _load(self, bank: int, counts: np.ndarray, corrupt: tuple[int, int, int] | None) -> None:
        if self.plc.bits["M"][DEVICE["checking"]]:
            return  # a START's table is being checked: a sound PC does not write tables until it is answered
        segment_ms = self.segment_ms if self.segment_ms in (10, 20) else 10
        frequencies = pulse_frequencies_hz(counts, segment_ms)
        if corrupt is not None:
            row, axis, how = corrupt
            row, axis = row % len(counts), axis % 4
            frequencies[row, axis] = (0, frequencies[row, axis] // 2, 250_000, frequencies[row, axis] * 2 + 1)[how]
        table = SegmentTable(np.zeros(4), counts, frequencies, segment_ms)
        self._write(BANKS[bank].d, table.words(), "table")
        self.tables[bank] = table
        self.max_hz = max(self.max_hz, int(np.abs(frequencies).max()))

    def _command(self, code: int, arg: int, count: int, flags: int, where: str, seq_mode: str) -> None:
        here = words_to_int32(self.plc.d[FIELDS["position"].d : FIELDS["position"].last + 1])
        positions = {"here": here, "planned": self.planned, "off": here + 1}[where]
        if seq_mode == "next":
            self.seq = self.seq % 0xFFFF + 1
            seq = self.seq
        else:
            seq = {"stale": (self.seq - 1) % 0x10000, "zero": 0, "same": self.seq}[seq_mode]
        if code == Command.START and arg in self.tables and count == self.tables[arg].n_segments:
            self._after_start = (seq, positions + self.tables[arg].counts.sum(axis=0))
        self._write(COMMAND_FIRST, [code, arg, count, flags, *int32_to_words(positions), seq], "command")

    # ------------------------------------------------------------ one scan, compared

    def scan(self) -> None:
        """Run the next scan in both and compare their status words."""
        self.k += 1
        for _, _, deliver in sorted(self._model_inbox, key=lambda item: item[:2]):
            deliver(self.t_s)
        self._model_inbox.clear()
        program = self.plc.read_words("D", STATUS_FIRST, STATUS_WORDS, self.t_s)
        model = [int(w) for w in self.model.read_words(STATUS_FIRST, STATUS_WORDS, self.t_s)]
        moving = any(program[AXIS_STATE + a] in (AxisState.DISCRETE_MOTION, AxisState.STOPPING) for a in range(4))
        differ = [i for i in range(STATUS_WORDS) if i != HEARTBEAT and not POSITION.start <= i < POSITION.stop
                  and program[i] != model[i]]
        ours, theirs = words_to_int32(program[POSITION]), words_to_int32(model[POSITION])
        slack = int(np.ceil(self.max_hz * SCAN_S)) + 1 if moving else 0
        if differ or np.any(np.abs(ours - theirs) > slack):
            names = {f.d - STATUS_FIRST + j: f"{f.name}[{j}]" if f.count > 1 else f.name
                     for f in FIELDS.values() if f.writer == "plc" for j in range(f.span)}
            detail = ", ".join(f"{names.get(i, i)} program {program[i]} model {model[i]}" for i in differ)
            if np.any(np.abs(ours - theirs) > slack):
                detail += f"; positions program {ours.tolist()} model {theirs.tolist()} (slack {slack})"
            raise Disagreement(f"after scan {self.k} (t = {self.k} ms): {detail}\n" + "\n".join(self.log[-30:]))
        pending = self._after_start
        if pending is not None and program[FIELDS["ack_seq"].d - STATUS_FIRST] == pending[0]:
            if program[FIELDS["cmd_result"].d - STATUS_FIRST] == 0:
                self.planned = pending[1]
            self._after_start = None


# ---------------------------------------------------------------- random PC behaviour

def _tables() -> st.SearchStrategy:
    rows = st.integers(1, 5)
    return rows.flatmap(lambda n: st.lists(
        st.lists(st.integers(-MAX_COUNT, MAX_COUNT) | st.just(0), min_size=4, max_size=4), min_size=n, max_size=n,
    )).map(lambda rows: np.array(rows, dtype=np.int64))


def actions() -> st.SearchStrategy:
    """One PC action: mostly sound ones, with bad words, odd sequence numbers and faults mixed in."""
    good_start = st.tuples(st.just("command"), st.just(int(Command.START)), st.sampled_from([0, 1]),
                           st.integers(1, 5), st.sampled_from([0, 0, 1, 4, 8, 5, 9]),
                           st.sampled_from(["here", "planned"]),
                           st.just("next"))
    odd_command = st.tuples(
        st.just("command"),
        st.sampled_from([int(c) for c in Command] + [0, 9]),
        st.sampled_from([0, 1, 2, 0x8000, 0xFFFF]),
        st.sampled_from([0, 1, 3, 181, 0x8000]),
        st.sampled_from([0, 1, 2, 6, 12, 16, 0x8001]),
        st.sampled_from(["here", "planned", "off"]),
        st.sampled_from(["next", "next", "stale", "zero", "same"]),
    )
    return st.one_of(
        st.tuples(st.just("wait"), st.integers(1, 40)),
        st.tuples(st.just("wait"), st.integers(100, 400)),
        st.just(("beat",)),
        st.tuples(st.just("arm"), st.sampled_from([0, 30, 105, 40000])),
        st.tuples(st.just("segment_ms"), st.sampled_from([10, 10, 20, 0, 101])),
        st.tuples(st.just("load"), st.sampled_from([0, 1]), _tables(),
                  st.none() | st.tuples(st.integers(0, 4), st.integers(0, 3), st.integers(0, 3))),
        good_start,
        odd_command,
        st.tuples(st.just("command"), st.sampled_from([int(Command.STOP), int(Command.RESET), int(Command.VALVE)]),
                  st.sampled_from([0, 1]), st.just(0), st.just(0), st.just("here"), st.just("next")),
        st.just(("seq_only",)),
        st.tuples(st.just("estop"), st.booleans()),
        st.tuples(st.just("vacuum"), st.none() | st.booleans()),
        st.tuples(st.just("drop"), st.integers(0, 3), st.integers(-20, 20)),
    )


def sessions() -> st.SearchStrategy:
    """A PC session: declare the axes, set the segment time, then random actions."""
    opening = [("command", int(Command.SET_POSITION), 0, 0, 0, "here", "next"), ("segment_ms", 10), ("wait", 2)]
    return st.lists(actions(), min_size=1, max_size=40).map(lambda rest: opening + rest + [("wait", 300)])


def check_session(session: list[tuple], program: Program) -> Lockstep:
    """Run one session in lockstep; raises Disagreement at the first scan where the two differ."""
    lockstep = Lockstep(program)
    for action in session:
        lockstep.apply(action)
    return lockstep


def run(*, examples: int, seed_value: int, program: Program | None = None) -> None:
    """Search `examples` sessions from `seed_value`; raises Disagreement (shrunk) if the two ever differ."""
    program = program or Program.load(PROGRAM_PATH)

    @seed(seed_value)
    @settings(max_examples=examples, deadline=None, database=None, derandomize=False, report_multiple_bugs=False,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(sessions())
    def property_(session):
        check_session(session, program)

    property_()


def main(argv: list[str] | None = None) -> int:
    """Run the differential search and print a one-line verdict (exit 1 on a disagreement)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=2000, help="random sessions to try (default 2000)")
    parser.add_argument("--seed", type=int, default=14, help="random seed (default 14)")
    parser.add_argument("--program", default=str(PROGRAM_PATH), help="instruction list to test")
    args = parser.parse_args(argv)
    try:
        run(examples=args.examples, seed_value=args.seed, program=Program.load(args.program))
    except Disagreement as error:
        print(f"differential_plc: DISAGREE ({args.examples} sessions, seed {args.seed}):\n{error}")
        return 1
    print(f"differential_plc: program and model agree on {args.examples} sessions (seed {args.seed})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
