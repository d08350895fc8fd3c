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


def test_a_start_at_count_is_refused_behind_a_chunk_waiting_for_its_count_but_a_chunk_may_queue_there(emulator,
                                                                                                        scenario):
    with PlcClient(emulator.url) as client:
        client.configure(segment_ms=10, heartbeat_timeout_ms=0)
        client.set_position([0, 0, 0, 0])
        table = SegmentTable(np.zeros(4), np.array([[10, 0, 0, 0]] * 5), np.array([[2000, 0, 0, 0]] * 5), 10)
        client.write_table(BANKS[0], table)
        waiting = client.start(BANKS[0], table, continues=True, start_at_count=client.read_status().belt_count + 50)
        assert waiting.waiting and IoBit.WAITING in waiting.io and waiting.running_seq == waiting.ack_seq
        second = SegmentTable(np.array([50, 0, 0, 0]), table.counts, table.frequencies_hz, 10)
        client.write_table(BANKS[1], second)
        with pytest.raises(PlcRejected) as refused:  # one target word: the waiting chunk's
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


def test_a_start_at_count_queued_behind_a_running_chunk_waits_from_its_end_and_starts_on_its_count(emulator):
    """The lift off the stack behind the release: queued while the chunk ahead runs, it stands still from that
    chunk's end until the belt count reaches its target, then starts on it."""
    with PlcClient(emulator.url) as client:
        client.configure(segment_ms=10, heartbeat_timeout_ms=0)
        client.set_position([0, 0, 0, 0])
        steps = 50  # 0.5 s: the START behind it arrives long before it ends, however slow the machine
        first = SegmentTable(np.zeros(4), np.array([[10, 0, 0, 0]] * steps), np.array([[2000, 0, 0, 0]] * steps), 10)
        second = SegmentTable(np.array([10 * steps, 0, 0, 0]), first.counts[:5], first.frequencies_hz[:5], 10)
        client.write_table(BANKS[0], first)
        client.write_table(BANKS[1], second)
        running = client.start(BANKS[0], first)
        target = _wrapped(running.belt_count + 50)
        queued = client.start(BANKS[1], second, start_at_count=target)
        assert queued.queued_seq == queued.ack_seq and not queued.waiting
        deadline_s = time.monotonic() + EVENT_S
        while not (status := client.read_status()).waiting:
            assert time.monotonic() < deadline_s, "the queued chunk never took over to wait for its count"
        for _ in range(WAITING_POLLS):
            assert status.waiting and status.positions[0] == 10 * steps and status.running_seq == queued.ack_seq
            time.sleep(0.02)
            status = client.read_status()
        emulator.count_encoder(50)
        while (status := client.read_status()).moving or status.positions[0] != 10 * (steps + 5):
            assert time.monotonic() < deadline_s + EVENT_S, "the queued chunk did not start on its count"
        assert status.start_count == target


def test_motion_armed_behind_a_dwell_is_queued_in_a_chunk_the_plc_checks_before_the_dwell_ends(emulator, scenario):
    """The lift off the stack behind the release: armed for a belt count with the dwell before it, its first chunk
    is cut to what the link can queue behind the dwell, so the PLC takes it over on the dwell's last boundary
    (not from rest once a long table is checked), and it starts on its count."""
    driver = open_driver(emulator.url, scenario)
    starts, start = [], driver.client.start

    def recorded(bank, table, **options):
        ack = start(bank, table, **options)
        starts.append((table.n_segments, options.get("start_at_count"), ack))
        return ack

    driver.client.start = recorded
    try:
        q0 = home_q(scenario)
        release = np.repeat(q0[None, :], 11, axis=0)  # 10 segments, the valve switched off as it starts
        lift = quintic(q0, q0 + [-0.02, 0.6, -0.4, 0.8], 1.5)  # 150 segments: a bank's check takes 0.3 s
        target = _wrapped(_count_now(driver) + 50)
        _, counted = link.queue_phases(driver, [], [], [(release, False, 0.0, False), (lift, False, 0.0, None)],
                                       next_start_at_count=target)
        _serve_until(driver, lambda s: s.waiting, "the lift waiting for its count")
        emulator.count_encoder(50)
        status = _serve_until(driver, lambda s: driver.progress(counted).done, "end of the lift")
    finally:
        driver.close()
    assert driver.timing is not None
    cut = driver.timing.queued_segments(0.1)
    (_, _, dwell), (first, at, queued), *rest = starts
    assert first <= cut < 150 and at == target  # the lift's first chunk, armed for its count
    assert queued.queued_seq == queued.ack_seq != dwell.ack_seq  # queued behind the dwell, not started from rest
    assert sum(n for n, _, _ in rest) == 150 - first and all(a is None for _, a, _ in rest)
    assert status.start_count == target and status.positions == tuple(driver.scale.counts(lift[-1]))


