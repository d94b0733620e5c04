"""The two ants against rllab-curriculum's (the anchor code's) maze_ant_gan.py, ant_gan.py and ant_target.xml.

Facts read from the anchor (florensacc/rllab-curriculum): maze_id 0 is the U below with the robot at
'r' and cells of maze_size_scaling 2 m, coordinates shifted so the robot starts at the origin; goals
in goal_range 5 around goal_center (2, 2); the ant steps RK4 at 0.02 s once per action, starts at its
numeric init_qpos without noise, and is done when its torso height leaves [0.3, 1.0].
"""

import mujoco
import numpy as np
import pytest

from goid_curriculum.common.tasks import ANCHOR_ANT_POSE, anchor_ant_xml, logged_task_name, make_task
from sim_node.batched_env import BatchedEnv

# maze_env_utils.construct_maze(maze_id=0) as the anchor lists it (row i at y = 2 i, column j at x = 2 j).
ANCHOR_MAZE_0 = [
    [1, 1, 1, 1, 1],
    [1, "r", 0, 0, 1],
    [1, 1, 1, 0, 1],
    [1, "g", 0, 0, 1],
    [1, 1, 1, 1, 1],
]
# ant_target.xml's <numeric name="init_qpos">.
ANCHOR_INIT_QPOS = [0.0, 0.0, 0.55, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0, -1.0, 0.0, 1.0]
ANTS = ["free_ant", "maze_ant", "free_ant_rk4", "maze_ant_rk4"]


def anchor_free_cells() -> np.ndarray:
    """Centres of the anchor's free cells in its own coordinates (robot at the origin)."""
    robot = next((j, i) for i, row in enumerate(ANCHOR_MAZE_0) for j, cell in enumerate(row) if cell == "r")
    return np.array([(2.0 * (j - robot[0]), 2.0 * (i - robot[1]))
                     for i, row in enumerate(ANCHOR_MAZE_0) for j, cell in enumerate(row) if str(cell) != "1"])


def test_the_maze_ants_u_is_the_anchors_shifted_by_minus_2_2():
    task = make_task("maze_ant")
    shift = np.array([2.0, 2.0])  # ours + (2, 2) = the anchor's
    ours = task.coverage_grid(spacing=2.0) + shift  # one point per free 2 m cell, at its centre
    anchor = anchor_free_cells()
    assert sorted(map(tuple, ours)) == sorted(map(tuple, anchor))
    assert np.asarray(task.start) + shift == pytest.approx([0.0, 0.0])
    # goal_range 5 around goal_center (2, 2): [-3, 7]^2 in the anchor's coordinates.
    assert np.asarray(task.goal_low) + shift == pytest.approx([-3.0, -3.0])
    assert np.asarray(task.goal_high) + shift == pytest.approx([7.0, 7.0])
    # The wall cells of the anchor are infeasible goals here.
    walls = np.array([(2.0 * j, 2.0 * i) for i, row in enumerate(ANCHOR_MAZE_0) for j, cell in enumerate(row)
                      if str(cell) == "1"]) - 2.0 - shift
    assert not task.is_feasible(walls).any()
    assert task.success_radius == 1.0  # terminal_eps 1


def test_the_free_ant_has_no_walls_and_goals_in_minus_5_5():
    task = make_task("free_ant")
    model = mujoco.MjModel.from_xml_string(task.xml)
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(model.ngeom)]
    assert not any(name.startswith("wall_") for name in names) and task.walls == ()
    assert task.maze is None and task.start == (0.0, 0.0)
    assert task.is_feasible(np.array([[-5, -5], [5, 5], [0, 0]])).all()


