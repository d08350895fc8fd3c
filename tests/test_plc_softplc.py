"""The soft PLC: DVP-SV2 instruction semantics, and the shipped mailbox program executed by it."""

import numpy as np
import pytest
from pymodbus.constants import ExcCodes
from softplc_pc import Pc, ramp_table

from hil.plc.modbus_server import WriteRefused
from hil.plc.pulses import SegmentTable
from hil.plc.registers import (
    BANK_SEGMENTS,
    FIELDS,
    MAILBOX_VERSION,
    PULSE_WINDOW,
    START_VALVE_OFF,
    START_VALVE_ON,
    AxisState,
    Command,
    CommandResult,
    Fault,
    IoBit,
)
from hil.plc.softplc import Program, ProgramError, SoftPlc, timer_resolution_s

# ---------------------------------------------------------------- instruction semantics


def run(text: str, *, scans: int = 1, scan_s: float = 0.001, setup=None) -> SoftPlc:
    """A soft PLC running `text` (FEND appended) for `scans` scans; `setup(plc)` runs before the second scan."""
    plc = SoftPlc(Program.parse(text + "\nFEND\n"), now_s=0.0, scan_s=scan_s)
    if setup is not None:
        setup(plc)
    plc.advance((scans - 1) * scan_s)
    return plc


def test_compare_contacts_are_signed_16_bit():
    plc = run("LD M1000\nMOV HFFFF D0\nLD> D0 K1\nOUT M0\nLD< D0 K0\nOUT M1")
    assert plc.bits["M"][0:2] == [False, True]


def test_32_bit_compare_reads_the_low_word_first():
    plc = run("LD M1000\nMOV K0 D0\nMOV K1 D1\nDLD= D0 K65536\nOUT M0\nLD= D0 K0\nOUT M1")
    assert plc.bits["M"][0:2] == [True, True]


def test_mul_writes_a_32_bit_product_and_dmul_a_64_bit_one():
    plc = run("LD M1000\nMUL K300 K-300 D0\nDMOV K100000 D10\nDMUL D10 D10 D20")
    assert plc.d[0] | plc.d[1] << 16 == (-90000) & 0xFFFFFFFF
    assert sum(plc.d[20 + k] << (16 * k) for k in range(4)) == 10**10


def test_ddiv_truncates_toward_zero_and_keeps_the_remainder():
    plc = run("LD M1000\nDMOV K-7 D0\nDDIV D0 K2 D10")
    assert plc._get32(10) == -3 and plc._get32(12) == -1


def test_index_registers_offset_the_device_number():
    plc = run("LD M1000\nMOV K4 E0\nDMOV K123456 D104\nDMOV D100E0 D0\nADD E0 K2 E0")
    assert plc._get32(0) == 123456 and plc.e[0] == 6


def test_cj_skips_and_call_returns_with_the_contact_result_restored():
    plc = run("LD M1000\nCJ P1\nSET M0\nP1\nLD M1000\nCALL P2\nOUT M1\nFEND\nP2\nLDI M1000\nSET M2\nSRET")
    assert plc.bits["M"][0:3] == [False, True, False]


def test_for_next_runs_its_body_the_given_number_of_times():
    plc = run("LD M1000\nMOV K0 D0\nFOR K5\nLD M1000\nINC D0\nNEXT")
    assert plc.d[0] == 5


def test_m1002_is_on_in_the_first_scan_only():
    plc = run("LD M1002\nINC D0\nLD M1000\nINC D1", scans=5)
    assert (plc.d[0], plc.d[1]) == (1, 5)


def test_rising_edge_contact_is_on_for_one_scan():
    def press(plc):
        plc.bits["X"][0] = True

    plc = run("LDP X0\nINC D0", scans=5, setup=press)
    assert plc.d[0] == 1


@pytest.mark.parametrize("number, resolution_s, retentive",
                         [(0, 0.1, False), (200, 0.01, False), (240, 0.01, True), (246, 0.001, True),
                          (250, 0.1, True)])
def test_timer_resolution_follows_its_number(number, resolution_s, retentive):
    assert timer_resolution_s(number) == (resolution_s, retentive)


