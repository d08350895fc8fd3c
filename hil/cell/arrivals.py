"""The arrival monitor: the photo-eye at the end stop (or, with tracking, the trigger photo-eye) and the
belt encoder, debounced, and which feed number is awaited next (a box overdue is written off as missing)."""

from __future__ import annotations

from dataclasses import dataclass

from hil.cell.io import CellIO
from hil.config import Scenario
from hil.geometry import ConveyorGeometry

# The photo-eye must see the box this long before the frame is taken: the box has come to rest
# against the end stop (a real cell uses the same debounce).
PHOTO_EYE_DEBOUNCE_S = 0.25
# An arrival is overdue (the box is written off as missing) after this many feed periods, the
# period being the longer of the feeder interval and the belt travel time.
OVERDUE_PERIODS = 1.5
# The belt counts as stopped below this fraction of its set speed (belt encoder), for this long.
BELT_STOPPED_FRACTION = 0.5
BELT_DEBOUNCE_S = 0.1


class PhotoEye:
    """Debounced photo-eye: `ready` once the beam has been blocked for the debounce time."""

    def __init__(self, io: CellIO, eye: str = "end_stop", debounce_s: float = PHOTO_EYE_DEBOUNCE_S):
        self._io, self._eye, self._debounce_s = io, eye, debounce_s
        self._on_since_s: float | None = None

    def update(self) -> None:
        """Sample the beam (call every control step)."""
        if self._io.photo_eye(self._eye):
            if self._on_since_s is None:
                self._on_since_s = self._io.time_s
        else:
            self._on_since_s = None

    @property
    def blocked_since_s(self) -> float | None:
        """When the beam was blocked, while it is; None while it is clear."""
        return self._on_since_s

    @property
    def ready(self) -> bool:
        """A box has been at the end stop for the debounce time."""
        return self._on_since_s is not None and self._io.time_s - self._on_since_s >= self._debounce_s - 1e-9


class BeltMonitor:
    """The belt encoder: `stopped` once the belt has run below half its set speed for the debounce time."""

    def __init__(self, io: CellIO, set_speed_m_s: float, debounce_s: float = BELT_DEBOUNCE_S):
        self._io, self._set_speed_m_s, self._debounce_s = io, set_speed_m_s, debounce_s
        self._slow_since_s: float | None = None

    def update(self) -> None:
        """Sample the encoder (call every control step)."""
        if abs(self._io.belt_speed_m_s()) < BELT_STOPPED_FRACTION * self._set_speed_m_s:
            if self._slow_since_s is None:
                self._slow_since_s = self._io.time_s
        else:
            self._slow_since_s = None

    @property
    def stopped_for_s(self) -> float:
        """How long the belt has been stopped (0 while it runs)."""
        t_s = self._io.time_s
        if self._slow_since_s is None or t_s - self._slow_since_s < self._debounce_s - 1e-9:
            return 0.0
        return t_s - self._slow_since_s


@dataclass(frozen=True)
class BeltStopped:
    """The belt has just stopped (reported once per stop), while `feed` was awaited."""

    feed: int


class ArrivalMonitor:
    """Photo-eye, belt encoder and the feed clock: which feed number comes next and since when it is due."""

    def __init__(self, scenario: Scenario, io: CellIO, conveyor: ConveyorGeometry):
        self._io = io
        # With tracking a box passes the trigger photo-eye without stopping: no debounce there.
        self.eye = PhotoEye(io, "trigger", 0.0) if conveyor.tracking else PhotoEye(io)
        self.belt = BeltMonitor(io, conveyor.speed_m_s)
        self.count = scenario.boxes.count
        #: Feed number of the next box to arrive (1-based, feed order).
        self.expected_feed = 1
        self._feed_clock_s = scenario.conveyor.feeder.first_at_s  # since when it is awaited
        feeder = scenario.conveyor.feeder
        self.overdue_s = OVERDUE_PERIODS * max(feeder.interval_s, conveyor.travel_s)
        self._belt_reported = False

    @property
    def more(self) -> bool:
        """True while feed numbers are still to come."""
        return self.expected_feed <= self.count

    def update(self) -> BeltStopped | None:
        """Sample the photo-eye and the belt encoder; a belt that has just stopped is returned once per stop."""
        self.eye.update()
        self.belt.update()
        if self.eye.blocked_since_s is not None:
            self._feed_clock_s = max(self._feed_clock_s, self.eye.blocked_since_s)
        if self.belt.stopped_for_s > 0.0:
            self._feed_clock_s = self._io.time_s  # a stopped belt delays every arrival
            if not self._belt_reported:
                self._belt_reported = True
                return BeltStopped(self.expected_feed)
        else:
            self._belt_reported = False
        return None

    @property
    def overdue(self) -> bool:
        """The awaited box should have reached the photo-eye by now and has not."""
        return self.eye.blocked_since_s is None and self._io.time_s - self._feed_clock_s > self.overdue_s

    def write_off(self) -> None:
        """The awaited feed number is missing: await the next one from now."""
        self.expected_feed += 1
        self._feed_clock_s = self._io.time_s

    def imaged(self, edge_s: float | None = None) -> None:
        """The awaited box has been imaged: await the next feed number (with tracking, from `edge_s`, when the box
        broke the trigger beam: a cell that looked away may never have seen the beam blocked)."""
        self.expected_feed += 1
        if edge_s is not None:
            self._feed_clock_s = max(self._feed_clock_s, edge_s)
