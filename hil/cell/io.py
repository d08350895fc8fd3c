"""`CellIO`: everything the cell senses and actuates besides the axes, as one small protocol.

The cell decides from these signals only; it never sees the plant behind them. Implementations:
`hil.sim.io.SimCellIO` (the simulator's belt, photo-eye, camera and cup) and
`hil.backend.plc_io.PlcCellIO` (the PLC's valve output, vacuum switch and E-stop inputs through its
registers; belt, photo-eye and camera from the twin). Fault injection into the sensors goes
through these seams (corruptors, see `hil.faults`).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class CellIO(Protocol):
    """The cell's sensors and actuators other than the axes; times are the plant's clock (s)."""

    @property
    def time_s(self) -> float:
        """The plant's clock: simulated time, or the twin's on a PLC."""

    def photo_eye(self, eye: str = "end_stop") -> bool:
        """True while something blocks the named photo-eye's beam (`hil.geometry.ConveyorGeometry.photo_eyes`)."""

    def beam_breaks(self, eye: str = "trigger") -> tuple[int, int]:
        """How many times a box has broken the named photo-eye's beam since the start (a counter on its input,
        as a PLC counts fast inputs), and the belt encoder count latched at the last time: compared with the
        last seen, no edge is missed however long the cell looked away. Only the trigger photo-eye of a tracking
        conveyor counts its edges."""

    def belt_speed_m_s(self) -> float:
        """The belt encoder: belt surface speed along X (m/s; negative while it runs towards the end stop)."""

    def belt_count(self) -> int:
        """The belt encoder's count: +1 per count of belt travel in its running direction (-X), from 0 at the
        start of the run; it keeps counting across the treadmill's wrap (`ConveyorGeometry.encoder_counts_per_m`)."""

    def trigger_frame(self, camera: str = "overhead") -> tuple[float, int, np.ndarray]:
        """The frame the named camera took as a box broke the trigger photo-eye's beam, with the plant time and
        the belt encoder count latched with it (a real cell latches the count at the beam's edge, as the frame
        is exposed): (time_s, count, RGB image)."""

    def camera_frame(self, camera: str = "overhead") -> np.ndarray:
        """One image from the named camera (RGB uint8, H x W x 3), exposed around `time_s` (a moving box is
        blurred by its travel during the exposure); "overhead" looks at the end stop or the trigger photo-eye."""

    def set_vacuum(self, on: bool) -> None:
        """Open or close the vacuum valve."""

    def vacuum_valve(self) -> bool:
        """The valve output as last set (True = open)."""

    def vacuum_switch(self) -> bool:
        """The vacuum switch: True while the cup holds a box."""

    def estop_pressed(self) -> bool:
        """True while the E-stop circuit is open."""
