"""`hil run --backend plc`: the smoke scenario through the PLC mailbox over Modbus TCP and RTU.

The emulator (in a process of its own, as a PLC is) runs the mailbox in real time; the pybullet
twin follows its pulse counters.
"""

import pytest

from hil.plc.emulator import EmulatorProcess
from hil.recording import summarize_recording


@pytest.fixture(scope="module")
def sim_verdict(tmp_path_factory):
    """The smoke scenario's report on the simulator, for comparison."""
    import json

    from hil.cli import main

    path = tmp_path_factory.mktemp("sim") / "r.json"
    assert main(["run", "smoke", "--no-record", "--json", str(path)]) == 0
    return json.loads(path.read_text())


def _same_verdict(plc, sim):
    assert plc["backend"] == "plc"
    assert (plc["boxes_placed"], plc["stack_valid"]) == (sim["boxes_placed"], sim["stack_valid"]) == (3, True)
    assert plc["faults"] == []
    assert plc["placement_error_mm"]["max"] <= 2.0


def test_smoke_over_tcp_to_the_embedded_emulator_matches_the_sim_verdict(hil, tmp_path, sim_verdict):
    result = hil("run", "smoke", "--backend", "plc", "--save", str(tmp_path / "plc.rrd"), json=True)
    assert result.code == 0, result.out
    _same_verdict(result.data, sim_verdict)
    assert "dry run in simulation: ok" in result.out
    # Real time: the cycle matches the plan within the PLC's scheduling slack.
    assert abs(result.data["cycle_time_s"]["mean"] - sim_verdict["cycle_time_s"]["mean"]) < 0.5
    summary = summarize_recording(tmp_path / "plc.rrd")
    assert summary["entities"]["plots/plc/latency_ms/status"] > 100
    for axis in ("z", "j1", "j2", "j3"):
        commanded = summary["entities"][f"plots/plc/pulses/{axis}/commanded"]
        assert commanded == summary["entities"][f"plots/plc/pulses/{axis}/reported"] > 100


def test_smoke_over_rtu_through_a_pty_pair_matches_the_sim_verdict(hil, sim_verdict):
    with EmulatorProcess("rtu") as plc:  # the PLC and its end of the null-modem in a process of their own
        assert plc.url.startswith("rtu:///dev/pts/")
        result = hil("run", "smoke", "--backend", "plc", "--plc", plc.url, "--no-record", json=True)
    assert result.code == 0, result.out
    _same_verdict(result.data, sim_verdict)
