"""`PlcLink`: the one process that talks to the PLC, so the PC keeps its promises to it whatever else runs.

The link owns a `PlcAxisDriver` (and through it the Modbus client) in a child process of its own.
Its loop services the driver at a fixed period: heartbeat, status poll, segment downloads and
starts. Everything else (the cell, vision, planning, rendering, the twin's physics, the stack
settle, the report) runs in the parent and reaches the PLC only through the link:

- `call(fn, *args)` runs `fn(driver, *args)` in the link process between two services and
  returns its result (or raises its exception) to the caller; `fn` is a module-level function
  (it crosses the process boundary by name), such as the operations below.
- `reports()` hands over every status read since the last call, each stamped in the link process
  with the time the PLC answered (`PlcStatus.read_at_s`, the shared monotonic clock) and carrying
  the progress of every queued phase, so a parent that was busy for a second still judges each
  reading at its own time.

The link process is `python -m hil.plc.link FD`, talking pickled messages over a socket pair.
Why a process and not a thread: pybullet's renderer and stepper hold the interpreter lock for a
whole call (66 ms for one 640 × 480 frame here), and on a loaded machine the lock's holder can be
descheduled while it holds it; a thread that needs the lock for every Modbus exchange then misses
heartbeats by hundreds of milliseconds. The link process shares no lock with the parent.

The client also sends a heartbeat between any two requests of a long exchange (a table download
over a slow serial line, an acknowledgement wait), so no single exchange starves the watchdog.
The watchdog still trips when the PC dies: when the parent process ends (its pipe closes) the
link asks for a stop and exits; while it is frozen (stopped by a signal) the link sends nothing.

A lost link (no reply, a broken connection) ends the link process: `error` says why, every later
`call` raises it. A START the PLC refuses ends the queued motion and is reported once in the next
report's `refusal`; the link goes on polling.
"""

from __future__ import annotations

import math
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any, TypeVar

import numpy as np

from hil.plc.client import PlcClient, PlcCommError, PlcError, PlcRejected, PlcStatus, Traffic
from hil.plc.driver import LinkTiming, PhaseProgress, PlcAxisDriver
from hil.plc.pulses import PulseScale

T = TypeVar("T")

# How long a caller waits for a call to be served before the link is taken to be hung; far more
# than the longest exchange (a stop ramp wait in `recover`, plus reply timeouts).
CALL_TIMEOUT_S = 20.0
# How long the link process may take to start and connect (a fresh interpreter imports numpy and
# pymodbus; a busy machine is slow at it).
START_TIMEOUT_S = 60.0
# Reports kept for a consumer that does not read them (older ones are dropped first).
MAX_REPORTS = 2000
# A request without a reply is sent again while this share of the PLC's watchdog time is not spent: the link
# is lost only when the PLC's own watchdog is about to stop the axes, not when a PLC (or its emulator on a busy
# machine) answers two reply timeouts late.
WATCHDOG_RETRY_SHARE = 0.8


@dataclass(frozen=True)
class LinkSettings:
    """Everything the link process needs to open the PLC: the URL and the driver's settings."""

    url: str
    allow_hardware: bool
    timeout_s: float
    scale: PulseScale
    segment_ms: int
    heartbeat_timeout_ms: int
    poll_s: float
    limits: tuple[np.ndarray, np.ndarray] | None
    record_traffic: bool = False


@dataclass(frozen=True)
class LinkReport:
    """One serviced poll: the stamped status, the progress of the queued phases, a refused START, the
    driver's view of the positions, the longest heartbeat gap sent so far and the requests since the last."""

    status: PlcStatus
    progress: dict[int, PhaseProgress]
    refusal: str | None = None
    positions_known: bool = True
    max_heartbeat_gap_s: float = 0.0
    traffic: tuple[Traffic, ...] = ()


