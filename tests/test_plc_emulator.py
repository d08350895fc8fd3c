"""The mailbox program's semantics in the emulator's machine, driven in virtual time (no network)."""

import numpy as np
import pytest
from pymodbus.constants import ExcCodes

from hil.plc.client import PlcStatus
from hil.plc.emulator import MailboxMachine, WriteRefused
from hil.plc.pulses import SegmentTable, segment_table
from hil.plc.registers import (
    BANKS,
    COMMAND_FIRST,
    FIELDS,
    MAILBOX_VERSION,
    START_CONTINUES,
    STATUS_FIRST,
    STATUS_WORDS,
    AxisState,
    Command,
    CommandResult,
    Fault,
    IoBit,
    int32_to_words,
)

SEGMENT_S = 0.010


class Plc:
    """A MailboxMachine with the PC's side of the mailbox, at a virtual time `t`."""

    def __init__(self, **options):
        self.t = 100.0
        self.machine = MailboxMachine(now_s=self.t, **options)
        self.seq = 0
        self.heartbeat = 0
        self.machine.write_words(FIELDS["segment_ms"].d, [10], self.t)

    def at(self, t: float) -> "Plc":
        self.t = t
        return self

    def status(self) -> PlcStatus:
        return PlcStatus.from_words(self.machine.read_words(STATUS_FIRST, STATUS_WORDS, self.t))

    def command(self, code: Command, *, arg=0, count=0, flags=0, positions=(0, 0, 0, 0)) -> CommandResult:
        self.seq += 1
        words = [int(code), arg, count, flags, *int32_to_words(positions), self.seq]
        self.machine.write_words(COMMAND_FIRST, words, self.t)
        status = self.status()
        for _ in range(400):  # a START queued behind a running chunk is answered after its table check
            if status.ack_seq == self.seq:
                break
            self.t += self.machine.scan_s
            status = self.status()
        assert status.ack_seq == self.seq
        return status.cmd_result

    def beat(self) -> None:
        self.heartbeat += 1
        self.machine.write_words(FIELDS["pc_heartbeat"].d, [self.heartbeat], self.t)

    def arm(self, timeout_ms: int) -> None:
        self.beat()
        self.machine.write_words(FIELDS["heartbeat_timeout_ms"].d, [timeout_ms], self.t)

    def load(self, bank: int, table: SegmentTable) -> None:
        self.machine.write_words(BANKS[bank].d, [int(w) for w in table.words()], self.t)

    def start(self, bank: int, table: SegmentTable, *, continues=False) -> CommandResult:
        self.load(bank, table)
        return self.command(Command.START, arg=bank, count=table.n_segments,
                            flags=START_CONTINUES if continues else 0, positions=table.start_counts)


def ramp_table(start, per_segment, n) -> SegmentTable:
    start = np.asarray(start)
    return segment_table(start, start + np.outer(np.arange(1, n + 1), per_segment), 10)


@pytest.fixture
def plc():
    plc = Plc()
    assert plc.command(Command.SET_POSITION, positions=(1000, 0, 0, 0)) == CommandResult.ACCEPTED
    return plc


def test_power_up_is_disabled_with_version_and_estop_circuit_closed():
    status = Plc().status()
    assert status.version == MAILBOX_VERSION and status.axis_states == (AxisState.DISABLED,) * 4
    assert IoBit.ESTOP_OK in status.io and status.fault == Fault.NONE


def test_start_needs_declared_positions():
    plc = Plc()
    assert plc.start(0, ramp_table([0, 0, 0, 0], [1, 1, 1, 1], 5)) == CommandResult.NOT_READY


