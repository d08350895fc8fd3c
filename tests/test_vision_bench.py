"""The vision benchmark runs and prints its per-frame figures."""

import importlib.util
from pathlib import Path

BENCH = Path(__file__).resolve().parent.parent / "tools" / "bench_vision.py"


def test_bench_vision_prints_render_and_detection_times(capsys):
    spec = importlib.util.spec_from_file_location("bench_vision", BENCH)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.main(["smoke", "--frames", "2"]) == 0
    out = capsys.readouterr().out
    for figure in ("render (TinyRenderer)", "imaging", "detection", "calibrate"):
        assert figure in out and "ms/frame" in out