def test_a_1_ms_timer_counts_scan_time_and_a_100_ms_one_counts_tenths():
    plc = run("LD M1000\nTMR T246 K32767\nTMR T250 K32767", scans=251)
    assert (plc.t_value[246], plc.t_value[250]) == (250, 2)


def test_a_general_timer_resets_when_its_contact_opens_and_an_accumulative_one_holds():
    plc = SoftPlc(Program.parse("LD X0\nTMR T200 K1000\nTMR T246 K1000\nFEND"), now_s=0.0)
    plc.bits["X"][0] = True  # seen from the scan at 1 ms
    plc.advance(0.051)
    plc.bits["X"][0] = False
    plc.advance(0.06)
    assert (plc.t_value[200], plc.t_value[246]) == (0, 50)


def test_ddrvi_sends_its_pulses_at_its_frequency_and_flags_completion():
    plc = SoftPlc(Program.parse("LD X0\nDDRVI K-100 K10000 Y2 Y3\nFEND"), now_s=0.0)
    plc.bits["X"][0] = True
    plc.advance(0.005)  # started by the scan at 1 ms
    assert plc._get32(1336) == -40 and not plc.bits["M"][1030] and plc.bits["Y"][3]
    plc.advance(0.011)
    assert plc._get32(1336) == -100 and plc.bits["M"][1030]


def test_ddrvi_starts_again_only_after_its_drive_contact_was_off():
    plc = SoftPlc(Program.parse("LD X0\nDDRVI K10 K10000 Y0 Y1\nFEND"), now_s=0.0)
    plc.bits["X"][0] = True
    plc.advance(0.005)
    assert plc._get32(1030) == 10
    plc.advance(0.010)
    assert plc._get32(1030) == 10, "holding the contact on must not start another train"
    plc.bits["X"][0] = False
    plc.advance(0.011)
    assert not plc.bits["M"][1029], "the completion flag clears with the contact"
    plc.bits["X"][0] = True
    plc.advance(0.020)
    assert plc._get32(1030) == 20


def test_an_unknown_instruction_is_a_program_error_naming_the_line():
    with pytest.raises(ProgramError, match=r"<program>:2: FROB D0"):
        SoftPlc(Program.parse("LD M1000\nFROB D0\nFEND"), now_s=0.0)


def test_every_executed_instruction_adds_to_the_scan_time_estimate():
    short = run("LD M1000\nMOV K1 D0", scans=2)
    long = run("LD M1000\n" + "MOV K1 D0\n" * 100, scans=2)
    assert long.last_scan_us - short.last_scan_us == pytest.approx(99 * 3.4)


# ---------------------------------------------------------------- the mailbox program


@pytest.fixture
def pc():
    pc = Pc()
    assert pc.command(Command.SET_POSITION, positions=(1000, 0, 0, 0)) == CommandResult.ACCEPTED
    return pc


def test_power_up_shows_the_programs_version_disabled_axes_and_a_closed_estop_circuit():
    status = Pc().status()
    assert status.version == MAILBOX_VERSION and status.axis_states == (AxisState.DISABLED,) * 4
    assert IoBit.ESTOP_OK in status.io and status.fault == Fault.NONE


def test_the_plc_heartbeat_counts_scans():
    pc = Pc()
    before = pc.status().plc_heartbeat
    assert pc.wait(0.0505).status().plc_heartbeat - before == 50


def test_start_needs_declared_positions():
    assert Pc().start(0, ramp_table([0, 0, 0, 0], [1, 1, 1, 1], 5)) == CommandResult.NOT_READY


def test_every_segment_sends_its_pulses_on_time(pc):
    # The program before this fix failed here: P21 turned the drives off and P20 on again in the same
    # scan, so no DDRVI saw its contact go off and only segment 0 ever moved.
    table = ramp_table([1000, 0, 0, 0], [90, -45, 9, 0], 10)
    assert pc.start(0, table) == CommandResult.ACCEPTED
    t0 = pc.t  # the scan that started segment 0
    for k in range(1, 10):
        # Segment k starts one scan after its boundary and sends its pulses within 9 ms.
        assert pc.at(t0 + k * 0.010 + 0.0005).status().positions[0] == 1000 + 90 * k
    end = pc.at(t0 + 0.1005).status()
    assert end.positions == (1900, -450, 90, 0)
    assert end.axis_states == (AxisState.STANDSTILL,) * 4 and end.done_seq == pc.seq


