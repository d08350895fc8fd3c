"""The shipped PLC program (on the soft PLC) and the Python mailbox model agree, scan by scan.

Random PC sessions from tools/differential_plc.py, a fixed seed and number of examples here;
`python tools/differential_plc.py --examples 2000` searches further."""

import pytest
from softplc_pc import program_path

from hil.plc.softplc import Program
from toolbox import load_tool

differential = load_tool("differential_plc")
FIELD_START_COUNT = 128  # D128, the start count the PLC latches (checked against the map below)


def test_program_and_model_agree_on_random_sessions():
    differential.run(examples=60, seed_value=14, program=Program.load(program_path()))


@pytest.mark.parametrize("session", [
    [("wait", 3), ("arm", 30), ("command", 1, 0, 1, 0, "here", "next"), ("wait", 60)],
    [("segment_ms", 10), ("load", 0, [[90, -45, 9, 0]] * 3, None), ("command", 1, 0, 3, 1, "here", "next"),
     ("wait", 5), ("command", 2, 0, 0, 0, "here", "next"), ("wait", 200)],
    [("command", 5, 1, 0, 0, "here", "next"), ("wait", 1), ("command", 5, 0, 0, 0, "here", "next"), ("wait", 80)],
    [("arm", 30), ("command", 1, 1, 3, 0, "here", "next"), ("wait", 1), ("command", 1, 0, 1, 0, "here", "next"),
     ("wait", 60)],
    [("command", 1, 0, 1, 0, "here", "next"), ("wait", 1), ("command", 1, 1, 1, 0, "here", "next"), ("wait", 1),
     ("command", 1, 0, 1, 0, "here", "next"), ("wait", 60)],
], ids=["watchdog_armed_late", "underrun_stopped", "valve_toggled_within_the_delay", "fault_drops_the_queue",
        "command_written_while_a_start_is_checked"])
def test_program_and_model_agree_on_sessions_that_once_disagreed(session):
    import numpy as np

    opening = [("command", 4, 0, 0, 0, "here", "next"), ("segment_ms", 10), ("wait", 2)]
    fixed = [(a[0], a[1], np.array(a[2]), a[3]) if a[0] == "load" else a for a in session]
    differential.check_session(opening + fixed, Program.load(program_path()))


@pytest.mark.parametrize("flags", [(9, 4), (8, 0), (5, 8)], ids=["on_then_off", "on_at_rest", "off_then_on"])
def test_program_and_model_switch_the_valve_on_the_scan_a_flagged_chunk_starts(flags):
    """A chunk flagged for the valve, started at rest (optionally continuing into a queued one flagged too)."""
    import numpy as np

    first, second = flags
    session = [("command", 4, 0, 0, 0, "here", "next"), ("segment_ms", 10), ("wait", 2),
               ("load", 0, np.array([[40, -20, 5, 0]] * 3), None),
               ("command", 1, 0, 3, first, "here", "next"), ("wait", 3)]
    if first & 1:
        session += [("load", 1, np.array([[40, -20, 5, 0]] * 2), None), ("command", 1, 1, 2, second, "planned", "next")]
    differential.check_session(session + [("wait", 120)], Program.load(program_path()))


class _EncoderLockstep(differential.Lockstep):
    """The lockstep with the belt encoder's input too: counts fed, or a steady rate, reach both models."""

    def apply(self, action: tuple) -> None:
        if action[0] not in ("encoder", "belt_rate"):
            super().apply(action)
            return
        self.log.append(f"scan {self.k}: {action}")
        fed_s = self.t_s
        if action[0] == "encoder":
            self.plc.count_encoder(action[1], fed_s)
            self._to_model("input", lambda t_s: self.model.count_encoder(action[1], t_s))
        else:
            # Both count from the same instant: a rate is time, not a step the next scan takes in.
            self.plc.run_encoder(action[1], fed_s)
            self._to_model("input", lambda t_s: self.model.run_encoder(action[1], fed_s))


def test_program_and_model_agree_on_the_belt_count_through_a_move():
    import numpy as np

    rng = np.random.default_rng(21)
    session = [("command", 4, 0, 0, 0, "here", "next"), ("segment_ms", 10), ("wait", 2),
               ("load", 0, np.array([[90, -45, 9, 0]] * 3), None), ("command", 1, 0, 3, 0, "here", "next")]
    for _ in range(120):
        kind = rng.integers(3)
        if kind == 0:
            session.append(("encoder", int(rng.integers(-(2**31), 2**31))))
        elif kind == 1:
            session.append(("belt_rate", float(rng.choice([0.0, 3000.0, -6000.0, 123.4]))))
        session.append(("wait", int(rng.integers(1, 6))))
    lockstep = _EncoderLockstep(Program.load(program_path()))
    for action in session + [("wait", 50)]:
        lockstep.apply(action)


