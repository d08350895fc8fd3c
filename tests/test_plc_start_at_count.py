"""A START that waits for the belt: the PLC starts the queued motion on the first scan its belt count reaches
a target (START_AT_COUNT), the same in the program on the soft PLC and in the Python model.

Real Modbus TCP on loopback throughout; every wait is for an event (a status word, a count) with a
generous deadline, never a timing figure, so a slow or loaded machine only takes longer.
"""

import time

import numpy as np
import pytest
from test_plc_driver import home_q, open_driver, quintic

from hil.backend.plc import PlcBackend
from hil.backend.sim import SimBackend
from hil.config import load_scenario
from hil.planning.plan import plan_scenario
from hil.planning.profiles import dwell
from hil.plc import link
from hil.plc.client import PlcClient, PlcRejected
from hil.plc.emulator import EmulatorProcess, EmulatorThread
from hil.plc.pulses import SegmentTable
from hil.plc.registers import (
    BANK_SEGMENTS,
    BANKS,
    FIELDS,
    START_AT_COUNT,
    START_CONTINUES,
    STATUS_FIRST,
    STATUS_WORDS,
    AxisState,
    CommandResult,
    IoBit,
)
from hil.sim.world import World
from hil.stress import cpu_burners

# Deadlines for events, not timing promises: far beyond what a 5x slower machine needs.
EVENT_S = 30.0
# Polls that show the axes still waiting: enough to see a premature start, however slow the machine.
WAITING_POLLS = 15


def _wrapped(value: int) -> int:
    return (value + 2**31) % 2**32 - 2**31


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("default")


@pytest.fixture(params=["program", "model"])
def emulator(request):
    """Both PLC models behind Modbus TCP: the bundled program on the soft PLC, and the Python model."""
    options = {} if request.param == "program" else {"program": None}
    with EmulatorThread.tcp(**options) as emu:
        yield emu


def _serve_until(driver, done, what: str):
    """Service the driver (heartbeat, poll, feed) until `done(status)`; the status that made it true."""
    deadline_s = time.monotonic() + EVENT_S
    while True:
        status = driver.service()
        if done(status):
            return status
        assert time.monotonic() < deadline_s, f"no {what} within {EVENT_S:.0f} s"
        time.sleep(driver.poll_s)


def _queue_at(driver, scenario, target: int):
    """A phase from home, armed to start at belt count `target`; its ticket and end counts."""
    q0 = home_q(scenario)
    samples = quintic(q0, q0 + [-0.02, 0.3, -0.2, 0.4], 0.3)
    (ticket,), _ = link.queue_phases(driver, [], [], [(samples, False, 0.0, None)], start_at_count=target)
    return ticket, driver.scale.counts(samples[-1])


def _count_now(driver) -> int:
    return driver.service().belt_count


def test_a_chain_with_a_target_count_stands_still_until_the_count_then_starts_on_it(emulator, scenario):
    driver = open_driver(emulator.url, scenario)
    try:
        home = driver.status.positions
        target = _wrapped(_count_now(driver) + 500)
        ticket, end = _queue_at(driver, scenario, target)
        _serve_until(driver, lambda s: s.waiting, "waiting")
        emulator.count_encoder(499)
        status = _serve_until(driver, lambda s: s.belt_count == _wrapped(target - 1), "count of target - 1")
        for _ in range(WAITING_POLLS):
            assert status.waiting and status.positions == home and status.running_seq != 0
            assert all(state == AxisState.DISCRETE_MOTION for state in status.axis_states)
            assert driver.progress(ticket).started_s is None  # not started: nothing to judge, no timeout
            time.sleep(driver.poll_s)
            status = driver.service()
        emulator.count_encoder(1)
        status = _serve_until(driver, lambda s: not s.waiting, "start")
        assert status.start_count == target  # it started on the scan the count reached the target
        assert driver.progress(ticket).started_s is not None
        status = _serve_until(driver, lambda s: driver.progress(ticket).done, "end of the phase")
        assert status.positions == tuple(end)
    finally:
        driver.close()


def test_a_running_belt_starts_the_chain_within_one_scan_of_the_target(emulator, scenario):
    driver = open_driver(emulator.url, scenario)
    try:
        rate = 6000.0  # counts/s: 300 mm/s at 20 counts/mm, 6 counts per 1 ms scan
        target = _wrapped(_count_now(driver) + 3000)
        _queue_at(driver, scenario, target)
        _serve_until(driver, lambda s: s.waiting, "waiting")
        emulator.run_encoder(rate)
        status = _serve_until(driver, lambda s: not s.waiting, "start")
        late = _wrapped(status.start_count - target)
        assert 0 <= late <= rate * 0.001 + 1
    finally:
        driver.close()


