"""The plant in the recording: the robot and every box from the physics (the PLC's twin on a PLC run)
at the scene rate, whatever the cell does, so that waits, jams and the settle window are in it too, and
the world's events (seals, releases, broken grips, jams) as they happen.
Ground truth, like `hil.evaluator`: placed boxes lose their label, and the vision points are cleared
once the box in the cup has left the belt."""

from __future__ import annotations

import math
from collections.abc import Callable

from hil.recording import NullRecorder, Recorder
from hil.sim.world import World

# The robot and every box are recorded at this rate (the recorder's scene rate), whatever the cell does.
SCENE_DT_S = 1.0 / 30.0
# A held box whose bottom is this far above the belt has left it: its vision points are cleared.
_OFF_BELT_M = 0.005


class SceneRecording:
    """Records the world's robot and boxes at the first physics step of each scene interval."""

    def __init__(self, world: World, recorder: Recorder | NullRecorder, placed: Callable[[], set[int]]):
        self._world, self._recorder, self._placed = world, recorder, placed
        self._bucket: int | None = None  # scene interval recorded last
        self._lifted_box: int | None = None  # number of the box last seen leaving the belt
        self._events_seen = 0  # the world's events recorded so far

    def start(self) -> None:
        """Record the scene now and after every physics step from now on (nothing without a recording)."""
        if isinstance(self._recorder, NullRecorder):
            return
        self._world.add_step_hook(self._on_step)
        self.record(self._world.time_s)

    def _on_step(self) -> None:
        t_s = self._world.time_s
        for event in self._world.events_since(self._events_seen):
            self._recorder.plant_event(event.time_s, event.kind, event.detail)
            self._events_seen += 1
        if math.floor(t_s / SCENE_DT_S + 1e-9) != self._bucket:  # the bias as the recorder's
            self.record(t_s)

    def record(self, t_s: float) -> None:
        """The robot and every box at `t_s`; placed boxes unlabelled."""
        world = self._world
        self._bucket = math.floor(t_s / SCENE_DT_S + 1e-9)
        self._recorder.robot(t_s, world.robot.joint_positions())
        states = world.box_states()
        placed = self._placed()
        self._recorder.boxes(
            t_s,
            centres_m=[s.pose.position_m for s in states],
            quaternions_xyzw=[s.pose.orientation_xyzw for s in states],
            sizes_m=[s.box.size_m for s in states],
            colours=[s.box.rgb for s in states],
            labels=["" if s.box.number in placed else f"box {s.box.number}" for s in states],
        )
        held = world.suction.held_box
        if held is not None and held.number != self._lifted_box:
            bottom_z_m = world.box_pose(held).position_m[2] - held.size_m[2] / 2.0
            if bottom_z_m > world.conveyor.top_z_m + _OFF_BELT_M:
                self._lifted_box = held.number
                self._recorder.clear_vision(t_s)