def test_a_segment_lasts_its_segment_time(pc):
    # Fails with the segment clock on T250, a 100 ms timer on the SV2: a 10 ms segment took 100 ms.
    assert pc.start(0, ramp_table([1000, 0, 0, 0], [10, 0, 0, 0], 3)) == CommandResult.ACCEPTED
    t0 = pc.t
    assert pc.at(t0 + 0.0295).status().running_seq == pc.seq
    assert pc.at(t0 + 0.0305).status().axis_states == (AxisState.STANDSTILL,) * 4


def test_a_bank_number_with_the_sign_bit_set_is_a_bad_argument(pc):
    # The program before this fix failed here: `LD> D134 K1` is a signed compare, so 0xFFFF (-1) passed
    # and the bank start came out as 4100 + 3000 x -1 = D1100, inside the special registers.
    pc.load(0, ramp_table([1000, 0, 0, 0], [10, 0, 0, 0], 1))
    assert pc.command(Command.START, arg=0xFFFF, count=1, positions=(1000, 0, 0, 0)) == CommandResult.BAD_ARGUMENT


def test_flags_with_the_sign_bit_set_are_a_bad_argument(pc):
    # The program before this fix failed here: `OR> D136 K1` let 0x8000-0xFFFF through.
    pc.load(0, ramp_table([1000, 0, 0, 0], [10, 0, 0, 0], 1))
    result = pc.command(Command.START, arg=0, count=1, flags=0x8001, positions=(1000, 0, 0, 0))
    assert result == CommandResult.BAD_ARGUMENT


def test_a_watchdog_time_of_32768_ms_or_more_does_not_trip_at_once(pc):
    # The program before this fix failed here: 40000 reads as -25536, and `AND> T251 D131` tripped at the first scan.
    pc.arm(40000)
    assert pc.wait(1.0).status().fault == Fault.NONE


def test_a_watchdog_time_above_the_timer_range_trips_at_the_timers_longest_time():
    pc = Pc()
    pc.arm(40000)
    t0 = pc.t
    assert pc.at(t0 + 32.766).status().fault == Fault.NONE
    assert pc.at(t0 + 32.769).status().fault == Fault.WATCHDOG


def test_the_longest_watchdog_time_the_timer_counts_trips():
    # The program before this fix failed here: the timer stops at 32767, so `T > 32767` never came true.
    pc = Pc()
    pc.arm(32767)
    t0 = pc.t
    assert pc.at(t0 + 32.769).status().fault == Fault.WATCHDOG


def test_the_watchdog_trips_when_the_heartbeat_stops_and_ramps_the_motion_down(pc):
    assert pc.start(0, ramp_table([1000, 0, 0, 0], [100, 0, 0, 0], 100)) == CommandResult.ACCEPTED
    t0 = pc.t
    pc.arm(105)
    for k in range(1, 6):
        pc.at(t0 + 0.02 * k).beat()
    last_beat = pc.t
    assert pc.at(last_beat + 0.1045).status().fault == Fault.NONE
    tripped = pc.at(last_beat + 0.1065).status()
    assert tripped.fault == Fault.WATCHDOG and tripped.axis_states == (AxisState.STOPPING,) * 4
    stopped = pc.at(last_beat + 0.5).status()
    assert stopped.axis_states == (AxisState.ERROR_STOP,) * 4 and stopped.axis_errors == (Fault.WATCHDOG,) * 4
    # Tripped in segment 20: it finishes, then the 9-segment ramp from 100 (450 pulses).
    assert stopped.positions[0] == 1000 + 21 * 100 + 450


def test_an_older_sequence_number_is_not_acted_on(pc):
    # The program before this fix failed here: any change of D145 ran the command words again.
    seq = pc.seq
    pc.send(Command.VALVE, arg=1, seq=seq - 1)
    assert pc.acked(seq - 1, within_s=0.05) is None
    assert pc.status().ack_seq == seq and not pc.status().valve


