"""The emulators run the IL program: `hil plc-emulator --program`, the embedded emulator process,
and a program with another mailbox version is refused by the PC (the program, not Python, answers)."""

from pathlib import Path

import pytest
from softplc_pc import program_path

from hil.plc.client import PlcClient
from hil.plc.emulator import EmulatorProcess, EmulatorThread
from hil.plc.registers import FIELDS, MAILBOX_VERSION


@pytest.fixture
def version_7(tmp_path) -> Path:
    """A copy of the shipped program that says mailbox version 7."""
    text = program_path().read_text(encoding="utf-8")
    shipped = f"MOV K{MAILBOX_VERSION} D100"
    assert text.count(shipped) == 1
    path = tmp_path / "scara_mailbox_v7.il"
    path.write_text(text.replace(shipped, "MOV K7 D100"), encoding="utf-8")
    return path


def test_a_program_with_another_mailbox_version_makes_the_run_refuse_the_plc(hil, version_7):
    with EmulatorThread.tcp(program=version_7) as plc:
        result = hil("run", "smoke", "--backend", "plc", "--plc", plc.url, "--no-record", json=True)
    assert result.code == 1
    assert [f["kind"] for f in result.data["faults"]] == ["plc_connect"]
    assert f"mailbox version 7, expected {MAILBOX_VERSION}" in result.data["faults"][0]["detail"]
    assert result.data["boxes_placed"] == 0


def test_the_emulator_process_runs_the_program_it_is_given(version_7):
    with EmulatorProcess("tcp", program=version_7) as plc:
        client = PlcClient(plc.url)
        assert client._modbus.connect()
        try:
            assert client.read_words(FIELDS["version"].d, 1) == [7]
        finally:
            client.close()


def test_plc_emulator_serves_the_program_given_with_program(hil, version_7):
    result = hil("plc-emulator", "--port", "0", "--duration-s", "0.3", "--program", str(version_7), json=True)
    assert result.code == 0, result.out
    assert result.data["mailbox_version"] == 7 and result.data["program"] == str(version_7)
    assert 0 < result.data["estimated_scan_us"]["mean"] <= result.data["estimated_scan_us"]["max"]
    assert "estimated DVP-SV2 scan time" in result.out


def test_plc_emulator_refuses_a_program_it_cannot_run(hil, tmp_path):
    bad = tmp_path / "bad.il"
    bad.write_text("LD M1000\nFROB D0\nFEND\n", encoding="utf-8")
    result = hil("plc-emulator", "--port", "0", "--duration-s", "0.3", "--program", str(bad))
    assert result.code == 2
    assert f"--program {bad}:2: FROB D0: unknown instruction FROB" in result.err


def test_plc_emulator_serves_the_python_model_with_model(hil):
    result = hil("plc-emulator", "--port", "0", "--duration-s", "0.3", "--model", json=True)
    assert result.code == 0 and result.data["mailbox_version"] == MAILBOX_VERSION and "program" not in result.data