@pytest.mark.parametrize("name", ANTS)
def test_the_ants_model_is_the_anchors(name):
    task = make_task(name)
    model = mujoco.MjModel.from_xml_string(task.xml)
    assert model.opt.timestep == 0.02 and task.frame_skip == 1
    # normalize maps [-1, 1] onto ctrlrange +-150; here ctrlrange +-1 with gear 150 is the same torque.
    assert np.all(model.actuator_ctrlrange == [-1.0, 1.0]) and np.all(model.actuator_gear[:, 0] == 150.0)
    # The anchor's actuator order: hip_4, ankle_4, hip_1, ankle_1, hip_2, ankle_2, hip_3, ankle_3.
    joints = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in model.actuator_trnid[:, 0]]
    assert joints == ["hip_4", "ankle_4", "hip_1", "ankle_1", "hip_2", "ankle_2", "hip_3", "ankle_3"]
    ant_geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] > 0]
    assert np.allclose(model.geom_solref[ant_geoms], [0.02, 1.0])
    assert np.allclose(model.geom_solimp[ant_geoms, :3], [0.8, 0.8, 0.01])
    # No self-collision: the ant's geoms have contype 1, conaffinity 0, as the anchor's default.
    assert np.all(model.geom_conaffinity[ant_geoms] == 0)
    # The start pose: the anchor's init_qpos at the start cell, no noise at reset.
    env = BatchedEnv(task, 3, nthread=1, seed=7)
    env.reset(np.zeros((3, 2)))
    expected = np.array(ANCHOR_INIT_QPOS) + np.r_[task.start, np.zeros(13)]
    assert np.array_equal(env.qpos, np.tile(expected, (3, 1))) and not env.qvel.any()
    assert ANCHOR_ANT_POSE == tuple(ANCHOR_INIT_QPOS[2:])
    env.close()