def test_sequence_number_zero_is_never_a_command(pc):
    pc.send(Command.VALVE, arg=1, seq=0)
    assert pc.acked(0, within_s=0.05) is None and not pc.status().valve


def test_a_new_sequence_number_alone_does_not_rerun_the_last_command_words(pc):
    # The program before this fix failed here: writing only D145 ran the words still in D133-D144 again.
    assert pc.command(Command.VALVE, arg=1) == CommandResult.ACCEPTED
    assert pc.command(Command.VALVE, arg=0) == CommandResult.ACCEPTED
    pc.seq += 1
    pc.write(FIELDS["cmd_seq"].d, [pc.seq])
    status = pc.acked(pc.seq)
    assert status is not None and status.cmd_result == CommandResult.UNKNOWN_COMMAND
    assert not status.valve


def test_sequence_numbers_wrap_from_65535_to_1(pc):
    for seq in (30000, 60000, 0xFFFF):
        pc.seq = seq - 1
        assert pc.command(Command.VALVE, arg=1) == CommandResult.ACCEPTED
    assert pc.command(Command.VALVE, arg=0) == CommandResult.ACCEPTED
    assert pc.seq == 1 and not pc.status().valve


def test_a_queued_chunk_keeps_the_schedule_of_the_one_before(pc):
    # The program before this fix failed here: the switch restarted the segment clock in the scan
    # after the boundary, so every chunk shifted the schedule by a scan.
    first = ramp_table([1000, 0, 0, 0], [50, 0, 0, 0], 4)
    second = ramp_table(first.end_counts, [50, 0, 0, 0], 4)
    third = ramp_table(second.end_counts, [50, 0, 0, 0], 4)
    assert pc.start(0, first, continues=True) == CommandResult.ACCEPTED
    t0 = pc.t
    assert pc.start(1, second, continues=True) == CommandResult.ACCEPTED
    assert IoBit.QUEUED in pc.status().io
    pc.at(t0 + 0.045)
    assert pc.start(0, third) == CommandResult.ACCEPTED
    assert pc.at(t0 + 0.1195).status().running_seq == pc.seq
    end = pc.at(t0 + 0.1205).status()
    assert end.positions[0] == 1600 and end.axis_states == (AxisState.STANDSTILL,) * 4


def test_a_chunk_flagged_for_the_valve_switches_it_as_it_starts_and_a_queued_one_on_its_boundary(pc):
    """A grasp or a release chained behind a motion: the valve switches on the scan its chunk takes over, with
    no command at the boundary."""
    first = ramp_table([1000, 0, 0, 0], [50, 0, 0, 0], 4)
    assert pc.start(0, first, continues=True, valve=True) == CommandResult.ACCEPTED
    t0 = pc.t
    assert pc.status().valve
    assert pc.start(1, ramp_table(first.end_counts, [0, 0, 0, 0], 3), valve=False) == CommandResult.ACCEPTED
    before, after = pc.at(t0 + 0.0395).status(), pc.at(t0 + 0.0405).status()
    assert before.valve and before.running_seq == pc.seq - 1
    assert not after.valve and after.running_seq == pc.seq
    assert not pc.plc.bits["Y"][8]


def test_a_start_flagged_valve_on_and_off_is_a_bad_argument_and_switches_nothing(pc):
    table = ramp_table([1000, 0, 0, 0], [5, 0, 0, 0], 2)
    pc.load(0, table)
    result = pc.command(Command.START, arg=0, count=2, flags=START_VALVE_ON | START_VALVE_OFF,
                        positions=table.start_counts)
    assert result == CommandResult.BAD_ARGUMENT
    assert not pc.status().valve and pc.status().axis_states == (AxisState.STANDSTILL,) * 4


def test_a_third_chunk_is_refused_while_one_is_queued(pc):
    first = ramp_table([1000, 0, 0, 0], [5, 0, 0, 0], 10)
    pc.start(0, first, continues=True)
    pc.start(1, ramp_table(first.end_counts, [5, 0, 0, 0], 2))
    assert pc.command(Command.START, arg=0, count=2) == CommandResult.QUEUE_FULL


def test_start_is_refused_when_the_axes_are_not_where_the_table_starts(pc):
    assert pc.start(0, ramp_table([999, 0, 0, 0], [1, 0, 0, 0], 3)) == CommandResult.POSITION_MISMATCH


