"""Open a recording in the real rerun viewer, headless, and save screenshots of it at given times.

The viewer is the `rerun` executable of rerun-sdk, started with `--headless` on a free 127.0.0.1
port and stopped afterwards. Without a GPU it renders in software through Vulkan (Debian:
`apt-get install mesa-vulkan-drivers`), a few seconds per screenshot. The layout is the one
stored in the recording; the views' own problems (`get_state().views[i].reports`) are printed.

    python tools/view_recording.py RECORDING [--at SECONDS ...] [--out PNG] [--size WxH] [--hide-side-panels]
                                   [--viewer PATH]

With one time (default: the end of the recording) the picture goes to `--out` (default: the
recording's name with `.png`); with several, to `<out stem>_<time>s.png` beside it.
Exit 0 when every picture is saved, 1 when the viewer cannot be started or fails, 2 for bad input.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rerun.experimental import ViewerClient

TIMELINE = "sim_time"
START_TIMEOUT_S = 60.0
LOAD_TIMEOUT_S = 120.0
SETTLE_PAINTS = 8
_POLL_S = 0.25


class ViewerError(RuntimeError):
    """The headless viewer could not be started, or did not do what it was asked."""


def main(argv: list[str] | None = None) -> int:
    """Save screenshots of RECORDING in the headless rerun viewer; see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recording", type=Path, help="an .rrd file")
    parser.add_argument("--at", type=_seconds, action="append", metavar="SECONDS",
                        help="simulated time of a screenshot, s (repeatable; default: the end)")
    parser.add_argument("--out", type=Path, help="PNG to write (default: RECORDING with .png)")
    parser.add_argument("--size", type=_size, default=(1920, 1080), metavar="WxH",
                        help="viewer size in logical points (default 1920x1080)")
    parser.add_argument("--viewer", type=Path, help="the rerun executable (default: the one beside this Python)")
    parser.add_argument("--hide-side-panels", action="store_true",
                        help="collapse the blueprint and selection panels (more room for the views)")
    args = parser.parse_args(argv)
    if not args.recording.is_file():
        print(f"view_recording: {args.recording}: recording not found", file=sys.stderr)
        return 2
    out = args.out or args.recording.with_suffix(".png")
    try:
        executable = _viewer_executable(args.viewer)
        with HeadlessViewer(executable, size=args.size) as viewer:
            end_s = viewer.open(args.recording.resolve())
            if args.hide_side_panels:
                viewer.hide_side_panels()
            times_s = args.at or [end_s]
            for t_s, png in zip(times_s, picture_paths(out, times_s)):
                viewer.screenshot(t_s, png.resolve())
                print(f"wrote {png} (sim_time {t_s:g} s)")
            for problem in viewer.problems():
                print(f"viewer: {problem}")
    except ViewerError as exc:
        print(f"view_recording: {exc}", file=sys.stderr)
        return 1
    return 0


def picture_paths(out: Path, times_s: list[float]) -> list[Path]:
    """Where each screenshot goes: `out` for a single time, `<out stem>_<time>s.png` beside it for several."""
    if len(times_s) == 1:
        return [out]
    return [out.with_name(f"{out.stem}_{t_s:g}s{out.suffix or '.png'}") for t_s in times_s]


