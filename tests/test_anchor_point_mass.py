"""point_mass_multipath against the anchor code (rllab-curriculum's maze_id 11 point mass) and its fixes.

The anchor's numbers, restated in docs/design.md §5: the walls its plotting code draws for maze_id 11
(`maze_evaluate.py`), the point2.xml model (RK4, 0.02 s, a 0.1 m sphere of density 100, motors
clip(2a, -2, 2) through rllab's `normalize`), one physics step per action, and MANUAL_COLLISION.
"""

import math

import mujoco
import numpy as np
import pytest

from goid_curriculum.common.tasks import logged_task_name, make_task
from sim_node.batched_env import BatchedEnv

# maze_evaluate.py's maze_context for maze_id 11: (x, y, width, height) of each wall rectangle.
ANCHOR_WALL_RECTANGLES = [(-7, 5, 14, 2), (5, -7, 2, 14), (-7, -7, 14, 2), (-7, -7, 2, 14),
                          (-3, 1, 10, 2), (-3, -3, 2, 6), (-3, -3, 6, 2)]
SPHERE_MASS = 100 * 4 / 3 * math.pi * 0.1 ** 3  # density 100, radius 0.1


def inside_anchor_wall(points: np.ndarray) -> np.ndarray:
    """(N,) bool: points inside any of the anchor's wall rectangles (open interiors)."""
    inside = np.zeros(len(points), dtype=bool)
    for x, y, w, h in ANCHOR_WALL_RECTANGLES:
        inside |= (points[:, 0] > x) & (points[:, 0] < x + w) & (points[:, 1] > y) & (points[:, 1] < y + h)
    return inside


def test_free_cells_are_the_anchors():
    task = make_task("point_mass_multipath")
    centres = np.array([(x, y) for x in range(-6, 7, 2) for y in range(-6, 7, 2)], dtype=float)
    anchor_free = centres[~inside_anchor_wall(centres)]
    ours_free = centres[task.is_feasible(centres)]
    assert len(anchor_free) == 17
    assert sorted(map(tuple, ours_free)) == sorted(map(tuple, anchor_free))
    # The corridor winds from the start at the origin to the far corner (4, 4).
    assert task.start == (0.0, 0.0) and task.is_feasible(np.array([[0.0, 0.0], [4.0, 4.0]])).all()


def test_goals_inside_any_wall_are_infeasible():
    task = make_task("point_mass_multipath")
    rng = np.random.default_rng(0)
    points = rng.uniform(-7, 7, size=(20_000, 2))
    in_wall = inside_anchor_wall(points)
    assert in_wall.sum() > 5_000
    assert not task.is_feasible(points[in_wall]).any()
    assert task.is_feasible(points[~in_wall]).all()  # and the rest of [-7, 7]^2 is free space


def test_the_model_is_point2():
    task = make_task("point_mass_multipath")
    model = mujoco.MjModel.from_xml_string(task.xml)
    assert model.opt.timestep == 0.02 and model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert task.frame_skip == 1 and task.qpos_noise == 0.0 and task.qvel_noise == 0.0
    agent = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "agent")
    assert model.body_mass[agent] == pytest.approx(SPHERE_MASS)
    assert np.all(model.dof_damping == 0) and np.all(model.dof_armature == 0)
    # normalize: ctrl = clip(2a, -2, 2), written as gear 2 on clip(a, -1, 1).
    assert model.actuator_gear[:, 0].tolist() == [2.0, 2.0]
    assert model.actuator_ctrlrange.tolist() == [[-1.0, 1.0], [-1.0, 1.0]]


