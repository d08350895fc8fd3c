"""tools/bench_plc.py: the link figures with the watchdog armed throughout, and the stress mode's tally."""

from toolbox import load_tool


def _bench():
    return load_tool("bench_plc")


def test_link_figures_outlast_the_watchdog_because_the_heartbeat_keeps_going(capsys):
    # 1000 RTU status reads take longer than the 2 s watchdog the bench arms.
    assert _bench().main(["--requests", "1000", "--no-runs"]) == 0
    out = capsys.readouterr().out
    assert "TCP loopback: status read" in out and "RTU pty: status read" in out
    assert "command to first pulse" in out


def test_stress_mode_reports_clean_runs_heartbeat_gap_and_following_ratio(capsys, tmp_path):
    kept = tmp_path / "kept"
    assert _bench().main(["--stress", "1", "--stress-rtu", "0", "--stall-s", "0.2", "--burners", "1",
                          "--keep-failed", str(kept)]) == 0
    out = capsys.readouterr().out
    assert "TCP: 1/1 clean" in out
    assert "longest heartbeat gap" in out and "of the watchdog" in out and "of its limit" in out
    assert kept.is_dir() and list(kept.iterdir()) == []  # recorded, and the clean run's recording not kept
