"""`hil validate` wall time on the default scenario, an unreachable pallet and a 1000-box pallet.

    python tools/bench_validate.py [--repeat N] [--rows R] [--cols C] [--layers L]

Each case runs `python -m hil validate` in a fresh process (start-up included, as a user sees it)
and prints its best wall time next to the default scenario's, as a ratio, so figures from a busy
machine still compare. The cases are scenario files extending the bundled default:
- unreachable: the pallet moved to (2000, 2000) mm;
- big pallet: rows x cols x layers boxes of 20 x 20 x 5 mm at a 21 mm pitch, on a pallet they fit;
- big pattern: the same pattern with the default 50 x 60 mm boxes, far wider than the pallet and
  the arm's reach (the case that took minutes before the validator was vectorised).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hil.paths import bundled_scenario

_BIG_BOX_MM = 20.0
_BIG_PITCH_MM = 21.0


def case_files(directory: Path, rows: int, cols: int, layers: int) -> dict[str, Path]:
    """Write the benchmark's scenario files into `directory`; label -> path, default first."""
    base = f'extends = "{bundled_scenario("default").as_posix()}"\n'
    pattern = f"[pallet.pattern]\nrows = {rows}\ncols = {cols}\nlayers = {layers}\n"
    count = f"[boxes]\ncount = {rows * cols * layers}\n"
    side_x_mm, side_y_mm = (n * _BIG_PITCH_MM for n in (cols, rows))
    texts = {
        "unreachable pallet": base + "[pallet]\ncentre_x_mm = 2000.0\ncentre_y_mm = 2000.0\n",
        f"{rows * cols * layers}-box pallet": base
        + count
        + f"size_mm = [{_BIG_BOX_MM}, {_BIG_BOX_MM}, 5.0]\n[pallet]\nsize_mm = [{side_x_mm}, {side_y_mm}]\n"
        + pattern
        + f"pitch_x_mm = {_BIG_PITCH_MM}\npitch_y_mm = {_BIG_PITCH_MM}\n",
        f"{rows * cols * layers}-box pattern, default boxes": base + count + pattern,
    }
    files = {"default": bundled_scenario("default")}
    for i, (label, text) in enumerate(texts.items()):
        path = directory / f"case{i}.toml"
        path.write_text(text)
        files[label] = path
    return files


def time_validate(scenario: Path, json_path: Path) -> tuple[float, dict]:
    """Wall time (s) of one `hil validate` process and its JSON result."""
    start = time.perf_counter()
    result = subprocess.run(
        [sys.executable, "-m", "hil", "validate", str(scenario), "--json", str(json_path)],
        capture_output=True,
        text=True,
        timeout=3600,
    )
    wall_s = time.perf_counter() - start
    if result.returncode not in (0, 1):
        raise SystemExit(f"hil validate {scenario} failed (exit {result.returncode}): {result.stderr.strip()}")
    return wall_s, json.loads(json_path.read_text())


def main(argv: list[str] | None = None) -> int:
    """Time every case and print wall time, ratio to the default scenario and the verdict."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="runs per case; the best is reported")
    parser.add_argument("--rows", type=int, default=10)
    parser.add_argument("--cols", type=int, default=10)
    parser.add_argument("--layers", type=int, default=10)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        files = case_files(Path(tmp), args.rows, args.cols, args.layers)
        print(f"{'case':<36}{'cells':>7}{'wall s':>9}{'x default':>11}  verdict")
        default_s = None
        for label, path in files.items():
            runs = [time_validate(path, Path(tmp) / "out.json") for _ in range(max(args.repeat, 1))]
            wall_s, data = min(runs, key=lambda run: run[0])
            default_s = default_s or wall_s
            verdict = "feasible" if data["feasible"] else "infeasible"
            if data["suggestion"]:
                verdict += f", shift ({data['suggestion']['dx_mm']:+.1f}, {data['suggestion']['dy_mm']:+.1f}) mm"
            print(f"{label:<36}{len(data['cells']):>7}{wall_s:>9.2f}{wall_s / default_s:>11.2f}  {verdict}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