class _StartAtCountLockstep(_EncoderLockstep):
    """The encoder lockstep with a START's belt count target (written before the command, as the client does)."""

    def apply(self, action: tuple) -> None:
        if action[0] != "target":
            super().apply(action)
            return
        from hil.plc.registers import FIELDS, int32_to_words

        self.log.append(f"scan {self.k}: {action}")
        target = (action[1] + 2**31) % 2**32 - 2**31
        self._write(FIELDS["cmd_start_count"].d, int32_to_words([target]), "heartbeat")


def _at_count_session(rng, start_count: int, feeds) -> list[tuple]:
    import numpy as np

    session = [("command", 4, 0, 0, 0, "here", "next"), ("segment_ms", 10), ("wait", 2),
               ("load", 0, np.array([[90, -45, 9, 0]] * 3), None), ("load", 1, np.array([[30, 0, -6, 0]] * 2), None),
               ("encoder", start_count), ("wait", 2), ("target", start_count + 400), ("wait", 1),
               ("command", 1, 0, 3, 3, "here", "next"), ("wait", 3),
               ("command", 1, 1, 2, 2, "planned", "next"), ("wait", 3),  # an at-count START while one waits
               ("command", 1, 1, 2, 0, "planned", "next")]  # queued behind the waiting chunk
    for kind in feeds:
        session.append(("wait", int(rng.integers(1, 4))))
        if kind == "feed":
            session.append(("encoder", int(rng.integers(0, 60))))
        else:
            session.append(("belt_rate", float(rng.choice([0.0, 3000.0, 6000.0, 12345.6]))))
    return session + [("wait", 80)]


@pytest.mark.parametrize("start_count", [0, 2**31 - 150, -(2**31) + 5], ids=["zero", "across_the_wrap", "bottom"])
def test_program_and_model_start_a_chunk_on_the_same_scan_at_its_belt_count(start_count):
    import numpy as np

    rng = np.random.default_rng(start_count % 1000)
    feeds = [("feed" if rng.random() < 0.7 else "rate") for _ in range(40)]
    lockstep = _StartAtCountLockstep(Program.load(program_path()))
    for action in _at_count_session(rng, start_count, feeds):
        lockstep.apply(action)
    from hil.plc.registers import FIELDS

    assert FIELDS["start_count"].d == FIELD_START_COUNT
    latched = lockstep.plc.d[FIELD_START_COUNT] | lockstep.plc.d[FIELD_START_COUNT + 1] << 16
    assert (latched - start_count - 400) % 2**32 < 2**31  # the chunk started, at or past its count


@pytest.mark.parametrize("ahead", [400, 0, -50], ids=["count_after_the_boundary", "count_at_the_boundary",
                                                     "count_passed_before_the_boundary"])
def test_program_and_model_start_a_queued_chunk_on_its_count_once_the_chunk_ahead_has_ended(ahead):
    """A START at a belt count queued behind a running chunk: from that chunk's end it waits for its count, and
    starts on the scan the counter reaches it (the scan after the boundary when it has already)."""
    import numpy as np

    session = [("command", 4, 0, 0, 0, "here", "next"), ("segment_ms", 10), ("wait", 2),
               ("load", 0, np.array([[90, -45, 9, 0]] * 3), None), ("load", 1, np.array([[30, 0, -6, 0]] * 2), None),
               ("encoder", 1000), ("wait", 2), ("command", 1, 0, 3, 0, "here", "next"), ("wait", 2),
               ("target", 1000 + ahead), ("wait", 1), ("command", 1, 1, 2, 2, "planned", "next")]
    for _ in range(30):
        session += [("wait", 3), ("encoder", 25)]
    lockstep = _StartAtCountLockstep(Program.load(program_path()))
    for action in session + [("wait", 60)]:
        lockstep.apply(action)
    from hil.plc.registers import FIELDS

    latched = lockstep.plc.d[FIELD_START_COUNT] | lockstep.plc.d[FIELD_START_COUNT + 1] << 16
    status = lockstep.plc.d[FIELDS["done_seq"].d]
    assert status == lockstep.seq  # the queued chunk ran to its end
    assert latched - (1000 + ahead) >= 0  # never before its count
    if ahead > 0:
        assert latched - (1000 + ahead) < 25  # on the feed that reached it


@pytest.mark.parametrize("ending", [("command", 2, 0, 0, 0, "here", "next"), ("arm", 30), ("estop", False)],
                         ids=["stop", "watchdog", "estop"])
def test_program_and_model_cancel_a_chunk_waiting_for_its_count_alike(ending):
    import numpy as np

    session = [("command", 4, 0, 0, 0, "here", "next"), ("segment_ms", 10), ("wait", 2),
               ("load", 0, np.array([[90, -45, 9, 0]] * 3), None), ("target", 100), ("wait", 1),
               ("command", 1, 0, 3, 2, "here", "next"), ("wait", 5), ("encoder", 60), ("wait", 3), ending,
               ("wait", 60), ("encoder", 60), ("wait", 20), ("command", 3, 0, 0, 0, "here", "next"), ("wait", 5)]
    lockstep = _StartAtCountLockstep(Program.load(program_path()))
    for action in session:
        lockstep.apply(action)