@pytest.mark.parametrize("count, frequency_hz", [(10, 250_000), (-(2**31), 1000), (100, 1000), (0, 5)],
                         ids=["over_200_khz", "int32_min_count", "too_slow", "frequency_without_count"])
def test_a_table_the_pulse_outputs_cannot_run_is_a_bad_table(pc, count, frequency_hz):
    bad = SegmentTable([1000, 0, 0, 0], [[count, 0, 0, 0]], [[frequency_hz, 0, 0, 0]], 10)
    assert pc.start(0, bad) == CommandResult.BAD_TABLE


def test_stop_ramps_down_from_the_last_segment_count(pc):
    assert pc.start(0, ramp_table([1000, 0, 0, 0], [100, 0, 0, 0], 50)) == CommandResult.ACCEPTED
    t0 = pc.t
    pc.at(t0 + 0.0205)
    assert pc.command(Command.STOP) == CommandResult.ACCEPTED
    assert pc.status().axis_states == (AxisState.STOPPING,) * 4
    final = pc.at(t0 + 0.5).status()
    assert final.positions[0] == 1000 + 300 + 450
    assert final.axis_states == (AxisState.STANDSTILL,) * 4 and final.fault == Fault.NONE


def test_a_stop_ramp_ends_with_its_last_segment_that_moves(pc):
    # From 5 pulses: 4, 4, 3, 3, 2, 2, 1, 1, then nothing left: eight ramp segments, as the model does.
    assert pc.start(0, ramp_table([1000, 0, 0, 0], [5, 0, 0, 0], 50)) == CommandResult.ACCEPTED
    t0 = pc.t
    pc.at(t0 + 0.0055)
    assert pc.command(Command.STOP) == CommandResult.ACCEPTED
    assert pc.at(t0 + 0.0895).status().axis_states == (AxisState.STOPPING,) * 4
    final = pc.at(t0 + 0.0905).status()
    assert final.axis_states == (AxisState.STANDSTILL,) * 4 and final.positions[0] == 1000 + 5 + 20


def test_a_continuing_chunk_with_nothing_queued_is_an_underrun(pc):
    pc.start(0, ramp_table([1000, 0, 0, 0], [40, 0, 0, 0], 3), continues=True)
    status = pc.wait(0.5).status()
    assert status.fault == Fault.UNDERRUN and status.axis_states == (AxisState.ERROR_STOP,) * 4
    assert status.positions[0] == 1000 + 120 + (36 + 32 + 28 + 24 + 20 + 16 + 12 + 8 + 4)


def test_a_queued_chunk_that_starts_elsewhere_latches_a_position_mismatch(pc):
    first = ramp_table([1000, 0, 0, 0], [10, 0, 0, 0], 3)
    pc.start(0, first, continues=True)
    pc.start(1, ramp_table(first.end_counts + [1, 0, 0, 0], [10, 0, 0, 0], 3))
    status = pc.wait(0.5).status()
    assert status.fault == Fault.POSITION_MISMATCH and status.axis_states == (AxisState.ERROR_STOP,) * 4


def test_reset_clears_a_latched_fault_to_standstill(pc):
    pc.arm(50)
    pc.wait(0.2)
    assert pc.status().axis_states == (AxisState.ERROR_STOP,) * 4
    assert pc.command(Command.START, arg=0, count=1) == CommandResult.NOT_READY
    assert pc.command(Command.RESET) == CommandResult.ACCEPTED
    assert pc.status().axis_states == (AxisState.STANDSTILL,) * 4 and pc.status().fault == Fault.NONE


def test_estop_stops_at_once_and_forgets_the_positions(pc):
    pc.start(0, ramp_table([1000, 0, 0, 0], [90, 0, 0, 0], 50))
    pc.wait(0.0305)
    pc.plc.set_input("estop_ok", False, pc.t)
    frozen = pc.wait(0.001).status()
    status = pc.wait(1.0).status()
    assert status.positions[0] == frozen.positions[0] and status.fault == Fault.ESTOP
    assert IoBit.ESTOP_OK not in status.io and status.segment_index == 0
    assert pc.command(Command.RESET) == CommandResult.NOT_READY
    pc.plc.set_input("estop_ok", True, pc.t)
    assert pc.command(Command.RESET) == CommandResult.ACCEPTED
    assert pc.status().axis_states == (AxisState.DISABLED,) * 4


