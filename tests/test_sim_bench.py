"""The physics benchmark runs and prints steps per second and the real-time factor."""

import importlib.util
from pathlib import Path

BENCH = Path(__file__).resolve().parent.parent / "tools" / "bench_physics.py"


def test_bench_physics_prints_steps_per_second_and_real_time_factor(capsys):
    spec = importlib.util.spec_from_file_location("bench_physics", BENCH)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.main(["smoke", "--seconds", "0.1", "--belt-boxes", "1"]) == 0
    out = capsys.readouterr().out
    assert "full scene: 3-box stack, 1 on belt, robot carrying a box" in out
    assert out.count("steps/s") == 4 and out.count("x real time") == 4
