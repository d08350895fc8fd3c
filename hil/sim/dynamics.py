"""Joint torques and forces a motion needs, from pybullet inverse dynamics of the SCARA URDF.

The model runs on its own DIRECT client with two copies of the arm: one bare and one with the
payload added to the cup link. pybullet builds a body's inverse-dynamics model on the first call
and ignores later `changeDynamics`, so the payload is set before any call. The payload is merged
into the cup link: its mass, and its inertia about its own centre added to the cup's; the centre
stays the cup's, which changes nothing for this arm because every joint axis is vertical and the
box hangs on the tool axis.
"""

from __future__ import annotations

from pathlib import Path
from typing import cast

import numpy as np
import pybullet as p

from hil.config import Scenario
from hil.sim.bodies import Client
from hil.units import mm_to_m

_CUP_LINK = "cup"


class InverseDynamics:
    """Joint efforts (z: N, j1..j3: N·m) for sampled (q, qd, qdd) of the four axes, with or without payload."""

    def __init__(self, urdf: Path, *, payload_kg: float, payload_size_m: tuple[float, float, float],
                 gravity_m_s2: float = -9.81):
        self._client = Client.connect()
        p.setGravity(0.0, 0.0, gravity_m_s2, physicsClientId=self._client.id)
        self._bare = self._load(urdf)
        self._loaded = self._load(urdf)
        self._add_payload(self._loaded, payload_kg, payload_size_m)

    @classmethod
    def for_scenario(cls, scenario: Scenario) -> InverseDynamics:
        """The scenario's arm, box (as the payload) and gravity."""
        return cls(scenario.robot.urdf, payload_kg=scenario.boxes.mass_kg,
                   payload_size_m=cast("tuple[float, float, float]",
                                       tuple(float(v) for v in mm_to_m(np.array(scenario.boxes.size_mm)))),
                   gravity_m_s2=scenario.physics.gravity_m_s2)

    def _load(self, urdf: Path) -> int:
        return p.loadURDF(str(urdf), useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE,
                          physicsClientId=self._client.id)

    def _link_index(self, body: int, name: str) -> int:
        for joint in range(p.getNumJoints(body, physicsClientId=self._client.id)):
            if p.getJointInfo(body, joint, physicsClientId=self._client.id)[12].decode() == name:
                return joint
        raise ValueError(f"URDF has no link {name!r}")

    def _add_payload(self, body: int, mass_kg: float, size_m: tuple[float, float, float]) -> None:
        cup = self._link_index(body, _CUP_LINK)
        info = p.getDynamicsInfo(body, cup, physicsClientId=self._client.id)
        sx, sy, sz = size_m
        box_inertia = mass_kg / 12.0 * np.array([sy * sy + sz * sz, sx * sx + sz * sz, sx * sx + sy * sy])
        p.changeDynamics(body, cup, mass=info[0] + mass_kg, localInertiaDiagonal=list(np.add(info[2], box_inertia)),
                         physicsClientId=self._client.id)

    def efforts(self, q, qd, qdd, *, carrying: bool) -> np.ndarray:
        """Efforts (N, 4) for states (N, 4): the Z force in newtons, then the joint torques in N·m."""
        body = self._loaded if carrying else self._bare
        rows = [
            p.calculateInverseDynamics(body, list(qi), list(vi), list(ai), physicsClientId=self._client.id)
            for qi, vi, ai in zip(np.asarray(q, float), np.asarray(qd, float), np.asarray(qdd, float))
        ]
        return np.array(rows, dtype=float).reshape(-1, 4)

    def close(self) -> None:
        """Disconnect the model's physics client."""
        self._client.disconnect()

    def __enter__(self) -> InverseDynamics:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
