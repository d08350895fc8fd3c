"""The PLC link: latency, poll rate, command-to-first-pulse, table download, sim vs emulated PLC, and stress.

Measured against the emulator on loopback Modbus TCP and on Modbus RTU through a pty pair (a pty
has no baud-rate delay, so the RTU figures are the software's own; the link-timing table prints
what the wire adds at real baud rates). The client keeps the heartbeat going between requests,
so the watchdog stays armed throughout.

`--stress N` runs the smoke scenario N times per transport with a CPU burner on every core and
every image processing and box planning call of the cell stalled `--stall-s` seconds, against an
emulator in a process of its own (as a real PLC is), and prints how many runs were clean (valid
stack, no fault), the longest heartbeat gap as the PLC saw it and as the link sent it, against the
watchdog, and the worst following error as a share of its limit.

`--encoder` measures the belt encoder's timing error budget instead: the emulator's encoder input
counts an emulated belt at a steady rate (so the true count at any instant is known), the link
polls it as in a run, and the cell's side reads the latest count at moments of its own. The age of
the count when it is read (poll period, link latency, the link process's jitter and its hand-over
to the run) is printed in ms, as a share of the poll period, and in mm of belt travel at 150 and
300 mm/s; so is the error left when the count is dated by the reading's time stamp instead. Then
the same through a PLC backend on the embedded emulator, whose encoder input the twin's belt feeds:
how far the count the cell reads (`PlcCellIO.belt_count`) trails the twin's own.

    python tools/bench_plc.py [--requests 300] [--boxes 1] [--no-runs]
    python tools/bench_plc.py --stress 20 [--stress-rtu 10] [--stall-s 1.5] [--keep-failed DIR]
`--start-at-count` measures how exactly a motion meets the belt: the emulator's encoder input counts
an emulated belt at 150 and 300 mm/s, and a phase is started N times at a belt count 0.2 s ahead,
once with START_AT_COUNT (the PLC starts it on the scan its counter reaches the target) and once
timed by the PC (the START sent when the latest reading, extrapolated at the belt's rate, says the
count is there). The start error is the count the PLC latched on the scan the motion began
(`start_count`) less the target, in counts and in mm (20 counts/mm).

    python tools/bench_plc.py --encoder [--encoder-s 10] [--burners K]
    python tools/bench_plc.py --start-at-count [--starts 20] [--burners K]
"""

from __future__ import annotations

import argparse
import contextlib
import time
from pathlib import Path

import numpy as np

from hil.backend.plc import PlcBackend, link_settings
from hil.backend.sim import SimBackend
from hil.config import Scenario, load_scenario
from hil.planning.plan import plan_scenario
from hil.plc import link as ops
from hil.plc.client import PlcClient
from hil.plc.emulator import EmulatorProcess, EmulatorThread
from hil.plc.link import PlcLink
from hil.plc.pty import PtyPair
from hil.plc.pulses import segment_table
from hil.plc.registers import BANKS, MAX_WRITE_WORDS, SEGMENT_WORDS, STATUS_WORDS
from hil.runner import execute_run
from hil.sim.world import World
from hil.stress import cpu_burners, stalled_cell

SEGMENT_MS = 10
# Heartbeat period of the measuring client: well inside the 2 s watchdog it arms.
KEEPALIVE_S = 0.05
# The belt speeds the encoder figures are given at (mm/s), and the emulated belt's (the fastest).
BELT_SPEEDS_MM_S = (150.0, 300.0)


# ---------------------------------------------------------------- link arithmetic


