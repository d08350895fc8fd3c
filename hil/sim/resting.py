"""Boxes that have come to rest off the belt are put to sleep after a short, configurable time.

Bullet deactivates a body only after it has been still for a fixed 2 s (pybullet cannot change
that), and every placement wakes the stack, so with a cycle of about 2.5 s the stack would sleep
for a fraction of the run while each awake box costs contact solving every step. Here a box that
has stayed below `physics.rest_speed_mm_s` and `physics.rest_spin_deg_s` for `physics.rest_sleep_s`
is put to sleep at once. Bullet still wakes it (and its whole island) the moment anything awake
comes near, and the stack verdict's settle window keeps every box awake, so creep cannot hide.
Boxes on the belt (driven by it), the held box and boxes whose sleep is disabled are left alone.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import pybullet as p

from hil.config import PhysicsConfig
from hil.sim.bodies import Client
from hil.sim.boxes import Box
from hil.units import deg_to_rad, mm_to_m

# Resting is judged at this interval, not every step: the velocity reads cost more than they save.
CHECK_INTERVAL_S = 0.05


class RestingBoxes:
    """Tracks how long each box has been still and puts it to sleep once `rest_sleep_s` has passed."""

    def __init__(
        self,
        client: Client,
        boxes: Mapping[int, Box],
        config: PhysicsConfig,
        *,
        left_alone: Callable[[Box, tuple[float, float, float]], bool],
    ):
        self._client = client
        self._boxes = boxes
        self._left_alone = left_alone
        self.rest_s = config.rest_sleep_s
        self.speed_m_s = float(mm_to_m(config.rest_speed_mm_s))
        self.spin_rad_s = float(deg_to_rad(config.rest_spin_deg_s))
        self._still_since_s: dict[int, float] = {}
        self._put_to_sleep: set[int] = set()
        self._next_check_s = 0.0

    def update(self, time_s: float) -> None:
        """After a physics step: every `CHECK_INTERVAL_S`, sleep the boxes that have rested long enough."""
        if self.rest_s <= 0.0 or time_s < self._next_check_s - 1e-9:
            return
        self._next_check_s = time_s + CHECK_INTERVAL_S
        still_since = {}
        for body, box in self._boxes.items():
            if self._is_still(box):
                still_since[body] = self._still_since_s.get(body, time_s)
        self._still_since_s = still_since
        self._put_to_sleep &= still_since.keys()
        for body, since_s in still_since.items():
            if body not in self._put_to_sleep and time_s - since_s >= self.rest_s - 1e-9:
                p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_SLEEP, physicsClientId=self._client.id)
                self._put_to_sleep.add(body)

    def _is_still(self, box: Box) -> bool:
        cid = self._client.id
        linear, angular = p.getBaseVelocity(box.body_id, physicsClientId=cid)
        if box.body_id in self._put_to_sleep and not any(linear) and not any(angular):
            # Still asleep (a sleeping body's velocities read exactly zero): nothing has touched it,
            # since holding it, disabling its sleep or a nearby body would have woken it.
            return True
        if math.hypot(*linear) > self.speed_m_s or math.hypot(*angular) > self.spin_rad_s:
            return False
        position, _ = p.getBasePositionAndOrientation(box.body_id, physicsClientId=cid)
        return not self._left_alone(box, position)
