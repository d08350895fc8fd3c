"""Collision events: the robot, or the box it carries, touching something that is not its target.

What counts as the target, decided from the contact itself:
- the cup's face pressing down on a box's top (grasping, or leaving a placed box);
- the carried box resting its bottom on a surface below it (placing);
- whatever the carried box was touching (within 1 mm) when it was sealed -- the belt, the end
  stop, the queued box behind it -- while it is lifted clear of them.
Anything else -- a link touching any body, the cup or the carried box hitting something sideways
-- starts a collision; one `collision` event is raised when a contact pair starts to carry force.
Only contacts of the robot and of the carried box are queried, so the cost does not grow with the
number of boxes in the world.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import pybullet as p

from hil.sim.bodies import Client
from hil.sim.boxes import Box
from hil.sim.events import EventLog
from hil.sim.robot import Robot
from hil.sim.suction import SuctionCup

# A contact normal within this angle of vertical is a face-on-face rest, not a side hit.
_VERTICAL_COS = math.cos(math.radians(10.0))
# Bodies this close to a box when it is sealed count as touching it (resting contacts come and go).
_ORIGIN_GAP_M = 0.001
_B, _LINK_A, _LINK_B, _POS_B, _NORMAL, _FORCE = 2, 3, 4, 6, 7, 9


class CollisionMonitor:
    """Watches the robot's and the carried box's contacts after every step and raises events."""

    def __init__(
        self,
        client: Client,
        robot: Robot,
        suction: SuctionCup,
        boxes: Mapping[int, Box],
        events: EventLog,
        name_of: Callable[[int, int], str],
    ):
        self._client = client
        self._robot = robot
        self._suction = suction
        self._boxes = boxes
        self._events = events
        self._name_of = name_of
        self._active: set[tuple] = set()
        self._origin: frozenset[tuple[int, int]] = frozenset()
        self._origin_box: Box | None = None

    def _contacts(self, body_id: int):
        return p.getContactPoints(bodyA=body_id, physicsClientId=self._client.id)

    def _robot_target(self, row) -> bool:
        return row[_LINK_A] == self._robot.cup_link and row[_B] in self._boxes and row[_NORMAL][2] >= _VERTICAL_COS

    def _held_target(self, row) -> bool:
        return (row[_B], row[_LINK_B]) in self._origin or row[_NORMAL][2] >= _VERTICAL_COS

    def update(self) -> None:
        """After a physics step: raise an event for each new non-target contact carrying force."""
        touching: dict[tuple, list] = {}
        for row in self._contacts(self._robot.body_id):
            if row[_FORCE] > 0.0 and not self._robot_target(row):
                self._add(touching, ("robot", row[_LINK_A], row[_B], row[_LINK_B]), row)
        held = self._suction.held_box
        if held is not None:
            if held is not self._origin_box:
                self._origin = self._neighbours(held)
                self._origin_box = held
            for row in self._contacts(held.body_id):
                if row[_FORCE] > 0.0 and row[_B] != self._robot.body_id and not self._held_target(row):
                    self._add(touching, ("box", held.number, row[_B], row[_LINK_B]), row)
        else:
            self._origin_box = None
        for key in touching.keys() - self._active:
            self._raise(key, *touching[key])
        self._active = set(touching)

    def _neighbours(self, box: Box) -> frozenset[tuple[int, int]]:
        cid = self._client.id
        low, high = p.getAABB(box.body_id, -1, physicsClientId=cid)
        found = p.getOverlappingObjects(
            [v - _ORIGIN_GAP_M for v in low], [v + _ORIGIN_GAP_M for v in high], physicsClientId=cid
        )
        return frozenset(
            (body, link)
            for body, link in found or ()
            if body not in (box.body_id, self._robot.body_id)
            and p.getClosestPoints(box.body_id, body, _ORIGIN_GAP_M, linkIndexB=link, physicsClientId=cid)
        )

    @staticmethod
    def _add(touching: dict, key: tuple, row) -> None:
        if key in touching:
            touching[key][0] += row[_FORCE]
        else:
            touching[key] = [row[_FORCE], row[_POS_B]]

    def _raise(self, key: tuple, force_n: float, position_m) -> None:
        kind, source, body, link = key
        who = f"robot {self._robot.link_name(source)}" if kind == "robot" else f"carried box {source}"
        x, y, z = (1000.0 * v for v in position_m)
        self._events.emit(
            "collision",
            f"{who} touched {self._name_of(body, link)} with {force_n:.2f} N at ({x:.1f}, {y:.1f}, {z:.1f}) mm",
            box=source if kind == "box" else None,
            force_n=float(force_n),
        )