def rtu_characters(words: int) -> float:
    """Characters on the wire to write `words` registers in FC16 requests (with replies and silences)."""
    requests = -(-words // MAX_WRITE_WORDS)
    return 2 * words + requests * (9 + 8 + 7)


def ascii_characters(words: int) -> float:
    """The same in Modbus ASCII: two characters per byte, plus ':', LRC and CR LF, no CRC."""
    requests = -(-words // MAX_WRITE_WORDS)
    return 4 * words + requests * (19 + 17)


def poll_characters(ascii_framing: bool) -> float:
    """One poll: heartbeat write (FC06) and the status read (FC03)."""
    if ascii_framing:
        return 17 + 17 + 17 + (1 + 2 * (5 + 2 * STATUS_WORDS) + 2)
    return 8 + 8 + 8 + (5 + 2 * STATUS_WORDS) + 4 * 3.5


def print_link_table() -> None:
    """Time on the wire for one second of motion and for one poll at the usual serial settings."""
    words = 1000 // SEGMENT_MS * SEGMENT_WORDS
    print(f"link arithmetic: one second of motion = {words} words at {SEGMENT_MS} ms segments")
    for name, baud, bits, chars in (
        ("RTU 9600 8E1", 9600, 11, rtu_characters(words)),
        ("RTU 115200 8E1", 115200, 11, rtu_characters(words)),
        ("ASCII 9600 7E1", 9600, 10, ascii_characters(words)),
    ):
        poll = poll_characters(name.startswith("ASCII"))
        print(f"  {name:15s} table {chars:6.0f} chars = {chars * bits / baud:6.3f} s   "
              f"poll {poll:4.0f} chars = {poll * bits / baud * 1000:6.1f} ms")


# ---------------------------------------------------------------- measurements


def _percentiles_ms(values_s: list[float]) -> str:
    ms = np.asarray(values_s) * 1000.0
    return (f"mean {ms.mean():6.3f}  p50 {np.percentile(ms, 50):6.3f}  p95 {np.percentile(ms, 95):6.3f}  "
            f"max {ms.max():6.3f} ms")


def measure_link(name: str, url: str, emulator: EmulatorThread, requests: int) -> None:
    """Round trip, poll rate, command-to-first-pulse and table download on one link."""
    with PlcClient(url) as client:
        client.keepalive_s = KEEPALIVE_S
        client.configure(segment_ms=SEGMENT_MS, heartbeat_timeout_ms=2000)
        trips = []
        for _ in range(requests):
            t0 = time.perf_counter()
            client.read_status()
            trips.append(time.perf_counter() - t0)
        print(f"{name}: status read (FC03, {STATUS_WORDS} words) round trip: {_percentiles_ms(trips)}")

        polls, t0 = 0, time.monotonic()
        while time.monotonic() - t0 < 1.0:
            client.heartbeat()
            client.read_status()
            polls += 1
        print(f"{name}: poll rate (heartbeat + status) {polls / (time.monotonic() - t0):7.1f} /s")

        client.set_position([0, 0, 0, 0])
        table = segment_table([0, 0, 0, 0], np.cumsum(np.full((100, 4), 50), axis=0), SEGMENT_MS)
        t0 = time.perf_counter()
        client.write_table(BANKS[0], table)
        print(f"{name}: download of 1 s of motion ({table.n_segments * SEGMENT_WORDS} words) "
              f"{(time.perf_counter() - t0) * 1000:7.2f} ms")

        to_pulse, to_seen = [], []
        start = 0
        for _ in range(20):
            short = segment_table([start] * 4, np.array([[start + 20] * 4, [start + 40] * 4]), SEGMENT_MS)
            client.write_table(BANKS[0], short)
            sent = time.monotonic()
            client.start(BANKS[0], short)
            began = emulator.call(lambda machine, now: machine.started_at_s)
            while client.read_status().positions[0] == start:
                pass
            to_seen.append(time.monotonic() - sent)
            to_pulse.append(began - sent)
            while client.read_status().moving:
                pass
            start += 40
        print(f"{name}: command to first pulse (START sent -> PLC pulsing): {_percentiles_ms(to_pulse)}")
        print(f"{name}: command to first pulse seen by a poll:             {_percentiles_ms(to_seen)}")


def compare_runs(boxes: int) -> None:
    """The same plan on SimBackend and on PlcBackend (embedded emulator): cycle time and end pose."""
    scenario = load_scenario("default").with_updates({"boxes.count": boxes})
    plan = plan_scenario(scenario)
    planned_s = sum(p.duration_s for p in plan.phases)
    sim_world = World(scenario, np.random.default_rng(scenario.seed), feeder=False)
    twin = World(scenario, np.random.default_rng(scenario.seed), feeder=False)
    sim = SimBackend(sim_world)
    plc = PlcBackend.connect(scenario, twin)
    try:
        ends = {}
        for name, backend in (("sim", sim), ("plc", plc)):
            start_s = backend.time_s
            for phase in plan.phases:
                backend.execute(phase)
            ends[name] = (backend.time_s - start_s, backend.joint_state().q)
        print(f"runs: {boxes} box(es), planned {planned_s:.3f} s")
        for name, (elapsed_s, _) in ends.items():
            print(f"  {name}: {elapsed_s:.3f} s ({(elapsed_s - planned_s) / boxes * 1000:+.1f} ms per box vs plan)")
        diff = np.abs(ends["plc"][1] - ends["sim"][1])
        print(f"  final arm pose, plc - sim: z {diff[0] * 1e3:.4f} mm, j1..j3 {np.round(diff[1:] * 1e3, 4)} mrad")
        offset = twin.robot.joint_positions() - ends["plc"][1]
        print(f"  plc twin vs PLC counters at the end: {np.round(np.abs(offset) * 1e3, 4)} (mm, mrad)")
    finally:
        sim.close()
        plc.close()
        sim_world.close()
        twin.close()


# ---------------------------------------------------------------- the belt encoder's age


def encoder_ages(transport: str, seconds: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
    """(age of the count when read, error of the reading's time stamp as the count's time) per read (s), and the
    poll period (s): an emulator in a process of its own counting an emulated belt, polled by the link as in a
    run, read at random moments."""
    scenario = load_scenario("smoke")
    counts_per_s = max(BELT_SPEEDS_MM_S) * scenario.conveyor.encoder_counts_per_mm
    ages, stamp_errors = [], []
    with EmulatorProcess(transport) as plc:  # type: ignore[arg-type]  # "tcp" or "rtu"
        link = PlcLink(link_settings(scenario, plc.url, False, record_traffic=False)).start()
        try:
            link.poll_s = link.call(ops.open_plc, False)[2]
            since_s = plc.run_encoder(counts_per_s)
            end_s = time.monotonic() + seconds
            while time.monotonic() < end_s:
                time.sleep(rng.uniform(0.0, link.poll_s))  # the cell looks whenever its own work lets it
                latest = link.latest
                read_s = time.monotonic()
                if latest is None or latest.status.read_at_s < since_s + 2 * link.poll_s:
                    continue  # a reading from before the belt ran
                # The count c stood from since + c / rate to since + (c + 1) / rate: its middle.
                counted_s = since_s + (latest.status.belt_count + 0.5) / counts_per_s
                ages.append(read_s - counted_s)
                stamp_errors.append(latest.status.read_at_s - counted_s)
            poll_s = link.poll_s
        finally:
            link.close()
    return np.array(ages), np.array(stamp_errors), poll_s


def twin_lags(seconds: float) -> tuple[np.ndarray, float, float]:
    """How far `PlcCellIO.belt_count()` trails the twin's belt count (counts) at each look, a PLC backend on the
    embedded emulator standing still while the twin's belt runs; the poll period (s) and the belt's counts/s."""
    from hil.backend.plc_io import PlcCellIO
    from hil.sim.io import SimCellIO

    scenario = load_scenario("smoke")
    twin = World(scenario, np.random.default_rng(0), feeder=False)
    lags = []
    backend = PlcBackend.connect(scenario, twin)
    try:
        io = PlcCellIO(backend, SimCellIO(twin, {}, np.random.default_rng(1)))
        end_s = time.monotonic() + seconds
        while time.monotonic() < end_s:
            backend.wait(backend.link.poll_s)
            lags.append(io.twin.belt_count() - io.belt_count())
        poll_s = backend.link.poll_s
    finally:
        backend.close()
        twin.close()
    counts_per_s = scenario.conveyor.speed_mm_s * scenario.conveyor.encoder_counts_per_mm
    return np.array(lags[len(lags) // 10 :]), poll_s, counts_per_s


def _budget(label: str, values_s: np.ndarray, poll_s: float) -> str:
    mean_s, p95_s, max_s = values_s.mean(), np.percentile(values_s, 95), values_s.max()
    travel = "; ".join(f"at {speed:.0f} mm/s mean {mean_s * speed:.2f} mm, max {max_s * speed:.2f} mm"
                       for speed in BELT_SPEEDS_MM_S)
    return (f"  {label}: mean {mean_s * 1e3:6.2f} ms ({mean_s / poll_s:.2f} poll), p95 {p95_s * 1e3:6.2f} ms, "
            f"max {max_s * 1e3:6.2f} ms ({max_s / poll_s:.2f} poll); {travel}")


def encoder_budget(seconds: float, burners: int | None) -> int:
    """Print the belt encoder's timing error budget over TCP and RTU (pty) to an emulator process."""
    rng = np.random.default_rng(7)
    with cpu_burners(burners) if burners else contextlib.nullcontext([]) as pids:
        for name, transport in (("TCP loopback", "tcp"), ("RTU pty", "rtu")):
            ages, stamps, poll_s = encoder_ages(transport, seconds, rng)
            print(f"encoder, {name}: poll {poll_s * 1e3:.1f} ms, {len(ages)} reads over {seconds:g} s, "
                  f"{len(pids)} CPU burner(s)")
            print(_budget("age of the count when read", ages, poll_s))
            print(_budget("|error| of the reading's time stamp as the count's time", np.abs(stamps), poll_s))
        lags, poll_s, counts_per_s = twin_lags(seconds)
        print(f"encoder, twin -> embedded emulator -> PlcCellIO: poll {poll_s * 1e3:.1f} ms, {len(lags)} looks")
        print(_budget("the count read behind the twin's", lags / counts_per_s, poll_s))
    return 0


# ---------------------------------------------------------------- start at a belt count


def _start_errors(driver, home, counts_per_s: float, starts: int, *, at_count: bool) -> np.ndarray:
    """Start error (counts) of `starts` phases started at a belt count 0.2 s ahead, by the PLC or by the PC."""
    from hil.plc.pulses import segment_times_s

    errors = []
    offset = np.array([-0.01, 0.1, -0.1, 0.1])
    for k in range(starts):
        q0, q1 = (home, home + offset) if k % 2 == 0 else (home + offset, home)
        t = segment_times_s(0.2, SEGMENT_MS)
        shape = np.clip(t / 0.2, 0.0, 1.0)[:, None]
        samples = q0 + (10 * shape**3 - 15 * shape**4 + 6 * shape**5) * (q1 - q0)
        status = driver.service()
        target = status.belt_count + round(0.2 * counts_per_s) + k % 7  # not always a whole number of scans ahead
        if at_count:
            ticket = driver.begin_phase(samples, armed=False)
            driver.arm(ticket, start_at_count=target)
        else:
            while True:  # the PC's best guess of the count now: the latest reading at the belt's rate
                status = driver.service()
                if status.belt_count + (time.monotonic() - status.read_at_s) * counts_per_s >= target:
                    break
                time.sleep(min(driver.poll_s, max((target - status.belt_count) / counts_per_s / 2, 0.0005)))
            ticket = driver.begin_phase(samples)
        while not driver.progress(ticket).done:
            status = driver.service()
            time.sleep(driver.poll_s)
        errors.append((status.start_count - target + 2**31) % 2**32 - 2**31)
    return np.array(errors)


def start_at_count_errors(starts: int, burners: int | None) -> int:
    """Print the start error of a motion meeting the belt, by START_AT_COUNT and timed by the PC."""
    from hil.kinematics import load_geometry
    from hil.plc.driver import PlcAxisDriver

    scenario = load_scenario("tracking")
    geometry = load_geometry(scenario.robot.urdf)
    home = np.array([geometry.z_joint_for_tool_height(scenario.robot.home_z_mm / 1000.0),
                     *np.radians(scenario.robot.home_joints_deg)])
    per_mm = scenario.conveyor.encoder_counts_per_mm
    with cpu_burners(burners) if burners else contextlib.nullcontext([]) as pids:
        for speed in BELT_SPEEDS_MM_S:
            with EmulatorProcess("tcp") as plc, PlcClient(plc.url) as client:
                driver = PlcAxisDriver.from_scenario(client, scenario, segment_ms=SEGMENT_MS)
                driver.open()
                driver.declare_position(home)
                plc.run_encoder(speed * per_mm)
                print(f"start at a belt count, TCP loopback: belt {speed:.0f} mm/s ({speed * per_mm:.0f} counts/s), "
                      f"{starts} starts each, poll {driver.poll_s * 1e3:.1f} ms, {len(pids)} CPU burner(s)")
                for label, at_count in (("START_AT_COUNT (the PLC's own compare)", True),
                                        ("START timed by the PC (extrapolated reading)", False)):
                    errors = _start_errors(driver, home, speed * per_mm, starts, at_count=at_count)
                    size = np.abs(errors)
                    mean = errors.mean()
                    print(f"  {label}: start error mean {mean:+.1f} counts ({mean / per_mm:+.2f} mm), "
                          f"|max| {size.max():.0f} counts ({size.max() / per_mm:.2f} mm)")
                driver.close()
    return 0


# ---------------------------------------------------------------- stress


def _stress_run(scenario: Scenario, transport: str, record: Path | None) -> tuple[dict, float]:
    """One smoke run on an emulator process over `transport`; its report and the PLC's longest heartbeat gap (s)."""
    with EmulatorProcess(transport.lower()) as plc:
        report = execute_run(scenario.with_updates({"backend.plc_url": plc.url}), record=record)
    return report.to_json(), plc.seen.get("max_heartbeat_gap_s", float("nan"))


def stress(runs: dict[str, int], stall_s: float, burners: int | None, keep_dir: Path | None = None) -> int:
    """Smoke runs under CPU burners and cell stalls per transport; 0 when every run was clean."""
    scenario = load_scenario("smoke").with_updates({"backend.kind": "plc"})
    watchdog_ms = scenario.backend.heartbeat_timeout_ms
    failed = 0
    with cpu_burners(burners) as pids:
        print(f"stress: {len(pids)} CPU burner(s), cell stalls {stall_s:g} s per image and per box plan, "
              f"watchdog {watchdog_ms:.0f} ms")
        for transport, count in runs.items():
            clean, gaps_ms, sent_gaps_ms, ratios, walls = 0, [], [], [], []
            for index in range(count):
                started = time.perf_counter()
                record = keep_dir / f"stress_{transport.lower()}_{index + 1}.rrd" if keep_dir else None
                with stalled_cell(stall_s):
                    data, gap_s = _stress_run(scenario, transport, record)
                walls.append(time.perf_counter() - started)
                ok = data["faults"] == [] and data["stack_valid"] and data["boxes_placed"] == data["boxes_requested"]
                if ok and record:
                    record.unlink()
                clean += ok
                gaps_ms.append(gap_s * 1000.0)
                sent_gaps_ms.append(data["plc_link"]["max_heartbeat_gap_ms"] if data["plc_link"] else float("nan"))
                ratios.append(data["following_ratio_max"])
                detail = "" if ok else "  " + "; ".join([f"{f['kind']}: {f['detail']}" for f in data["faults"]] or [
                    f"no fault; {data['boxes_placed']}/{data['boxes_requested']} boxes placed, stack "
                    f"{'valid' if data['stack_valid'] else 'not valid'}"])
                print(f"  {transport} run {index + 1:2d}: {'clean' if ok else 'FAILED'}  heartbeat gap "
                      f"{gaps_ms[-1]:6.1f} ms at the PLC ({sent_gaps_ms[-1]:6.1f} ms as sent)  following "
                      f"{ratios[-1]:.3f} of limit  wall {walls[-1]:5.1f} s{detail}", flush=True)
            failed += count - clean
            if not count:
                continue
            print(f"{transport}: {clean}/{count} clean; longest heartbeat gap {max(gaps_ms):.1f} ms at the PLC "
                  f"({max(gaps_ms) / watchdog_ms:.2f} of the watchdog; {np.nanmax(sent_gaps_ms):.1f} ms as sent); "
                  f"worst following error {max(ratios):.3f} of its limit; wall {np.mean(walls):.1f} s per run")
    return 0 if failed == 0 else 1


def main(argv: list[str] | None = None) -> int:
    """Print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--requests", type=int, default=300, help="status reads per round-trip figure")
    parser.add_argument("--boxes", type=int, default=1, help="boxes in the sim vs PLC comparison")
    parser.add_argument("--no-runs", action="store_true", help="skip the sim vs PLC comparison")
    parser.add_argument("--stress", type=int, default=None, metavar="N",
                        help="instead: N smoke runs per transport under CPU burners and cell stalls")
    parser.add_argument("--stress-rtu", type=int, default=None, metavar="M", help="RTU runs with --stress (default N)")
    parser.add_argument("--stall-s", type=float, default=1.5, help="stall per image and per box plan (default 1.5)")
    parser.add_argument("--keep-failed", type=Path, default=None, metavar="DIR",
                        help="with --stress: record every run, keep a failed run's .rrd in DIR")
    parser.add_argument("--burners", type=int, default=None,
                        help="CPU burners with --stress (default: one per core), --encoder or --start-at-count "
                        "(default: none)")
    parser.add_argument("--encoder", action="store_true", help="instead: the belt encoder's timing error budget")
    parser.add_argument("--encoder-s", type=float, default=10.0, help="seconds of reads per link with --encoder")
    parser.add_argument("--start-at-count", action="store_true",
                        help="instead: the start error of a motion started at a belt count")
    parser.add_argument("--starts", type=int, default=20, help="starts per belt speed and method with --start-at-count")
    args = parser.parse_args(argv)
    if args.start_at_count:
        return start_at_count_errors(args.starts, args.burners)
    if args.encoder:
        return encoder_budget(args.encoder_s, args.burners)
    if args.stress is not None:
        rtu = args.stress if args.stress_rtu is None else args.stress_rtu
        if args.keep_failed:
            args.keep_failed.mkdir(parents=True, exist_ok=True)
        return stress({"TCP": args.stress, "RTU": rtu}, args.stall_s, args.burners, args.keep_failed)
    print_link_table()
    with EmulatorThread.tcp() as emulator:
        measure_link("TCP loopback", emulator.url, emulator, args.requests)
    with PtyPair() as pty, EmulatorThread.serial(pty.b_path) as emulator:
        measure_link("RTU pty", emulator.url.replace(pty.b_path, pty.a_path), emulator, args.requests)
    if not args.no_runs:
        compare_runs(args.boxes)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