class HeadlessViewer:
    """A headless `rerun` viewer process on a free loopback port, driven by `rerun.experimental.ViewerClient`."""

    def __init__(self, executable: Path, *, size: tuple[int, int] = (1920, 1080)):
        self.executable, self.size = executable, size
        self._process: subprocess.Popen | None = None
        self._log = None
        self._client = None

    def __enter__(self) -> HeadlessViewer:
        port = _free_port()
        self._log = tempfile.TemporaryFile(mode="w+")
        command = [str(self.executable), "--headless", "--bind", "127.0.0.1", "--port", str(port),
                   "--hide-welcome-screen", "--window-size", f"{self.size[0]}x{self.size[1]}"]
        try:
            # Its own process group: the venv's `rerun` is a launcher that runs the viewer as a child.
            self._process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=self._log,
                                             stderr=subprocess.STDOUT, start_new_session=True)
        except OSError as exc:
            self._log.close()
            raise ViewerError(f"cannot start the rerun viewer {self.executable} ({exc.strerror or exc})") from None
        try:
            url = f"rerun+http://127.0.0.1:{port}/proxy"
            self._client = self._wait(START_TIMEOUT_S, "answer", lambda: ViewerClient(url))
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self._process is not None:
            _stop_group(self._process)
            self._process = None
        if self._log is not None:
            self._log.close()
            self._log = None

    def open(self, path: Path) -> float:
        """Load a recording and wait until it is loaded; returns the end of its `sim_time` timeline, s."""
        try:
            self._client.open(str(path))
        except Exception as exc:  # the client raises plain RuntimeErrors and gRPC errors alike
            raise ViewerError(f"{path}: the viewer cannot open it ({_one_line(exc)})") from None
        state = self._wait(LOAD_TIMEOUT_S, f"load {path}", self._loaded)
        timeline = next(t for r in state.recordings for t in r.timelines if t.name == TIMELINE)
        return timeline.end / 1e9

    def screenshot(self, t_s: float, png: Path) -> None:
        """Move the time cursor to `t_s` (paused) and save the whole viewer as a PNG once it has settled."""
        png.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._client.set_time(TIMELINE, duration=t_s, play_state="paused")
            # The viewer fetches a file's chunks on demand and paints what it has: repaint until two
            # frames in a row are the same.
            with tempfile.TemporaryDirectory() as tmp:
                previous = None
                for attempt in range(SETTLE_PAINTS):
                    frame = Path(tmp) / f"{attempt}.png"
                    self._client.save_screenshot(str(frame))
                    if not frame.is_file():
                        raise ViewerError(f"the viewer did not write {frame}")
                    pixels = frame.read_bytes()
                    if pixels == previous:
                        break
                    previous = pixels
                else:
                    print(f"view_recording: the picture at {t_s:g} s was still changing after {SETTLE_PAINTS} paints",
                          file=sys.stderr)
                png.write_bytes(previous)
        except ViewerError:
            raise
        except Exception as exc:  # the client raises plain RuntimeErrors and gRPC errors alike
            raise ViewerError(f"screenshot at {t_s:g} s failed ({_one_line(exc)})") from None

    def hide_side_panels(self) -> None:
        """Collapse the blueprint and selection panels, leaving the views and the time panel."""
        for command in ("ui.toggle_blueprint_panel", "ui.toggle_selection_panel"):
            self._client.run_command(command)

    def problems(self) -> list[str]:
        """What the views report they could not draw, one line each."""
        state = self._client.get_state()
        return [f"{view.name}: {report.severity}: {report.summary}" for view in state.views for report in view.reports]

    def _loaded(self):
        state = self._client.get_state()
        timelines = [t for r in state.recordings for t in r.timelines if t.name == TIMELINE and t.end is not None]
        return state if timelines and not state.loading else None

    def _wait(self, timeout_s: float, what: str, probe):
        """`probe()` until it returns something, while the process lives; ViewerError on exit or timeout."""
        deadline = time.monotonic() + timeout_s
        last = None
        while time.monotonic() < deadline:
            if self._process.poll() is not None:
                raise ViewerError(f"the rerun viewer exited (code {self._process.returncode}) before it could {what}: "
                                  f"{self._last_words()}")
            try:
                answer = probe()
            except Exception as exc:  # not listening yet
                last = exc
            else:
                if answer is not None:
                    return answer
            time.sleep(_POLL_S)
        detail = f" ({_one_line(last)})" if last is not None else ""
        raise ViewerError(f"the rerun viewer did not {what} within {timeout_s:.0f} s{detail}")

    def _last_words(self) -> str:
        self._log.seek(0)
        lines = [re.sub(r"\x1b\[[0-9;]*m", "", line).strip() for line in self._log.read().splitlines()]
        errors = [line for line in lines if "panic" in line.lower() or "error" in line.lower()] or lines
        text = errors[-1] if errors else "no output"
        if "graphics adapter" in text.lower() or "vulkan" in text.lower():
            text += " -- a headless viewer needs Vulkan; without a GPU install mesa-vulkan-drivers"
        return text


def _viewer_executable(given: Path | None) -> Path:
    if given is not None:
        if not given.is_file():
            raise ViewerError(f"{given}: no rerun viewer there")
        return given
    beside = Path(sys.executable).with_name("rerun")
    if beside.is_file():
        return beside
    found = shutil.which("rerun")
    if found is None:
        raise ViewerError("the rerun viewer is not installed (it comes with the rerun-sdk package)")
    return Path(found)


def _stop_group(process: subprocess.Popen) -> None:
    """SIGTERM to the viewer's process group (the launcher and the viewer), SIGKILL to what is left after a grace."""
    _signal_group(process.pid, signal.SIGTERM)
    with contextlib.suppress(subprocess.TimeoutExpired):
        process.wait(timeout=10.0)
    deadline = time.monotonic() + 5.0
    while _signal_group(process.pid, 0) and time.monotonic() < deadline:
        time.sleep(_POLL_S)
    _signal_group(process.pid, signal.SIGKILL)
    process.wait()


def _signal_group(pgid: int, sig: int) -> bool:
    """Send `sig` to a process group; False when the group is gone."""
    try:
        os.killpg(pgid, sig)
    except ProcessLookupError:
        return False
    return True


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a time in seconds") from None
    if not value >= 0.0:
        raise argparse.ArgumentTypeError(f"{text!r}: the time must be >= 0 s")
    return value


def _size(text: str) -> tuple[int, int]:
    match = re.fullmatch(r"(\d+)x(\d+)", text)
    if match is None or min(int(match[1]), int(match[2])) < 200:
        raise argparse.ArgumentTypeError(f"{text!r} is not a size like 1920x1080 (at least 200x200)")
    return int(match[1]), int(match[2])


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


if __name__ == "__main__":
    raise SystemExit(main())