def test_motion_cut_behind_a_dwell_but_armed_after_it_starts_from_rest_as_one_chunk(emulator, scenario):
    """The lift off the stack of the end-stop cell: given with the release but armed only once the cell has seen
    the box let go, it starts from rest; the chunks it was cut into to follow the dwell are merged back, so the
    link has one hand-over to make in time, not one every few segments."""
    driver = open_driver(emulator.url, scenario)
    starts, start = [], driver.client.start

    def recorded(bank, table, **options):
        starts.append(table.n_segments)
        return start(bank, table, **options)

    driver.client.start = recorded
    try:
        q0 = home_q(scenario)
        release = np.repeat(q0[None, :], 11, axis=0)
        lift = quintic(q0, q0 + [-0.02, 0.6, -0.4, 0.8], 1.5)
        (dwell, ticket), _ = link.queue_phases(driver, [], [], [(release, False, 0.0, False), (lift, False, 0.0, None)])
        assert driver._banks.pending[0].table.n_segments < 150  # cut to follow the dwell
        _serve_until(driver, lambda s: driver.progress(dwell).done, "end of the dwell")
        driver.arm(ticket)
        status = _serve_until(driver, lambda s: driver.progress(ticket).done, "end of the lift")
    finally:
        driver.close()
    assert starts == [10, 150] and status.positions == tuple(driver.scale.counts(lift[-1]))


def test_the_link_queues_behind_a_chunk_no_more_than_it_can_hand_over_in_that_chunks_time():
    """`LinkTiming.queued_segments`: the longest chunk whose queue hand-over (two polls, the download and the START
    at twice their cost, the PLC's check two pairs a scan) fits in the chunk ahead, at most a bank; uncut (a whole
    bank) when not even a few segments fit, as over a serial line behind a short dwell: a stream of tiny chunks
    would underrun."""
    from hil.plc.driver import MIN_CHUNK_SEGMENTS, LinkTiming

    tcp = LinkTiming(1.4e-6, 0.3e-3, 0.02, 0.02, 10, 10, 1e-3)
    for ahead_s in (0.1, 0.28):
        n = tcp.queued_segments(ahead_s)
        assert tcp.queue_hand_over_s(n) <= ahead_s < tcp.queue_hand_over_s(n + 1)
    assert tcp.queued_segments(0.1) == 28  # behind a release's 0.1 s over TCP loopback
    assert tcp.hand_over_s(0.1) == tcp.queue_hand_over_s(28) < 0.1 < tcp.hand_over_s()
    assert tcp.queued_segments(10.0) == BANK_SEGMENTS
    slow_plc = LinkTiming(1.4e-6, 0.3e-3, 0.02, 0.02, 10, 10, 4e-3)  # a 4 ms scan checks a quarter as fast
    assert slow_plc.queued_segments(0.28) < tcp.queued_segments(0.28) / 3
    for ahead_s in (0.1, 0.2, 0.5, 1.0):  # every cut chunk can be followed by one at least as long: no underrun
        n = tcp.queued_segments(ahead_s)
        assert n == BANK_SEGMENTS or tcp.queued_segments(n * 0.01) >= n
    assert tcp.queued_segments(0.05) == BANK_SEGMENTS  # 2 segments would fit: too short to be followed
    rtu = LinkTiming(0.2e-3, 5e-3, 0.02, 0.02, 10, 10, 1e-3)  # 115200 baud: 0.2 ms a word, 5 ms a poll
    assert rtu.queued_segments(0.1) == rtu.queued_segments(0.3) == BANK_SEGMENTS
    assert rtu.hand_over_s(0.1) == 0.1 + rtu.hand_over_s()  # queued, a bank would take longer than at rest
    assert tcp.queued_segments(0.1) >= MIN_CHUNK_SEGMENTS


def test_the_link_measures_the_plcs_scan_time_from_its_heartbeat_counter(emulator, scenario):
    """Both emulators scan once a millisecond of their clock (`scan_s`), as a DVP-SV2 with this program about does."""
    driver = open_driver(emulator.url, scenario)
    try:
        timing = driver.timing
    finally:
        driver.close()
    assert timing is not None
    assert 0.7e-3 <= timing.scan_s <= 1.3e-3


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
