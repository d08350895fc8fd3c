"""The URDF is the single source of truth and loads in check_urdf, pybullet and rerun."""

import shutil
import subprocess

import numpy as np
import pybullet as p
import pytest

from hil.kinematics import forward
from hil.paths import robot_urdf


def test_geometry_is_read_from_the_urdf_with_the_papers_numbers(geometry):
    assert (geometry.base_x_m, geometry.l1_m, geometry.l2_m, geometry.l3_m) == (0.1, 0.26, 0.24, 0.06)
    assert np.degrees(geometry.upper_rad) == pytest.approx([90, 110, 120])
    assert np.degrees(geometry.lower_rad) == pytest.approx([-90, -110, -120])
    assert geometry.tool_z_offset_m == pytest.approx(0.0, abs=1e-12)


def test_urdf_passes_check_urdf():
    check_urdf = shutil.which("check_urdf")
    assert check_urdf, "check_urdf missing: install the Debian package liburdfdom-tools"
    result = subprocess.run([check_urdf, str(robot_urdf())], capture_output=True, text=True, timeout=30)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Successfully Parsed XML" in result.stdout


def test_pybullet_cup_link_matches_analytic_fk_on_200_random_joint_samples(geometry):
    client = p.connect(p.DIRECT)
    try:
        robot = p.loadURDF(str(robot_urdf()), useFixedBase=True, physicsClientId=client)
        names = {
            p.getJointInfo(robot, i, physicsClientId=client)[1].decode(): i
            for i in range(p.getNumJoints(robot, physicsClientId=client))
        }
        rng = np.random.default_rng(3)
        lo, hi = np.array(geometry.lower_rad), np.array(geometry.upper_rad)
        worst_m = 0.0
        for _ in range(200):
            q = rng.uniform(lo, hi)
            z = rng.uniform(*geometry.z_limits_m)
            for name, value in zip(("z", "j1", "j2", "j3"), (z, *q)):
                p.resetJointState(robot, names[name], value, physicsClientId=client)
            cup = p.getLinkState(robot, names["tool"], computeForwardKinematics=True, physicsClientId=client)[4]
            x, y, _ = forward(geometry, q)
            worst_m = max(worst_m, np.abs(np.array(cup) - [x, y, z + geometry.tool_z_offset_m]).max())
        assert worst_m <= 1e-6
    finally:
        p.disconnect(physicsClientId=client)


def test_rerun_urdf_loader_reads_every_joint():
    from rerun.urdf import UrdfTree

    tree = UrdfTree.from_file_path(robot_urdf())
    assert {j.name for j in tree.joints()} >= {"z", "j1", "j2", "j3", "tool"}


def test_arm_links_have_tight_bounding_boxes_so_a_nearby_stack_is_not_woken(geometry):
    # A tilted principal-axes frame (from a product of inertia) makes Bullet's box of a link's
    # collision shape several times taller than the shape; the arm then wakes the stack it passes.
    from hil.sim.bodies import Client
    from hil.sim.robot import Robot

    client = Client.connect()
    try:
        robot = Robot(client, robot_urdf())
        rng = np.random.default_rng(5)
        lo, hi = np.array(geometry.lower_rad), np.array(geometry.upper_rad)
        worst_excess_m = 0.0
        for _ in range(50):
            robot.reset(np.concatenate([[rng.uniform(*geometry.z_limits_m)], rng.uniform(lo, hi)]))
            for link in robot.link_names:
                shapes = p.getCollisionShapeData(robot.body_id, link, physicsClientId=client.id)
                if len(shapes) != 1 or shapes[0][2] != p.GEOM_BOX:
                    continue
                low, high = p.getAABB(robot.body_id, link, physicsClientId=client.id)
                worst_excess_m = max(worst_excess_m, (high[2] - low[2]) - shapes[0][3][2])
        assert worst_excess_m <= 0.003  # the 1 mm collision margin on each side
    finally:
        client.disconnect()