class PlcLink:
    """A driver serviced in a process of its own every `poll_s`; the parent uses `call` and `reports`.

    The process is `python -m hil.plc.link FD` with one end of a socket pair: pickled messages both
    ways (jobs and `None` to close from the parent; replies, reports and a fatal error from the child)."""

    def __init__(self, settings: LinkSettings, *, on_traffic: Callable[[Traffic], None] | None = None):
        self.settings = settings
        self._on_traffic = on_traffic
        self._process: subprocess.Popen | None = None
        self._conn: Connection | None = None
        self._unread: deque[LinkReport] = deque(maxlen=MAX_REPORTS)
        self._latest: LinkReport | None = None
        self._lock = threading.Lock()  # one call at a time on the pipe
        self.error: PlcError | None = None
        self.poll_s = settings.poll_s

    def start(self) -> PlcLink:
        """Start the link process and connect to the PLC; raises what connecting raised."""
        ours, theirs = socket.socketpair()
        self._process = subprocess.Popen(  # noqa: S603  (this interpreter, this package)
            [sys.executable, "-m", "hil.plc.link", str(theirs.fileno())], pass_fds=[theirs.fileno()],
            stdin=subprocess.DEVNULL)
        theirs.close()  # only the child holds its end: its exit closes the pipe
        self._conn = Connection(ours.detach())
        self._conn.send(self.settings)
        kind, value = self._receive_reply(START_TIMEOUT_S, "start")
        if kind == "err":
            self._process.wait(timeout=5)
            raise value
        return self

    # ------------------------------------------------------------ used by the parent

    def call(self, fn: Callable[..., T], *args: Any, timeout_s: float = CALL_TIMEOUT_S) -> T:
        """Run `fn(driver, *args)` in the link process and return its result; raises what it raised,
        or the link's error."""
        if self.error is not None:
            raise self.error
        with self._lock:
            assert self._conn is not None, "the link is closed"
            try:
                self._conn.send((fn, args))
            except OSError:
                raise self._ended() from None
            kind, value = self._receive_reply(timeout_s, getattr(fn, "__name__", "call"))
        if kind == "err":
            if isinstance(value, PlcCommError):
                self.error = value
            raise value
        return value

    def reports(self, *, wait_s: float = 0.0) -> list[LinkReport]:
        """Every report since the last call, oldest first; waits up to `wait_s` for the first."""
        self._pull(wait_s if not self._unread else 0.0)
        out = list(self._unread)
        self._unread.clear()
        return out

    @property
    def latest(self) -> LinkReport | None:
        """The newest report (None before the first poll); reading it consumes nothing."""
        self._pull()
        return self._latest

    @property
    def alive(self) -> bool:
        """True while the link process services the PLC."""
        return self._process is not None and self._process.poll() is None and self.error is None

    def close(self, timeout_s: float = 5.0) -> None:
        """Disarm the watchdog and close the PLC link in the link process, then end it; safe twice."""
        if self._process is not None and self._process.poll() is None:
            try:
                with self._lock:
                    assert self._conn is not None  # the process is still running
                    self._conn.send(None)
            except OSError:
                pass
            try:
                self._process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait(timeout=timeout_s)
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def _receive_reply(self, timeout_s: float, what: str):
        """Read messages until the reply to the job just sent; reports on the way are kept."""
        deadline_s = time.monotonic() + timeout_s
        assert self._conn is not None, "the link is closed"
        while True:
            left_s = deadline_s - time.monotonic()
            try:
                if left_s <= 0 or not self._conn.poll(left_s):
                    raise PlcCommError(f"the PLC link did not answer {what} within {timeout_s:.0f} s")
                message = self._conn.recv()
            except (EOFError, OSError):
                raise self._ended() from None
            if message[0] in ("ok", "err"):
                return message
            self._take(message)

    def _pull(self, wait_s: float = 0.0) -> None:
        """Take what the link process reported (waiting up to `wait_s` for something)."""
        if self._conn is None or self.error is not None:
            return
        try:
            ready = self._conn.poll(wait_s)
            while ready:
                self._take(self._conn.recv())
                ready = self._conn.poll(0.0)
        except (EOFError, OSError):
            self._ended()

    def _take(self, message) -> None:
        kind, value = message
        if kind == "fatal":
            self.error = value
            return
        self._latest = value
        self._unread.append(value)
        if self._on_traffic is not None:
            for traffic in value.traffic:
                self._on_traffic(traffic)

    def _ended(self) -> PlcError:
        self.error = self.error or PlcCommError("the PLC link process ended")
        return self.error