def test_the_start_is_right_across_the_counters_wrap(emulator, scenario):
    driver = open_driver(emulator.url, scenario)
    try:
        emulator.count_encoder(2**31 - 1 - 100 - _count_now(driver))
        near_top = _serve_until(driver, lambda s: s.belt_count == 2**31 - 101, "count near the top").belt_count
        target = _wrapped(near_top + 300)
        assert target < 0 < near_top  # the target lies past the wrap
        _queue_at(driver, scenario, target)
        _serve_until(driver, lambda s: s.waiting, "waiting")
        emulator.count_encoder(50)
        status = _serve_until(driver, lambda s: s.belt_count == near_top + 50, "count before the wrap")
        assert status.waiting and status.belt_count > 0 > target  # a plain signed compare would have started
        emulator.count_encoder(249)
        status = _serve_until(driver, lambda s: s.belt_count == _wrapped(target - 1), "count of target - 1")
        assert status.waiting and status.belt_count < 0  # past the wrap, one count short
        emulator.count_encoder(1)
        status = _serve_until(driver, lambda s: not s.waiting, "start")
        assert status.start_count == target == -(2**31) + 199
    finally:
        driver.close()


def test_a_target_already_passed_starts_at_once(emulator, scenario):
    driver = open_driver(emulator.url, scenario)
    try:
        now = _count_now(driver)
        ticket, _ = _queue_at(driver, scenario, _wrapped(now - 1000))
        status = driver.service()  # the START goes out in this service, after its poll
        status = driver.service()
        assert not status.waiting and status.moving and status.start_count == now
        assert driver.progress(ticket).started_s is not None  # dated by the command, as an ordinary start
    finally:
        driver.close()


def test_stop_while_waiting_cancels_the_start_and_nothing_moves(emulator, scenario):
    driver = open_driver(emulator.url, scenario)
    try:
        home = driver.status.positions
        target = _wrapped(_count_now(driver) + 100)
        ticket, _ = _queue_at(driver, scenario, target)
        _serve_until(driver, lambda s: s.waiting, "waiting")
        driver.stop()
        status = driver.service()
        assert not status.waiting and not status.moving and status.running_seq == 0
        assert status.axis_states == (AxisState.STANDSTILL,) * 4 and status.fault.value == 0
        assert driver.progress(ticket).done and driver.progress(ticket).stopped
        emulator.count_encoder(1000)  # well past the cancelled target
        status = _serve_until(driver, lambda s: s.belt_count == _wrapped(target + 900), "count past the target")
        for _ in range(WAITING_POLLS):
            assert status.positions == home and not status.moving
            time.sleep(driver.poll_s)
            status = driver.service()
    finally:
        driver.close()


def test_a_start_at_count_is_refused_while_a_chunk_runs_but_a_chunk_may_queue_behind_a_waiting_one(emulator, scenario):
    with PlcClient(emulator.url) as client:
        client.configure(segment_ms=10, heartbeat_timeout_ms=0)
        client.set_position([0, 0, 0, 0])
        table = SegmentTable(np.zeros(4), np.array([[10, 0, 0, 0]] * 5), np.array([[2000, 0, 0, 0]] * 5), 10)
        client.write_table(BANKS[0], table)
        waiting = client.start(BANKS[0], table, continues=True, start_at_count=client.read_status().belt_count + 50)
        assert waiting.waiting and IoBit.WAITING in waiting.io and waiting.running_seq == waiting.ack_seq
        second = SegmentTable(np.array([50, 0, 0, 0]), table.counts, table.frequencies_hz, 10)
        client.write_table(BANKS[1], second)
        with pytest.raises(PlcRejected) as refused:  # only a START at rest may wait for a count
            client.start(BANKS[1], second, start_at_count=0)
        assert refused.value.result == CommandResult.BAD_ARGUMENT
        queued = client.start(BANKS[1], second)
        assert queued.queued_seq == queued.ack_seq and queued.waiting
        emulator.count_encoder(50)
        deadline_s = time.monotonic() + EVENT_S
        while (status := client.read_status()).moving or status.positions[0] != 100:
            assert time.monotonic() < deadline_s, "the waiting chunk and the one queued behind it did not run"
            client.heartbeat()
        assert status.fault.value == 0 and status.done_seq == queued.ack_seq