def test_segments_run_in_real_time_with_all_axes_started_together(plc):
    table = ramp_table([1000, 0, 0, 0], [90, -45, 9, 0], 10)
    t0 = plc.t
    assert plc.start(0, table) == CommandResult.ACCEPTED
    mid = plc.at(t0 + 0.025).status()
    # Two whole segments, then 5 ms of the third at 10 kHz (90 pulses within its 9 ms window).
    assert mid.positions[0] == 1000 + 2 * 90 + 50
    assert mid.axis_states == (AxisState.DISCRETE_MOTION,) * 4 and mid.segment_index == 2
    end = plc.at(t0 + 0.101).status()
    assert end.positions == (1900, -450, 90, 0)
    assert end.axis_states == (AxisState.STANDSTILL,) * 4 and end.done_seq == plc.seq


def test_start_is_refused_when_the_axes_are_not_where_the_table_starts(plc):
    assert plc.start(0, ramp_table([999, 0, 0, 0], [1, 0, 0, 0], 3)) == CommandResult.POSITION_MISMATCH


def test_a_table_with_a_frequency_over_200_khz_is_refused(plc):
    bad = SegmentTable([1000, 0, 0, 0], [[10, 0, 0, 0]], [[250_000, 0, 0, 0]], 10)
    assert plc.start(0, bad) == CommandResult.BAD_TABLE


def test_a_queued_chunk_starts_at_the_boundary_without_a_gap(plc):
    first = ramp_table([1000, 0, 0, 0], [50, 0, 0, 0], 4)
    second = ramp_table(first.end_counts, [50, 0, 0, 0], 4)
    t0 = plc.t
    assert plc.start(0, first, continues=True) == CommandResult.ACCEPTED
    assert plc.at(t0 + 0.015).start(1, second) == CommandResult.ACCEPTED
    assert IoBit.QUEUED in plc.status().io
    status = plc.at(t0 + 0.045).status()
    # The second chunk began at t0 + 40 ms: 5 ms of its first segment at 5556 Hz.
    assert status.running_seq == plc.seq and status.positions[0] == 1200 + 27
    assert plc.at(t0 + 0.081).status().positions[0] == 1400


def test_a_third_chunk_is_refused_while_one_is_queued(plc):
    first = ramp_table([1000, 0, 0, 0], [5, 0, 0, 0], 10)
    plc.start(0, first, continues=True)
    plc.start(1, ramp_table(first.end_counts, [5, 0, 0, 0], 2))
    assert plc.command(Command.START, arg=0, count=2) == CommandResult.QUEUE_FULL


def test_writing_a_running_bank_is_refused_busy(plc):
    plc.start(0, ramp_table([1000, 0, 0, 0], [5, 0, 0, 0], 10))
    with pytest.raises(WriteRefused) as refused:
        plc.load(0, ramp_table([1000, 0, 0, 0], [5, 0, 0, 0], 1))
    assert refused.value.code == ExcCodes.DEVICE_BUSY
    plc.load(1, ramp_table([1000, 0, 0, 0], [5, 0, 0, 0], 1))


def test_writes_outside_the_writable_words_are_refused(plc):
    for d in (FIELDS["position"].d, FIELDS["version"].d, 200, 4099, 9980):
        with pytest.raises(WriteRefused) as refused:
            plc.machine.write_words(d, [1], plc.t)
        assert refused.value.code == ExcCodes.ILLEGAL_ADDRESS


def test_stop_ramps_down_from_the_last_segment_count(plc):
    table = ramp_table([1000, 0, 0, 0], [100, 0, 0, 0], 50)
    t0 = plc.t
    plc.start(0, table)
    plc.at(t0 + 0.0205).command(Command.STOP)
    assert plc.status().axis_states == (AxisState.STOPPING,) * 4
    final = plc.at(t0 + 0.5).status()
    # Three whole segments (the one in progress finishes), then 90 + 80 + ... + 10 = 450.
    assert final.positions[0] == 1000 + 300 + 450
    assert final.axis_states == (AxisState.STANDSTILL,) * 4 and final.fault == Fault.NONE


