"""Wall time of every bundled fault scenario next to the fault-free smoke run, and what each ended in.

Usage: python tools/bench_faults.py [--plc]   (--plc adds the real-time PLC-emulator scenarios)
"""

from __future__ import annotations

import argparse

from hil.config import load_scenario
from hil.paths import scenarios_dir
from hil.runner import execute_run


def main(argv=None) -> int:
    """Run the scenarios unrecorded and print one line each: wall and simulated time, boxes, faults."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plc", action="store_true", help="include the PLC-emulator scenarios (real time)")
    args = parser.parse_args(argv)
    paths = [scenarios_dir() / "smoke.toml", *sorted((scenarios_dir() / "faults").glob("*.toml"))]
    print(f"{'scenario':28s} {'wall s':>7s} {'sim s':>7s} {'placed':>6s}  faults (kind/recovery)")
    for path in paths:
        scenario = load_scenario(path)
        if scenario.backend.kind == "plc" and not args.plc:
            continue
        report = execute_run(scenario, record=None)
        faults = " ".join(f"{f.kind}/{f.recovery}" for f in report.faults if f.recovery) or "-"
        print(f"{scenario.name:28s} {report.wall_time_s:7.2f} {report.sim_time_s:7.1f} "
              f"{report.boxes_placed:>3d}/{report.boxes_requested:<2d}  {faults}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