def test_the_flag_and_the_target_are_in_the_register_map():
    assert START_AT_COUNT & START_CONTINUES == 0
    target, latched = FIELDS["cmd_start_count"], FIELDS["start_count"]
    assert target.words == latched.words == 2 and target.writer == "pc" and latched.writer == "plc"
    assert not FIELDS["cmd_code"].d <= target.d <= FIELDS["cmd_seq"].d  # outside the one-request command block
    assert latched.d >= STATUS_FIRST and latched.last < STATUS_FIRST + STATUS_WORDS  # polled with the status


# ------------------------------------------------------------ through PlcBackend, the twin feeding the belt


def _phase_from_home():
    return plan_scenario(load_scenario("default").with_updates({"boxes.count": 1})).phases[0]


def _backend_run(burners: int):
    """A phase started 0.8 s of belt travel ahead on the tracking scenario's running belt, through PlcBackend
    on an emulator fed by the twin; (raw target, PLC's latched start count, result, samples taken before the
    start)."""
    scenario = load_scenario("tracking")
    twin = World(scenario, np.random.default_rng(0), feeder=False)
    with EmulatorProcess("tcp") as emulator, cpu_burners(burners):
        backend = PlcBackend.connect(scenario, twin, url=emulator.url, emulator=emulator)
        try:
            backend.wait(0.3)  # the belt runs, the counter follows
            counts_per_s = scenario.conveyor.speed_mm_s * scenario.conveyor.encoder_counts_per_mm
            target = backend.belt_count() + round(0.8 * counts_per_s)
            called_s = backend.time_s
            samples = []
            result = backend.execute(_phase_from_home(), on_sample=samples.append, start_at_count=target)
            status = backend.plc_status
            raw_target = _wrapped(target + backend._belt_base)
            early = [s for s in samples if s.time_s < result.started_s - 0.05]
            assert result.started_s > called_s
            return raw_target, status.start_count, result, early
        finally:
            backend.close()
            twin.close()


@pytest.mark.parametrize("burners", [0, 4], ids=["idle", "cpu_burners"])
def test_plc_backend_starts_the_phase_when_the_twins_belt_reaches_the_count(burners):
    raw_target, start_count, result, early = _backend_run(burners)
    assert result.completed and result.fault is None  # the wait neither timed out nor tripped the error watch
    assert result.max_tracking_error.max() < 0.01  # judged from the PLC's start: the wait is not a lag
    assert not early  # no sample judged while the phase waited
    # The counter runs at the belt's rate between the twin's corrections (`hil.backend.twin.BeltEncoderFeed`), so
    # the PLC starts within a few scans of belt travel of the target, far inside the 2 mm pick budget (40 counts).
    assert 0 <= _wrapped(start_count - raw_target) <= 40


def test_a_phase_armed_with_the_one_before_it_starts_on_its_count_however_late_the_caller_comes():
    """`execute(before, then=(phase,), next_start_at_count=n)` hands the start to the PLC: a caller that comes back
    only after the count has passed finds the phase started on the count, not on its call."""
    scenario = load_scenario("tracking")
    twin = World(scenario, np.random.default_rng(0), feeder=False)
    with EmulatorProcess("tcp") as emulator:
        backend = PlcBackend.connect(scenario, twin, url=emulator.url, emulator=emulator)
        try:
            backend.wait(0.3)
            phase = _phase_from_home()
            before = dwell(phase.start.q, 0.2, box=1, name="release", carrying=False)
            counts_per_s = scenario.conveyor.speed_mm_s * scenario.conveyor.encoder_counts_per_mm
            target = backend.belt_count() + round(0.6 * counts_per_s)
            first = backend.execute(before, then=(phase,), next_start_at_count=target)
            _serve_until_count(backend, _wrapped(target + backend._belt_base) + round(0.2 * counts_per_s))
            called_s = backend.time_s
            result = backend.execute(phase, start_at_count=target)
            start_count = backend.plc_status.start_count
            raw_target = _wrapped(target + backend._belt_base)
        finally:
            backend.close()
            twin.close()
    assert first.completed and result.completed and result.fault is None
    assert result.started_s < called_s  # started before the caller came back
    assert 0 <= _wrapped(start_count - raw_target) <= 40  # on the count (as the start above: a few scans of belt)


def _serve_until_count(backend, raw_count: int) -> None:
    """A busy caller: it comes back once the PLC's belt counter is past `raw_count` (the link keeps the heartbeat)."""
    deadline_s = time.monotonic() + EVENT_S
    while _wrapped(backend.link.latest.status.belt_count - raw_count) < 0:
        assert time.monotonic() < deadline_s, f"the belt count did not pass {raw_count} within {EVENT_S:.0f} s"
        time.sleep(0.05)


