"""`SimCellIO`: the cell's sensors and actuators on the simulated plant (or the PLC's twin).

The photo-eye is a ray across the belt (the trigger's rising edges counted on every physics step, as a
PLC's counter input counts them), the belt encoder the treadmill's speed and travel count, the
camera a render through the imaging chain (with conveyor tracking, blurred by the belt's motion during
the exposure), the valve and switch those of the suction cup; there is no E-stop.
Sensor faults enter here, as corruptors of what a sensor delivers (`corrupt_camera`).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from hil.sim.world import World
from hil.vision.rig import CameraRig


class SimCellIO:
    """`hil.cell.io.CellIO` on a `World`, with its cameras by name (the runner's `cameras`); camera noise
    drawn from `rng`."""

    def __init__(self, world: World, cameras: Mapping[str, CameraRig], rng: np.random.Generator):
        self._world, self._cameras, self._rng = world, dict(cameras), rng
        self._beam_blocked = False
        self._beam_breaks = (0, 0)  # the trigger beam's rising edges (every physics step), the belt count at the last
        self._edge_camera: str | None = None  # the camera to take at the trigger's edge, `latch_trigger_frames`
        self._edge_camera_due = False
        self._latched: tuple[float, int, np.ndarray] | None = None
        if world.conveyor.geometry.tracking:
            world.add_step_hook(self._watch_trigger_beam)

    @property
    def time_s(self) -> float:
        """Simulated time."""
        return self._world.time_s

    def photo_eye(self, eye: str = "end_stop") -> bool:
        """True while a body blocks the beam."""
        if eye == "trigger" and self._world.conveyor.geometry.tracking:
            return self._beam_blocked  # ray-tested by the edge counter after the last step
        return self._world.conveyor.box_present(eye)

    def beam_breaks(self, eye: str = "trigger") -> tuple[int, int]:
        """The trigger beam's rising edges since the start, counted on every physics step, and the belt count latched
        at the last one."""
        if eye != "trigger":
            raise ValueError(f"only the trigger photo-eye counts its edges, not {eye!r}")
        return self._beam_breaks

    def belt_speed_m_s(self) -> float:
        """The treadmill's measured surface velocity along X."""
        return self._world.conveyor.belt_velocity_m_s()

    def belt_count(self) -> int:
        """The belt encoder's count of belt travel in the running direction (-X), from 0 at the start."""
        return self._world.conveyor.belt_count()

    def trigger_frame(self, camera: str = "overhead") -> tuple[float, int, np.ndarray]:
        """The frame latched at the trigger's last rising edge (`latch_trigger_frames`), else one taken now with
        the simulated time and the belt count now: the cell samples the beam every physics step."""
        latched, self._latched = self._latched, None
        self._edge_camera_due = False
        if latched is not None and camera == self._edge_camera:
            return latched
        return self._world.time_s, self._world.conveyor.belt_count(), self.camera_frame(camera)

    def latch_trigger_frames(self, camera: str = "overhead") -> None:
        """From now on take a frame from `camera` as a box breaks the trigger's beam, whenever the cell looks.
        For a twin, which replays the plant in batches behind the PC: a frame taken when the cell next samples
        the beam would show the box further on, out of the view after a long batch. No-op without a trigger."""
        if self._world.conveyor.geometry.tracking:
            self._edge_camera = camera

    def _watch_trigger_beam(self) -> None:
        # The frame is taken a step after the edge, once that step's other hooks (the fault injector's among
        # them) have run: a camera fault that opens as the box reaches the trigger is in the frame.
        if self._edge_camera_due:
            assert self._edge_camera is not None  # due only with a camera to take
            self._edge_camera_due = False
            world = self._world
            self._latched = (world.time_s, world.conveyor.belt_count(), self.camera_frame(self._edge_camera))
        blocked = self._world.conveyor.box_present("trigger")
        if blocked and not self._beam_blocked:
            self._beam_breaks = (self._beam_breaks[0] + 1, self._world.conveyor.belt_count())
            # A new box: the last one's frame is stale; without a camera to take at the edge, none is due.
            self._latched, self._edge_camera_due = None, self._edge_camera is not None
        self._beam_blocked = blocked

    def camera_frame(self, camera: str = "overhead") -> np.ndarray:
        """A render of the scene from the named camera through its imaging chain (and any corruptor)."""
        rig = self._cameras[camera]
        backdrop = self._world.camera_backdrop(rig.camera)
        return rig.capture(self._world.client, self._rng, backdrop=backdrop,
                           moving=self._world.conveyor.moving_region())

    def set_vacuum(self, on: bool) -> None:
        """Open or close the cup's valve."""
        self._world.suction.set_valve(on)

    def vacuum_valve(self) -> bool:
        """The cup's valve."""
        return self._world.suction.valve_on

    def vacuum_switch(self) -> bool:
        """True while the cup holds a box."""
        return self._world.suction.vacuum_switch

    def estop_pressed(self) -> bool:
        """The simulated cell has no E-stop: never."""
        return False

    def corrupt_camera(self, camera: str = "overhead", *, blackout: bool | None = None,
                       exposure_gain: float | None | bool = False, shift_u_px: float | None = None) -> None:
        """Corrupt the named camera's frames from now on: black frames, an exposure gain (None: the nominal
        one), the image moved `shift_u_px` along u (a knocked camera). Arguments left out keep their setting."""
        rig = self._cameras[camera]
        if blackout is not None:
            rig.blackout = blackout
        if exposure_gain is not False:
            rig.exposure_gain = None if exposure_gain is None else float(exposure_gain)
        if shift_u_px is not None:
            rig.shift_u_px = shift_u_px