@pytest.mark.parametrize("action", [(1.0, 0.0), (-0.4, 0.25), (3.0, -0.5)])
def test_constant_action_moves_a_frictionless_mass(action):
    task = make_task("point_mass_multipath")
    env = BatchedEnv(task, 1, nthread=1, seed=0)
    env.reset(np.array([[4.0, 4.0]]))
    steps = 30  # 0.6 s: at most 0.86 m, inside the start cell and the corridor to its right
    for _ in range(steps):
        obs, *_ = env.step(np.array([action]))
    force = 2 * np.clip(action, -1, 1)
    t = steps * 0.02
    # x = F t^2 / (2 m), v = F t / m: RK4 is exact for a constant force.
    assert obs[0, 0:2] == pytest.approx(force * t * t / (2 * SPHERE_MASS), abs=1e-5)
    assert obs[0, 2:4] == pytest.approx(force * t / SPHERE_MASS, abs=1e-5)


def test_a_step_into_a_wall_does_not_end_inside_it():
    task = make_task("point_mass_multipath")
    env = BatchedEnv(task, 3, nthread=1, seed=0)
    env.reset(np.tile([[4.0, 4.0]], (3, 1)))
    # Full force left (the wall x in [-3, -1]), up (the wall y in [1, 3]) and down (y in [-3, -1]).
    actions = np.array([[-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    positions = []
    for _ in range(150):  # 3 s: fast enough to cross a contact in one step without the undo
        obs, *_ = env.step(actions)
        positions.append(obs[:, 0:2].copy())
    positions = np.array(positions).reshape(-1, 2)
    assert task.is_feasible(positions).all()
    assert positions[:, 0].min() > -1.0 and positions[:, 1].max() < 1.0 and positions[:, 1].min() > -1.0
    # They got to the walls: within the sphere's radius of each face.
    assert obs[0, 0] < -0.85 and obs[1, 1] > 0.85 and obs[2, 1] < -0.85


def test_an_undone_step_keeps_the_velocity():
    task = make_task("point_mass_multipath")
    env = BatchedEnv(task, 1, nthread=1, seed=0)
    env.reset(np.array([[4.0, 4.0]]))
    # Place the point just before the wall face x = -1, moving into it at 20 m/s (0.4 m per step).
    env.qpos[0] = [-0.75, 0.0]
    env.qvel[0] = [-20.0, 0.0]
    obs, *_ = env.step(np.zeros((1, 2)))
    assert obs[0, 0:2].tolist() == pytest.approx([-0.75, 0.0])  # the step into the wall is undone
    assert obs[0, 2] < -1.0  # the velocity it had after the step is kept (rllab's set_xy moves only x, y)


def test_old_bags_of_the_cross_maze_keep_their_task():
    assert logged_task_name("point_mass_multipath", None) == "point_mass_cross"
    assert logged_task_name("point_mass_multipath", "1") == "point_mass_cross"
    assert logged_task_name("point_mass_multipath", "2") == "point_mass_multipath"
    assert logged_task_name("point_mass_cross", None) == "point_mass_cross"
    assert make_task("point_mass_multipath").revision == 2


def test_the_anchors_floor_contact_changes_nothing():
    # point2.xml's floor (conaffinity 1) touches the sphere at distance 0; without a vertical joint its
    # contact has no effect on x, y, which is why the floor here does not collide.
    xml = make_task("point_mass_multipath").xml
    anchor_floor = xml.replace('type="plane" size="10 10 0.1" contype="0" conaffinity="0"',
                               'type="plane" size="10 10 0.1" conaffinity="1" condim="3"')
    assert anchor_floor != xml
    actions = np.random.default_rng(0).uniform(-1, 1, size=(200, 2))
    trajectories = []
    for model_xml in (xml, anchor_floor):
        model = mujoco.MjModel.from_xml_string(model_xml)
        data = mujoco.MjData(model)
        states = []
        for action in actions:
            data.ctrl[:] = action
            mujoco.mj_step(model, data)
            states.append(np.concatenate([data.qpos, data.qvel]))
        trajectories.append(np.array(states))
        if model_xml is anchor_floor:
            assert data.ncon >= 1  # the floor contact is there, and does nothing
    np.testing.assert_allclose(trajectories[0], trajectories[1], atol=1e-12)
