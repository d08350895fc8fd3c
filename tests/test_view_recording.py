"""tools/view_recording.py: its arguments and a clear error when no viewer can be started.

The screenshots themselves need a Vulkan driver (a GPU or mesa-vulkan-drivers): not tested here.
"""

from __future__ import annotations

import importlib.util
import stat
from pathlib import Path

import pytest

TOOL = Path(__file__).resolve().parent.parent / "tools" / "view_recording.py"


@pytest.fixture(scope="module")
def tool():
    """The tool as a module."""
    spec = importlib.util.spec_from_file_location("view_recording", TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def recording(tmp_path):
    """A file standing in for a recording (the viewer is never reached with it)."""
    path = tmp_path / "run.rrd"
    path.write_bytes(b"")
    return path


def test_a_missing_recording_is_a_one_line_error_with_exit_2(tool, tmp_path, capsys):
    missing = tmp_path / "none.rrd"
    assert tool.main([str(missing)]) == 2
    err = capsys.readouterr().err
    assert err.strip() == f"view_recording: {missing}: recording not found"


@pytest.mark.parametrize("argv", [["--at", "-1"], ["--at", "soon"], ["--size", "640"], ["--size", "10x10"]],
                         ids=["negative-time", "not-a-time", "no-height", "too-small"])
def test_bad_arguments_exit_2_naming_the_value(tool, recording, capsys, argv):
    with pytest.raises(SystemExit) as raised:
        tool.main([str(recording), *argv])
    assert raised.value.code == 2
    assert argv[1] in capsys.readouterr().err


def test_a_viewer_that_is_not_there_is_a_clear_error_with_exit_1(tool, recording, tmp_path, capsys):
    absent = tmp_path / "no" / "rerun"
    assert tool.main([str(recording), "--viewer", str(absent)]) == 1
    assert capsys.readouterr().err.strip() == f"view_recording: {absent}: no rerun viewer there"


def test_a_viewer_without_graphics_is_reported_with_the_driver_to_install(tool, recording, tmp_path, capsys):
    # What the real viewer prints and does on a machine without any Vulkan adapter.
    fake = tmp_path / "rerun"
    fake.write_text("#!/bin/sh\necho 'thread main panicked: No graphics adapter was found' >&2\nexit 101\n")
    fake.chmod(fake.stat().st_mode | stat.S_IXUSR)
    assert tool.main([str(recording), "--viewer", str(fake), "--out", str(tmp_path / "shot.png")]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "exited (code 101)" in err and "No graphics adapter was found" in err and "mesa-vulkan-drivers" in err
    assert not (tmp_path / "shot.png").exists()


def test_one_time_writes_the_named_picture_and_several_one_picture_each(tool):
    out = Path("docs") / "shot.png"
    assert tool.picture_paths(out, [12.5]) == [out]
    assert tool.picture_paths(out, [1.0, 4.25]) == [Path("docs/shot_1s.png"), Path("docs/shot_4.25s.png")]
