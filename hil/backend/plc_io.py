"""`PlcCellIO`: the cell's I/O on a PLC cell. The vacuum valve output, the vacuum switch, the E-stop
circuit and the belt encoder's count are the PLC's, through its registers (the mailbox's I/O word and
its high-speed counter, read by the link); the belt speed, the photo-eye and the camera come from the
twin."""

from __future__ import annotations

import numpy as np

from hil.backend.plc import PlcBackend
from hil.plc.registers import IoBit
from hil.sim.io import SimCellIO


class PlcCellIO:
    """`hil.cell.io.CellIO` of a PLC run: valve, switch, E-stop and belt count via `backend`; the rest via `twin`."""

    def __init__(self, backend: PlcBackend, twin: SimCellIO):
        self._backend, self.twin = backend, twin
        twin.latch_trigger_frames()

    @property
    def time_s(self) -> float:
        """The twin's clock (it follows the PLC's readings)."""
        return self.twin.time_s

    def photo_eye(self, eye: str = "end_stop") -> bool:
        """The twin's photo-eye."""
        return self.twin.photo_eye(eye)

    def beam_breaks(self, eye: str = "trigger") -> tuple[int, int]:
        """The twin's count of the beam's rising edges (it replays every physics step of the plant), with its belt
        count at the last (the twin's belt is what the PLC's counter counts, from the same start)."""
        return self.twin.beam_breaks(eye)

    def belt_speed_m_s(self) -> float:
        """The twin's belt speed."""
        # Not the PLC count's rate: a PLC no plant feeds (a separately started emulator) would read as a
        # jammed belt, and a count polled every 20 ms steps by a whole count per poll.
        return self.twin.belt_speed_m_s()

    def belt_count(self) -> int:
        """The belt encoder's count from the PLC's high-speed counter, as last polled (from the run's start)."""
        return self._backend.belt_count()

    def trigger_frame(self, camera: str = "overhead") -> tuple[float, int, np.ndarray]:
        """The frame the twin took as a box broke its trigger beam, with the twin's time and its belt's count then:
        the twin replays the plant a little behind the PLC's real time, and its belt is what the PLC's counter
        counts (from the same start)."""
        return self.twin.trigger_frame(camera)

    def camera_frame(self, camera: str = "overhead") -> np.ndarray:
        """The named camera on the PC (here: rendered from the twin)."""
        return self.twin.camera_frame(camera)

    def set_vacuum(self, on: bool) -> None:
        """Switch the PLC's valve output (the twin's valve follows it)."""
        self._backend.set_vacuum(on)

    def vacuum_valve(self) -> bool:
        """The valve as the twin follows the PLC's output."""
        return self.twin.vacuum_valve()

    def vacuum_switch(self) -> bool:
        """The PLC's vacuum switch input, as last read."""
        return self._backend.vacuum_switch()

    def estop_pressed(self) -> bool:
        """True when the PLC last reported its E-stop circuit open."""
        status = self._backend.plc_status
        return status is not None and not status.io & IoBit.ESTOP_OK