# ---------------------------------------------------------------- operations run in the link process


def open_plc(driver: PlcAxisDriver, reset_fault: bool) -> tuple[PlcStatus, int, float, LinkTiming | None]:
    """Arm, recover and measure the link; the status, and the segment time and poll period chosen."""
    status = driver.open(reset=reset_fault)
    return status, driver.segment_ms, driver.poll_s, driver.timing


def declare_position(driver: PlcAxisDriver, q) -> PlcStatus:
    """The driver's `declare_position`."""
    return driver.declare_position(q)


def last_status(driver: PlcAxisDriver) -> PlcStatus | None:
    """The last status the driver read."""
    return driver.status


def queue_phases(driver: PlcAxisDriver, reused: list[int], dropped: list[int],
                 new: list[tuple[np.ndarray, bool, float, bool | None]], start_at_count: int | None = None,
                 next_start_at_count: int | None = None) -> tuple[list[int], int | None]:
    """In one step: drop the phases given ahead that are no longer wanted, give each of `new` (samples,
    continues, lead_s, valve) after them, and arm the first of `reused` (or of `new`) with the chain it runs
    into (`PlcAxisDriver.arm`), so the driver has a blend's whole chain before it starts the blend. Returns the
    tickets of `new`, and that of the phase armed for `next_start_at_count`.

    `start_at_count`: the first phase starts (from rest) when the PLC's belt count, its raw counter value,
    reaches this. `next_start_at_count`: the phase after the chain the first runs into is armed too, to start
    from rest on that count once the chain has ended."""
    for ticket in dropped:
        driver.discard_ahead(ticket)
    tickets = [driver.begin_phase(samples, continues=continues, armed=False, lead_s=lead_s, valve=valve)
               for samples, continues, lead_s, valve in new]
    placed = (*reused, *tickets)
    counted = None
    if placed:
        counted = driver.arm(placed[0], start_at_count=start_at_count, next_start_at_count=next_start_at_count)
    return tickets, counted


def set_valve(driver: PlcAxisDriver, on: bool) -> tuple[PlcStatus, float | None, float]:
    """Switch the valve; the status, and when the command reached the PLC (± how well that is known)."""
    return driver.set_valve(on), driver.client.command_at_s, driver.client.command_uncertainty_s


def stop(driver: PlcAxisDriver) -> None:
    """The driver's ramped `stop`."""
    driver.stop()


def recover(driver: PlcAxisDriver) -> PlcStatus:
    """The driver's `recover`."""
    return driver.recover()


# ---------------------------------------------------------------- the link process


class _Outbox:
    """Messages to the parent, sent by a thread of their own: a parent that reads late must never hold up
    the link's loop (and its heartbeat) on a full socket."""

    def __init__(self, conn: Connection):
        self._conn = conn
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._send, name="plc-link-outbox", daemon=True)
        self._thread.start()

    def put(self, message) -> None:
        """Queue a message."""
        self._queue.put(message)

    def close(self) -> None:
        """Send what is queued, then stop."""
        self._queue.put(None)
        self._thread.join(timeout=5)

    def _send(self) -> None:
        while (message := self._queue.get()) is not None:
            try:
                self._conn.send(message)
            except OSError:
                return  # the parent is gone


