"""Sweep throughput: runs per minute with 1 and 2 workers, on the local process pool and on Ray.

    python tools/bench_sweep.py [SCENARIO] [--runs N] [--engines local ray] [--workers 1 2]

Wall time includes starting the workers (and the local Ray instance), as a user sees it.
"""

from __future__ import annotations

import argparse
import importlib.util

from hil.config import load_scenario
from hil.sweep import ENGINES, run_sweep


def main(argv: list[str] | None = None) -> int:
    """Run the same seeded sweep per engine and worker count, and print runs per minute."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", nargs="?", default="smoke")
    parser.add_argument("--runs", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--engines", nargs="+", choices=ENGINES, default=list(ENGINES))
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario)
    print(f"{scenario.name}: {args.runs} runs of {scenario.boxes.count} boxes, seed {args.seed}")
    print(f"{'engine':<8}{'workers':>8}{'wall s':>10}{'runs/min':>10}{'succeeded':>11}")
    for engine in args.engines:
        if engine == "ray" and importlib.util.find_spec("ray") is None:
            print(f"{engine:<8}  skipped: Ray not installed (pip install -e '.[ray]')")
            continue
        for workers in args.workers:
            data, _ = run_sweep(scenario, runs=args.runs, seed=args.seed, engine=engine, workers=workers)
            rate = 60.0 * data["runs"] / data["wall_time_s"]
            succeeded = f"{data['succeeded']}/{data['runs']}"
            print(f"{engine:<8}{workers:>8}{data['wall_time_s']:>10.1f}{rate:>10.1f}{succeeded:>11}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
