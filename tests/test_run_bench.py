"""The run benchmark runs a scenario end to end and prints the real-time factor and the breakdown."""

from toolbox import load_tool


def _bench():
    return load_tool("bench_run")


def test_bench_run_prints_wall_time_real_time_factor_size_and_every_part(capsys, tmp_path):
    out_path = tmp_path / "bench.rrd"
    assert _bench().main(["smoke", "--boxes", "1", "--out", str(out_path)]) == 0
    out = capsys.readouterr().out
    assert "1/1 boxes placed" in out
    for label in ("wall time:", "simulated time:", "real-time factor:", "recording size:", "physics", "rendering",
                  "vision", "recording", "cell hook", "planning", "start-up", "calibration", "other"):
        assert label in out, label
    assert out_path.stat().st_size > 0


def test_bench_run_puts_the_original_functions_back_after_the_run():
    bench = _bench()
    before = [getattr(owner, name) for owner, name, _ in bench._targets()]
    with bench.timed_parts(bench.PartClock()):
        pass
    assert [getattr(owner, name) for owner, name, _ in bench._targets()] == before


def test_bench_run_repeated_reports_every_run_and_the_best_factor(capsys):
    assert _bench().main(["smoke", "--boxes", "1", "--no-record", "--repeat", "2"]) == 0
    out = capsys.readouterr().out
    runs_line = next(line for line in out.splitlines() if line.startswith("runs:"))
    assert runs_line.count(",") == 1 and "best real-time factor" in runs_line
    assert "recording size:    none" in out