class _LinkProcess:
    """The loop of the link process: jobs from the parent between polls at a fixed period."""

    def __init__(self, driver: PlcAxisDriver, conn: Connection, outbox: _Outbox, traffic: list[Traffic]):
        self.driver, self.conn, self.outbox, self.traffic = driver, conn, outbox, traffic
        self._parent = os.getppid()

    def run(self) -> None:
        next_poll_s = time.monotonic()
        while True:
            wait_s = max(next_poll_s - time.monotonic(), 0.0)
            if self.conn.poll(wait_s):
                job = self.conn.recv()
                if job is None:
                    return
                self._run(*job)
                continue
            if self._parent_frozen():
                next_poll_s = time.monotonic() + self.driver.poll_s  # no heartbeat for a frozen PC
                continue
            self._poll()
            # A late poll moves the schedule on rather than bursting to catch up.
            next_poll_s = max(next_poll_s + self.driver.poll_s, time.monotonic())

    def _run(self, fn: Callable[..., Any], args: tuple) -> None:
        try:
            result = ("ok", fn(self.driver, *args))
        except PlcCommError as exc:
            self.outbox.put(("err", exc))
            raise
        except Exception as exc:  # noqa: BLE001  (handed to the caller)
            result = ("err", exc)
        self.outbox.put(result)

    def _poll(self) -> None:
        refusal = None
        status: PlcStatus | None
        try:
            status = self.driver.service()
        except PlcRejected as exc:
            refusal, status = str(exc), self.driver.status
        if status is None:
            return
        traffic, self.traffic[:] = tuple(self.traffic), []
        self.outbox.put(("report", LinkReport(status, self.driver.all_progress(), refusal, self.driver.positions_known,
                                              self.driver.client.max_heartbeat_gap_s, traffic)))

    def _parent_frozen(self) -> bool:
        """True while the parent process is stopped by a signal (Linux: its state in /proc)."""
        try:
            with open(f"/proc/{self._parent}/stat", "rb") as stat:
                return stat.read().rsplit(b")", 1)[1].split()[0] in (b"T", b"t")
        except (OSError, IndexError):
            return False


def request_retries(heartbeat_timeout_ms: int, timeout_s: float) -> int:
    """How often a request without a reply is sent again: as often as fits `WATCHDOG_RETRY_SHARE` of the
    watchdog time in reply timeouts (at least once)."""
    tries = math.floor(WATCHDOG_RETRY_SHARE * heartbeat_timeout_ms / 1000.0 / timeout_s + 1e-9)
    return max(tries - 1, 1)


def _open(settings: LinkSettings, traffic: list[Traffic]) -> PlcAxisDriver:
    client = PlcClient(settings.url, allow_hardware=settings.allow_hardware, timeout_s=settings.timeout_s,
                       retries=request_retries(settings.heartbeat_timeout_ms, settings.timeout_s),
                       on_traffic=traffic.append if settings.record_traffic else None)
    client.connect()
    client.keepalive_s = settings.poll_s
    return PlcAxisDriver(client, settings.scale, segment_ms=settings.segment_ms,
                         heartbeat_timeout_ms=settings.heartbeat_timeout_ms, poll_s=settings.poll_s,
                         limits=settings.limits)


def main(fd: int) -> None:
    """The link process: read the settings, open the PLC, say ready (or why not), serve until told or orphaned."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it stops the axes and closes the link
    conn = Connection(fd)
    outbox = _Outbox(conn)
    traffic: list[Traffic] = []
    try:
        driver = _open(conn.recv(), traffic)
    except Exception as exc:  # noqa: BLE001  (told to the parent, which raises it)
        outbox.put(("err", exc))
        outbox.close()
        return
    outbox.put(("ok", None))
    clean = False
    try:
        _LinkProcess(driver, conn, outbox, traffic).run()
        clean = True
    except (EOFError, OSError):
        driver.stop()  # the parent is gone: stop the axes; the watchdog trips once the heartbeat stops
    except PlcCommError as exc:
        outbox.put(("fatal", exc))
    except Exception as exc:  # noqa: BLE001  (any failure here ends the link; the parent is told)
        outbox.put(("fatal", PlcCommError(f"PLC link failed: {type(exc).__name__}: {exc}")))
    finally:
        if clean:
            driver.close()  # disarms the watchdog: a goodbye
        else:
            driver.client.close_without_disarm()
        outbox.close()


if __name__ == "__main__":
    # Through the imported module, so what is pickled back names hil.plc.link, not __main__.
    from hil.plc.link import main as _main

    _main(int(sys.argv[1]))
