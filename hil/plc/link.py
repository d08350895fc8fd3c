"""`PlcLink`: the one thread that talks to the PLC, so the PC keeps its promises to it whatever else runs.

The link owns a `PlcAxisDriver` (and through it the Modbus client). Its thread services the
driver at a fixed period: heartbeat, status poll, segment downloads and starts. Everything else
(the cell, vision, planning, rendering, the twin's physics, the stack settle, the report) runs
on other threads and reaches the PLC only through the link:

- `call(fn)` runs `fn(driver)` on the link thread between two services and returns its result
  (or raises its exception) to the caller: phases, arming, the valve, stop, recover.
- `reports()` hands over every status read since the last call, each stamped by the client with
  the time the PLC answered (`PlcStatus.read_at_s`) and carrying the progress of every queued
  phase, so a consumer that was busy for a second still judges each reading at its own time.

The client also sends a heartbeat between any two requests of a long exchange (a table download
over a slow serial line, an acknowledgement wait), so no single exchange starves the watchdog.
The watchdog still trips when the whole process is killed or frozen: nothing outside this
process keeps the heartbeat going.

A lost link (no reply, a broken connection) ends the thread: `error` says why, every later
`call` raises it. A START the PLC refuses ends the queued motion and is reported once in the
next report's `refusal`; the link goes on polling.
"""

from __future__ import annotations

import queue
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any, TypeVar

from hil.plc.client import PlcCommError, PlcError, PlcRejected, PlcStatus
from hil.plc.driver import PhaseProgress, PlcAxisDriver

T = TypeVar("T")

# How long a caller waits for a call to be served before the link is taken to be hung; far more
# than the longest exchange (a stop ramp wait in `recover`, plus reply timeouts).
CALL_TIMEOUT_S = 20.0
# The interpreter hands over between threads at least this often while the link is open (Python's
# default is 5 ms). A Modbus exchange needs the interpreter a dozen times (send, select, read,
# decode); against CPU-bound Python on another thread each hand-over waits a full interval, and at
# 5 ms that alone stretched heartbeat gaps to 250 ms under stress.
SWITCH_INTERVAL_S = 0.001
# Reports kept for a consumer that does not read them (older ones are dropped first).
MAX_REPORTS = 2000


@dataclass(frozen=True)
class LinkReport:
    """One serviced poll: the stamped status, the progress of the queued phases, and a refused START."""

    status: PlcStatus
    progress: dict[int, PhaseProgress]
    refusal: str | None = None


class PlcLink:
    """A driver serviced on its own thread every `driver.poll_s`; other threads use `call` and `reports`."""

    def __init__(self, driver: PlcAxisDriver):
        self.driver = driver
        self._jobs: queue.SimpleQueue[tuple[Callable[[PlcAxisDriver], Any], Future] | None] = queue.SimpleQueue()
        self._reports: queue.Queue[LinkReport] = queue.Queue(maxsize=MAX_REPORTS)
        self._latest: LinkReport | None = None
        self._thread = threading.Thread(target=self._serve, name="plc-link", daemon=True)
        self._closing = False
        self._switch_interval_s = sys.getswitchinterval()
        self.error: PlcError | None = None
        driver.client.keepalive_s = driver.poll_s

    def start(self) -> "PlcLink":
        """Start servicing the driver; returns self."""
        sys.setswitchinterval(min(self._switch_interval_s, SWITCH_INTERVAL_S))
        self._thread.start()
        return self

    # ------------------------------------------------------------ used from other threads

    def call(self, fn: Callable[[PlcAxisDriver], T], *, timeout_s: float = CALL_TIMEOUT_S) -> T:
        """Run `fn(driver)` on the link thread and return its result; raises what it raised, or the link's error."""
        if self.error is not None:
            raise self.error
        if not self._thread.is_alive():
            raise PlcCommError("the PLC link is closed")
        done: Future = Future()
        self._jobs.put((fn, done))
        return done.result(timeout=timeout_s)

    def reports(self, *, wait_s: float = 0.0) -> list[LinkReport]:
        """Every report since the last call, oldest first; waits up to `wait_s` for the first."""
        out: list[LinkReport] = []
        try:
            out.append(self._reports.get(timeout=wait_s) if wait_s > 0 else self._reports.get_nowait())
            while True:
                out.append(self._reports.get_nowait())
        except queue.Empty:
            pass
        return out

    @property
    def poll_s(self) -> float:
        """The poll and heartbeat period (the driver's: set from the measured link at open)."""
        return self.driver.poll_s

    @property
    def latest(self) -> LinkReport | None:
        """The newest report (None before the first poll)."""
        return self._latest

    @property
    def alive(self) -> bool:
        """True while the thread services the PLC."""
        return self._thread.is_alive()

    def close(self, timeout_s: float = 5.0) -> None:
        """Close the driver's link on the link thread (disarming the watchdog) and end the thread; safe twice."""
        if self._thread.is_alive():
            self._jobs.put(None)
            self._thread.join(timeout=timeout_s)
        elif not self._closing:
            self._closing = True
            self.driver.close()
        sys.setswitchinterval(self._switch_interval_s)

    # ------------------------------------------------------------ the link thread

    def _serve(self) -> None:
        next_poll_s = time.monotonic()
        try:
            while True:
                job = self._next_job(next_poll_s - time.monotonic())
                if job is None and self._closing:
                    return
                if job is not None:
                    self._run(*job)
                    continue
                self._poll()
                # A late poll moves the schedule on rather than bursting to catch up.
                next_poll_s = max(next_poll_s + self.poll_s, time.monotonic())
        except PlcCommError as exc:
            self.error = exc
        except Exception as exc:  # noqa: BLE001  (any failure here ends the link; the caller is told)
            self.error = PlcCommError(f"PLC link failed: {type(exc).__name__}: {exc}")
        finally:
            self._fail_pending()
            if self._closing or self.error is not None:
                self.driver.close()

    def _next_job(self, wait_s: float):
        try:
            job = self._jobs.get(timeout=wait_s) if wait_s > 0 else self._jobs.get_nowait()
        except queue.Empty:
            return None
        if job is None:
            self._closing = True
        return job

    def _run(self, fn: Callable[[PlcAxisDriver], Any], done: Future) -> None:
        try:
            done.set_result(fn(self.driver))
        except PlcCommError as exc:
            done.set_exception(exc)
            raise
        except BaseException as exc:  # noqa: BLE001  (handed to the caller)
            done.set_exception(exc)

    def _poll(self) -> None:
        refusal = None
        try:
            status = self.driver.service()
        except PlcRejected as exc:
            refusal, status = str(exc), self.driver.status
        if status is None:
            return
        report = LinkReport(status, self.driver.all_progress(), refusal)
        self._latest = report
        if self._reports.full():
            self._reports.get_nowait()
        self._reports.put_nowait(report)

    def _fail_pending(self) -> None:
        error = self.error or PlcCommError("the PLC link is closed")
        while True:
            try:
                job = self._jobs.get_nowait()
            except queue.Empty:
                return
            if job is not None:
                job[1].set_exception(error)