def test_vacuum_switch_follows_the_valve_after_its_delay(pc):
    assert pc.command(Command.VALVE, arg=1) == CommandResult.ACCEPTED
    t0 = pc.t
    status = pc.at(t0 + 0.01).status()
    assert status.valve and not status.vacuum
    assert pc.at(t0 + 0.0505).status().vacuum
    assert pc.plc.bits["Y"][8] and pc.plc.bits["X"][8]


def test_an_unknown_command_code_is_answered_as_such(pc):
    assert pc.command(99) == CommandResult.UNKNOWN_COMMAND


def test_writing_a_running_bank_is_refused_busy(pc):
    pc.start(0, ramp_table([1000, 0, 0, 0], [5, 0, 0, 0], 10))
    with pytest.raises(WriteRefused) as refused:
        pc.load(0, ramp_table([1000, 0, 0, 0], [5, 0, 0, 0], 1))
    assert refused.value.code == ExcCodes.DEVICE_BUSY
    pc.load(1, ramp_table([1000, 0, 0, 0], [5, 0, 0, 0], 1))


def test_writes_outside_the_writable_words_are_refused(pc):
    for d in (FIELDS["position"].d, FIELDS["version"].d, 200, 4099, 9980):
        with pytest.raises(WriteRefused) as refused:
            pc.plc.write_words("D", d, [1], pc.t)
        assert refused.value.code == ExcCodes.ILLEGAL_ADDRESS


def test_timer_values_read_as_words():
    pc = Pc()
    pc.wait(0.1)
    assert pc.plc.read_words("T", 247, 1, pc.t) == [100]


def test_drop_pulses_shifts_the_reported_position(pc):
    pc.plc.drop_pulses(0, 7)
    assert pc.wait(0.002).status().positions[0] == 993


def test_positions_wrap_around_at_the_32_bit_limit():
    pc = Pc()
    top = 2**31 - 100
    assert pc.command(Command.SET_POSITION, positions=(top, 0, 0, 0)) == CommandResult.ACCEPTED
    table = SegmentTable([top, 0, 0, 0], [[1000, 0, 0, 0]], [[111112, 0, 0, 0]], 10)
    assert pc.start(0, table) == CommandResult.ACCEPTED
    assert pc.wait(0.02).status().positions[0] == top + 1000 - 2**32


def test_a_full_bank_runs_to_its_end(pc):
    table = ramp_table([1000, 0, 0, 0], [3, -2, 1, 0], BANK_SEGMENTS)
    assert pc.start(0, table) == CommandResult.ACCEPTED
    end = pc.wait(BANK_SEGMENTS * 0.010 + 0.002).status()
    assert end.positions == tuple(int(c) for c in table.end_counts) and end.done_seq == pc.seq
    assert np.all(np.asarray(end.axis_states) == AxisState.STANDSTILL)


def test_a_start_queued_while_a_chunk_runs_keeps_every_scan_within_the_pulse_window_slack(pc):
    # The program before this fix failed here: the queued START checked all 720 pairs in one scan
    # (an estimated 66 ms on the SV2), delaying the running chunk's boundaries by several segments.
    first = ramp_table([1000, 0, 0, 0], [10, -10, 5, 3], BANK_SEGMENTS)
    assert pc.start(0, first, continues=True) == CommandResult.ACCEPTED
    pc.wait(0.05).status()
    pc.plc.max_scan_us = 0.0
    second = ramp_table(first.end_counts, [10, 0, 0, 0], BANK_SEGMENTS)
    asked_s = pc.t
    assert pc.start(1, second) == CommandResult.ACCEPTED
    # Two pairs per scan: 720 pairs in 360 scans.
    assert pc.t - asked_s == pytest.approx(2 * BANK_SEGMENTS * pc.plc.scan_s)
    slack_us = (1.0 - PULSE_WINDOW) * 10_000
    assert pc.plc.max_scan_us <= slack_us
