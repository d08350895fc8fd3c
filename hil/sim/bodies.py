"""Low-level pybullet helpers shared by the world, the camera scene and the dynamics model.

Every call names its client explicitly; the implicit global client is never used.
"""

from __future__ import annotations

from dataclasses import dataclass

import pybullet as p


@dataclass(frozen=True)
class Client:
    """A pybullet physics client id (DIRECT or GUI) with the calls that need no body."""

    id: int

    @classmethod
    def connect(cls, *, gui: bool = False) -> Client:
        """Start a physics server: headless DIRECT by default, a window with `gui=True`."""
        return cls(p.connect(p.GUI if gui else p.DIRECT))

    def disconnect(self) -> None:
        """Stop the physics server; safe to call twice."""
        if p.isConnected(physicsClientId=self.id):
            p.disconnect(physicsClientId=self.id)


def create_box(
    client: Client,
    *,
    size_m: tuple[float, float, float],
    mass_kg: float,
    rgba: tuple[float, float, float, float],
    position_m: tuple[float, float, float],
    yaw_rad: float = 0.0,
    friction: float = 0.6,
    friction_anchor: bool = True,
) -> int:
    """A box primitive (mass 0 makes it static). Friction anchors keep thin stacked boxes from creeping."""
    half = [s / 2.0 for s in size_m]
    collision = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client.id)
    visual = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=client.id)
    body = p.createMultiBody(
        baseMass=mass_kg,
        baseCollisionShapeIndex=collision,
        baseVisualShapeIndex=visual,
        basePosition=position_m,
        baseOrientation=p.getQuaternionFromEuler((0.0, 0.0, yaw_rad), physicsClientId=client.id),
        physicsClientId=client.id,
    )
    p.changeDynamics(
        body, -1, lateralFriction=friction, frictionAnchor=int(friction_anchor), physicsClientId=client.id
    )
    return body
