"""Collision events: robot or carried box touching anything other than its target."""

import math

import numpy as np
import pytest
from ruckig import InputParameter, Result, Ruckig, Trajectory

from hil.config import load_scenario
from hil.kinematics import load_geometry, solve
from hil.planning.limits import axis_limits
from hil.planning.pallet import pallet_cells
from hil.sim.world import World

PICK_XY = (0.450, 0.200)
BOX_TOP_Z = 0.110


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("default")


def _q(world: World, x: float, y: float, z: float, tool_rad: float | None = None) -> np.ndarray:
    solution = solve(load_geometry(world.scenario.robot.urdf), x, y, tool_rad)
    return np.array([z, *solution.joints_rad])


def _move(world: World, q_to, *, scale: float = 0.5) -> None:
    limits = axis_limits(world.scenario)
    move = InputParameter(4)
    move.current_position, move.target_position = list(world.robot.joint_positions()), list(q_to)
    move.max_velocity = list(limits.velocity * scale)
    move.max_acceleration = list(limits.acceleration * scale)
    move.max_jerk = list(limits.jerk * scale)
    trajectory = Trajectory(4)
    assert Ruckig(4).calculate(move, trajectory) == Result.Working
    for k in range(int(math.ceil(trajectory.duration / world.dt_s)) + 1):
        position, velocity, _ = trajectory.at_time(min(k * world.dt_s, trajectory.duration))
        world.robot.set_targets(position, velocity)
        world.step()


def _collisions(world: World):
    return [e for e in world.events if e.kind == "collision"]


def _pick(world: World, box_xy=PICK_XY):
    world.robot.reset(_q(world, *box_xy, BOX_TOP_Z + 0.025))
    _move(world, _q(world, *box_xy, BOX_TOP_Z + 0.0005))
    world.suction.set_valve(True)
    world.step()
    assert world.suction.held_box is not None
    _move(world, _q(world, *box_xy, BOX_TOP_Z + 0.05))


def _on_belt(world: World, x_m: float):
    return world.add_box((x_m, PICK_XY[1], BOX_TOP_Z - 0.005 + 0.001))


def test_the_cup_driven_into_the_pallet_raises_a_collision_with_its_force(scenario):
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        world.robot.reset(_q(world, 0.50, -0.14, 0.12))
        _move(world, _q(world, 0.50, -0.14, 0.095))  # 5 mm below the pallet top
        found = _collisions(world)
        assert len(found) == 1
        assert "robot cup touched pallet" in found[0].detail
        assert found[0].force_n > 0.0


def test_grasping_a_box_and_lifting_it_out_of_a_queue_is_not_a_collision(scenario):
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        _on_belt(world, 0.46)
        _on_belt(world, 0.52)  # pressed against the first by the belt
        world.step_for(1.0)
        _pick(world)
        assert _collisions(world) == []


def test_placing_a_carried_box_on_its_cell_is_not_a_collision(scenario):
    cell = pallet_cells(scenario)[0]
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        box = _on_belt(world, 0.46)
        world.step_for(1.0)
        _pick(world)
        x, y, _ = cell.centre_m
        _move(world, _q(world, x, y, cell.top_z_m + 0.03))
        _move(world, _q(world, x, y, cell.top_z_m))
        world.suction.set_valve(False)
        world.step_for(0.2)
        _move(world, _q(world, x, y, cell.top_z_m + 0.03))
        assert world.box_pose(box).position_m[2] == pytest.approx(cell.centre_m[2], abs=0.5e-3)
        assert _collisions(world) == []


def test_a_carried_box_swept_into_a_standing_box_is_a_collision(scenario):
    cells = pallet_cells(scenario)
    with World(scenario, np.random.default_rng(0), feeder=False) as world:
        standing = world.add_box(cells[1].centre_m)  # row 1, col 2
        carried = _on_belt(world, 0.46)
        world.step_for(1.0)
        _pick(world)
        x, y, _ = cells[0].centre_m
        low = cells[0].top_z_m + 0.002  # carried box 2 mm above the pallet: level with the standing one
        _move(world, _q(world, x - 0.03, y, low + 0.04, 0.0))
        _move(world, _q(world, x - 0.03, y, low, 0.0))
        _move(world, _q(world, x + 0.02, y, low, 0.0))  # sideways into the standing box
        found = _collisions(world)
        assert found, "no collision raised"
        assert found[0].box == carried.number
        assert f"touched box {standing.number}" in found[0].detail