def test_watchdog_trips_when_the_heartbeat_stops_and_ramps_the_motion_down(plc):
    plc.arm(105)
    t0 = plc.t
    plc.start(0, ramp_table([1000, 0, 0, 0], [100, 0, 0, 0], 100))
    for k in range(1, 6):
        plc.at(t0 + 0.02 * k).beat()
    last_beat = plc.t
    assert plc.at(last_beat + 0.104).status().fault == Fault.NONE
    tripped = plc.at(last_beat + 0.106).status()
    assert tripped.fault == Fault.WATCHDOG and tripped.axis_states == (AxisState.STOPPING,) * 4
    stopped = plc.at(last_beat + 0.5).status()
    assert stopped.axis_states == (AxisState.ERROR_STOP,) * 4 and stopped.axis_errors == (Fault.WATCHDOG,) * 4
    # Tripped during segment 21 (t0 + 205 ms): it finishes, then the 9-segment ramp from 100.
    assert stopped.positions[0] == 1000 + 21 * 100 + 450


def test_reset_clears_a_latched_fault_to_standstill(plc):
    plc.arm(50)
    plc.at(plc.t + 0.2)
    assert plc.status().axis_states == (AxisState.ERROR_STOP,) * 4
    assert plc.command(Command.START, arg=0, count=1) == CommandResult.NOT_READY
    assert plc.command(Command.RESET) == CommandResult.ACCEPTED
    assert plc.status().axis_states == (AxisState.STANDSTILL,) * 4 and plc.status().fault == Fault.NONE


def test_a_continuing_chunk_with_nothing_queued_is_an_underrun(plc):
    t0 = plc.t
    plc.start(0, ramp_table([1000, 0, 0, 0], [40, 0, 0, 0], 3), continues=True)
    status = plc.at(t0 + 0.5).status()
    assert status.fault == Fault.UNDERRUN and status.axis_states == (AxisState.ERROR_STOP,) * 4
    assert status.positions[0] == 1000 + 120 + (36 + 32 + 28 + 24 + 20 + 16 + 12 + 8 + 4)


def test_a_queued_chunk_that_starts_elsewhere_latches_a_position_mismatch(plc):
    t0 = plc.t
    first = ramp_table([1000, 0, 0, 0], [10, 0, 0, 0], 3)
    plc.start(0, first, continues=True)
    plc.start(1, ramp_table(first.end_counts + [1, 0, 0, 0], [10, 0, 0, 0], 3))
    status = plc.at(t0 + 0.5).status()
    assert status.fault == Fault.POSITION_MISMATCH and status.axis_states == (AxisState.ERROR_STOP,) * 4


def test_estop_stops_at_once_and_forgets_the_positions(plc):
    t0 = plc.t
    plc.start(0, ramp_table([1000, 0, 0, 0], [90, 0, 0, 0], 50))
    plc.machine.set_input("estop_ok", False, t0 + 0.0305)
    frozen = plc.at(t0 + 0.0305).status().positions[0]
    status = plc.at(t0 + 1.0).status()
    assert status.positions[0] == frozen and status.fault == Fault.ESTOP and IoBit.ESTOP_OK not in status.io
    assert plc.command(Command.RESET) == CommandResult.NOT_READY
    plc.machine.set_input("estop_ok", True, plc.t)
    assert plc.command(Command.RESET) == CommandResult.ACCEPTED
    assert plc.status().axis_states == (AxisState.DISABLED,) * 4


def test_vacuum_switch_follows_the_valve_after_its_delay(plc):
    t0 = plc.t
    assert plc.command(Command.VALVE, arg=1) == CommandResult.ACCEPTED
    status = plc.at(t0 + 0.01).status()
    assert status.valve and not status.vacuum
    assert plc.at(t0 + 0.06).status().vacuum
    assert plc.machine.bits["Y"][8] and plc.machine.bits["X"][8]


def test_an_unknown_command_code_is_answered_as_such(plc):
    assert plc.command(99) == CommandResult.UNKNOWN_COMMAND