# ------------------------------------------------------------ the simulator


def _tracking_world():
    return World(load_scenario("tracking"), np.random.default_rng(0), feeder=False)


def _sim_run(start_at_count):
    world = _tracking_world()
    try:
        backend = SimBackend(world)
        called = world.conveyor.belt_count()
        kwargs = {} if start_at_count == "absent" else {"start_at_count": start_at_count}
        samples = []
        result = backend.execute(_phase_from_home(), on_sample=samples.append, **kwargs)
        return called, result, samples, world.robot.joint_positions(), world.time_s
    finally:
        world.close()


def test_sim_backend_holds_the_arm_until_the_belt_count_then_runs_the_phase():
    called, result, _, _, _ = _sim_run(None)
    _, waited, waited_samples, _, _ = _sim_run(800)
    reference = _tracking_world()  # the same world, only stepped: when does its belt count reach 800?
    try:
        while reference.conveyor.belt_count() < 800:
            reference.step()
        reached_s = reference.time_s
    finally:
        reference.close()
    assert called < 800 and result.completed and waited.completed
    assert waited.started_s == reached_s > result.started_s  # from the step that reached the count
    assert waited.ended_s - waited.started_s == pytest.approx(result.ended_s - result.started_s, abs=1e-9)
    assert waited_samples[0].time_s > waited.started_s
    start = _phase_from_home().start.q
    assert np.abs(waited_samples[0].q_measured - start).max() < 1e-3  # the arm held still meanwhile


def test_sim_backend_without_a_start_count_runs_exactly_as_before():
    _, before, before_samples, before_q, before_t = _sim_run("absent")
    for kept in (None, -5):  # no count, and a count already passed: the same run, bit for bit
        _, result, samples, q, t = _sim_run(kept)
        assert (result.started_s, result.ended_s, result.completed) == (before.started_s, before.ended_s, True)
        assert np.array_equal(result.max_tracking_error, before.max_tracking_error)
        assert np.array_equal(q, before_q) and t == before_t
        assert [s.time_s for s in samples] == [s.time_s for s in before_samples]
        assert np.array_equal([s.q_measured for s in samples], [s.q_measured for s in before_samples])


def test_the_start_at_count_bench_prints_the_error_in_counts_and_mm(capsys):
    from toolbox import load_tool

    assert load_tool("bench_plc").main(["--start-at-count", "--starts", "2"]) == 0
    out = capsys.readouterr().out
    assert "belt 150 mm/s" in out and "belt 300 mm/s" in out
    assert "START_AT_COUNT (the PLC's own compare): start error mean" in out and "START timed by the PC" in out


def test_a_chain_started_on_a_count_dates_every_chunk_behind_it_from_that_start_and_that_count(emulator, scenario):
    """A blend longer than a bank, started at a belt count: the chunks queued behind the waiting one begin where
    it ends (no poll's half-segment guess), and each phase knows its start as seconds after the latched count."""
    driver = open_driver(emulator.url, scenario)
    try:
        segment_s = driver.segment_ms / 1000.0
        q0 = home_q(scenario)
        accel_s = (BANK_SEGMENTS + 7) * segment_s  # its last chunk starts behind the first, which waits
        t = np.arange(BANK_SEGMENTS + 8) * segment_s
        push = np.array([0.0, 0.4, -0.3, 0.5])  # rad/s² on j1..j3: accelerate from rest, then brake to rest
        speeding = q0 + 0.5 * (np.minimum(t, accel_s) ** 2)[:, None] * push
        end_speed, end_q = accel_s * push, speeding[-1]
        braking = end_q + (end_speed * t[:, None] - 0.5 * (np.minimum(t, accel_s) ** 2)[:, None] * push)
        target = _wrapped(_count_now(driver) + 200)
        chain = [(speeding, True, 0.0, None), (braking, False, 0.0, None)]
        (first, second), _ = link.queue_phases(driver, [], [], chain, start_at_count=target)
        _serve_until(driver, lambda s: s.waiting, "waiting")
        emulator.count_encoder(200)
        status = _serve_until(driver, lambda s: driver.progress(second).done, "end of the chain")
        a, b = driver.progress(first), driver.progress(second)
        assert b.started_s - a.started_s == pytest.approx((BANK_SEGMENTS + 7) * segment_s, abs=1e-9)
        assert a.counted_from == (status.start_count, 0.0)
        assert b.counted_from == (status.start_count, pytest.approx((BANK_SEGMENTS + 7) * segment_s, abs=1e-9))
        assert status.start_count == target
    finally:
        driver.close()