def test_the_observation_layout():
    task = make_task("maze_ant")
    env = BatchedEnv(task, 2, nthread=1, seed=0)
    goals = np.array([[2.0, 2.0], [-2.0, 2.5]])
    env.reset(goals)
    rng = np.random.default_rng(3)
    for _ in range(15):
        obs, *_ = env.step(rng.uniform(-1, 1, (2, 8)))
    model, data = env.model, mujoco.MjData(env.model)
    torso = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "torso")
    for b in range(2):
        data.qpos[:], data.qvel[:] = env.qpos[b], env.qvel[b]
        mujoco.mj_forward(model, data)
        # ant_env.py's 41: qpos 15, qvel 14, the torso's rotation matrix 9, then its position 3; then the goal.
        np.testing.assert_allclose(obs[b, 0:15], data.qpos, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(obs[b, 15:29], data.qvel, rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(obs[b, 29:38], data.xmat[torso], atol=1e-6)
        np.testing.assert_allclose(obs[b, 38:41], data.xpos[torso], atol=1e-6)
        np.testing.assert_array_equal(obs[b, 41:43], goals[b].astype(np.float32))


@pytest.mark.parametrize("height, done", [(0.29, True), (0.31, False), (0.99, False), (1.01, True)])
def test_an_episode_ends_when_the_torso_leaves_0_3_to_1(height, done):
    task = make_task("free_ant")
    env = BatchedEnv(task, 1, nthread=1, seed=0)
    # A floor that touches nothing, so that the ant hangs in the air: one 0.02 s step from rest drops it 2 mm.
    floor = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    env.model.geom_contype[floor] = env.model.geom_conaffinity[floor] = 0
    env.reset(np.array([[4.0, 4.0]]))
    env.qpos[0, 2] = height
    _, reward, terminated, truncated, _ = env.step(np.zeros((1, 8)))
    assert abs(env.qpos[0, 2] - height) < 0.005
    assert bool(terminated[0]) == done and not truncated[0] and reward[0] == 0.0


def test_both_integrators_stand_at_the_same_height():
    # At rest the ant's pose is the statics' answer, which does not depend on the integrator.
    poses = {}
    for name in ("free_ant", "free_ant_rk4"):
        env = BatchedEnv(make_task(name), 1, nthread=1, seed=0)
        env.reset(np.array([[4.0, 4.0]]))
        for _ in range(300):
            env.step(np.zeros((1, 8)))
        poses[name] = env.qpos[0].copy()
        env.close()
    assert 0.3 < poses["free_ant"][2] < 0.45
    np.testing.assert_allclose(poses["free_ant"], poses["free_ant_rk4"], atol=1e-6)


def rollout_positions(integrator: str, timestep: float, actions: np.ndarray) -> np.ndarray:
    """(B, T, 2) torso x, y after each 0.02 s control step of `actions` (B, T, 8) from the start pose."""
    xml = anchor_ant_xml([], (0.0, 0.0), integrator).replace('timestep="0.02"', f'timestep="{timestep}"')
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    substeps = int(round(0.02 / timestep))
    positions = np.zeros((actions.shape[0], actions.shape[1], 2))
    for b in range(actions.shape[0]):
        mujoco.mj_resetDataKeyframe(model, data, 0)
        for t in range(actions.shape[1]):
            data.ctrl[:] = actions[b, t]
            mujoco.mj_step(model, data, nstep=substeps)
            positions[b, t] = data.qpos[:2]
    return positions


def test_implicitfast_is_as_close_to_the_converged_motion_as_the_anchors_rk4():
    # Contacts make the ant's motion at 0.02 s far from converged in the timestep, whichever the
    # integrator: so instead of equal trajectories, implicitfast's torso error against RK4 at 0.0025 s
    # must stay within 1.5x of the anchor's RK4 at 0.02 s (measured: 0.6-1.3x over 100 steps).
    rng = np.random.default_rng(0)
    times = np.arange(50) * 0.02
    actions = 0.6 * np.sin(2 * np.pi * rng.uniform(0.5, 2, (32, 1, 8)) * times[None, :, None]
                           + rng.uniform(0, 2 * np.pi, (32, 1, 8)))
    reference = rollout_positions("RK4", 0.0025, actions)
    errors = {integrator: np.median(np.linalg.norm(rollout_positions(integrator, 0.02, actions) - reference,
                                                   axis=2), axis=0) for integrator in ("RK4", "implicitfast")}
    for step in (10, 25, 50):
        assert errors["implicitfast"][step - 1] <= 1.5 * errors["RK4"][step - 1] + 0.005, (step, errors)
    assert errors["RK4"][49] > 0.02  # the anchor's own motion is itself 2+ cm off the converged one


@pytest.mark.parametrize("name", ["free_ant", "maze_ant"])
def test_the_solver_never_needs_its_iteration_limit_and_euler_is_implicitfast(name):
    # results/ant_physics.md keeps the solver's defaults because Newton converges in a few iterations,
    # and notes that Euler steps these ants exactly as implicitfast (joint damping is their only
    # velocity-dependent force); a model change that broke either would change what those measure.
    task = make_task(name)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1.0, 1.0, (8, 100, 8))
    positions = {}
    for integrator in (mujoco.mjtIntegrator.mjINT_IMPLICITFAST, mujoco.mjtIntegrator.mjINT_EULER):
        model = mujoco.MjModel.from_xml_string(task.xml)
        model.opt.integrator = integrator
        data = mujoco.MjData(model)
        path = np.zeros((*actions.shape[:2], model.nq))
        for b, sequence in enumerate(actions):
            mujoco.mj_resetDataKeyframe(model, data, 0)
            for t, action in enumerate(sequence):
                data.ctrl[:] = action
                mujoco.mj_step(model, data)
                assert data.solver_niter[0] <= 10
                path[b, t] = data.qpos
        positions[integrator] = path
    assert model.opt.iterations == 100 and model.opt.tolerance == 1e-8
    np.testing.assert_array_equal(*positions.values())


def test_old_ant_bags_keep_their_task():
    assert logged_task_name("free_ant", None) == "free_ant_20hz"
    assert logged_task_name("maze_ant", "1") == "maze_ant_20hz"
    assert logged_task_name("maze_ant", "2") == "maze_ant"
    assert make_task("free_ant").revision == 2 and make_task("maze_ant_20hz").frame_skip == 5
