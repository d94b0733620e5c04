"""The MuJoCo tasks and BatchedEnv: physics sanity, determinism, rollout == mj_step, feasibility."""

import math

import mujoco
import numpy as np
import pytest
from threadpoolctl import threadpool_info

from goid_curriculum.common.tasks import TASKS, make_task, reward
from sim_node.batched_env import FULL_STATE, BatchedEnv


def far_goal(task):
    """A feasible goal far from the start (never reached in a short test)."""
    grid = task.coverage_grid()
    return grid[np.argmax(np.linalg.norm(grid - np.asarray(task.start), axis=1))]


def test_registry_facts():
    assert set(TASKS) == {"point_mass_multipath", "point_mass_cross", "free_ant", "maze_ant", "free_ant_rk4",
                          "maze_ant_rk4", "free_ant_20hz", "maze_ant_20hz",
                          "point_nd2", "point_nd3", "point_nd4", "point_nd5", "point_nd6"}
    pm, free, maze = make_task("point_mass_multipath"), make_task("free_ant"), make_task("maze_ant")
    cross = make_task("point_mass_cross")
    for point in (pm, cross):
        assert (point.obs_dim, point.act_dim, point.success_radius, point.horizon) == (6, 2, 0.3, 400)
        assert point.samples_per_update == 20_000
    integrators = {"free_ant": "IMPLICITFAST", "maze_ant": "IMPLICITFAST", "free_ant_rk4": "RK4",
                   "maze_ant_rk4": "RK4", "free_ant_20hz": "IMPLICITFAST", "maze_ant_20hz": "IMPLICITFAST"}
    for name, integrator in integrators.items():
        ant = make_task(name)
        assert (ant.obs_dim, ant.act_dim, ant.success_radius, ant.horizon) == (43, 8, 1.0, 500)
        assert ant.samples_per_update == 100_000
        assert ant.goal_low == (-5.0, -5.0) and ant.goal_high == (5.0, 5.0)
        model = mujoco.MjModel.from_xml_string(ant.xml)
        assert model.nu == 8 and model.nq == 15 and model.nv == 14
        assert model.opt.integrator == getattr(mujoco.mjtIntegrator, f"mjINT_{integrator}")
    assert pm.start == (0.0, 0.0) and free.start == (0.0, 0.0) and maze.start == (-2.0, -2.0)
    assert make_task("maze_ant_20hz").start == (-2.0, 2.0)
    assert cross.start == (0.0, 0.0)
    # maze_gan.py: goal_range 7 around goal_center (0, 0).
    assert pm.goal_low == (-7.0, -7.0) and pm.goal_high == (7.0, 7.0)
    assert cross.goal_low == (-3.5, -3.5) and cross.goal_high == (3.5, 3.5)
    with pytest.raises(KeyError, match="unknown env"):
        make_task("cartpole")


def test_reward_is_indicator():
    achieved = np.array([[0.0, 0.0], [0.29, 0.0], [0.3, 0.0], [1.0, 1.0]])
    desired = np.zeros((4, 2))
    assert reward(achieved, desired, 0.3).tolist() == [1.0, 1.0, 0.0, 0.0]


@pytest.mark.parametrize("name, cell, walls", [("point_mass_multipath", 2.0, 32), ("point_mass_cross", 1.0, 44),
                                              ("maze_ant", 2.0, 18)])
def test_walls_cover_exactly_the_wall_cells(name, cell, walls):
    # Wall cells of docs/design.md §5's pictures counted by hand: 32 in maze_id 11 (24 outer, 8 inner),
    # 44 in the cross maze, 18 in the U-maze.
    model = mujoco.MjModel.from_xml_string(make_task(name).xml)
    area = sum(4 * model.geom_size[g][0] * model.geom_size[g][1] for g in range(model.ngeom)
               if mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g).startswith("wall_"))
    assert area == pytest.approx(walls * cell * cell)


def test_feasibility_matches_the_maze_pictures():
    pm, maze, free = make_task("point_mass_cross"), make_task("maze_ant"), make_task("free_ant")
    # Points read off docs/design.md §5 (row 0 is +y, 1 m cells centred): (-2, 2) is row 2 col 2, a wall.
    assert pm.is_feasible(np.array([[0, 0], [-1, 1], [3, 3], [0, 2.2], [-3.4, 0.0]])).all()
    assert not pm.is_feasible(np.array([[-2, 2], [2, -2], [1, 2], [4, 0], [-3.4, 3.6], [9, 9]])).any()
    # U-maze, 2 m cells, start bottom-left: the bar in the middle is a wall; the far end of the U is free.
    assert maze.is_feasible(np.array([[-2, -2], [0, -2], [2, 0], [-2, 2], [2.9, 2.9]])).all()
    assert not maze.is_feasible(np.array([[0, 0], [-2, 0], [-4.5, 0], [0, -4.5], [5.5, 0]])).any()
    old_maze = make_task("maze_ant_20hz")  # the same U mirrored in y
    assert old_maze.is_feasible(np.array([[-2, 2], [0, 2], [2, 0], [-2, -2], [2.9, -2.9]])).all()
    assert free.is_feasible(np.array([[-5, -5], [5, 5], [0.3, -4.9]])).all()
    assert not free.is_feasible(np.array([[5.01, 0], [0, -6], [np.nan, 0]])).any()


@pytest.mark.parametrize("name, count", [
    ("point_mass_multipath", 17 * 16),  # the anchor's 272: 17 free 2 m cells, 16 points each
    ("point_mass_cross", 37 * 4),  # 37 free 1 m cells, 4 grid points each
    ("maze_ant", 7 * 16),              # 7 free 2 m cells, 16 points each
    ("free_ant", 20 * 20),
])
def test_coverage_grid_only_in_free_space(name, count):
    task = make_task(name)
    grid = task.coverage_grid(spacing=0.5)
    assert grid.shape == (count, 2)
    assert task.is_feasible(grid).all()
    assert len(np.unique(grid, axis=0)) == count
    # Spacing 0.5, cell-centred: every coordinate is k/2 + 1/4.
    assert np.allclose(np.mod(grid - 0.25, 0.5), 0.0)
    samples = task.sample_feasible(500, np.random.default_rng(0))
    assert samples.shape == (500, 2) and task.is_feasible(samples).all()


def test_point_mass_constant_action_moves_as_damped_mass():
    task = make_task("point_mass_cross")
    env = BatchedEnv(task, 2, nthread=1, seed=0, horizon=1000)
    start = env.reset(np.tile(far_goal(task), (2, 1)))[:, :2].copy()
    action = np.array([[0.5, 0.0], [0.0, -0.3]])
    steps = 15  # 1.5 s, still inside the free corridors through the start
    for _ in range(steps):
        obs, *_ = env.step(action)
    # m dv/dt = F - c v with m = 1 kg, c = 1 N s/m: v(t) = F (1 - exp(-t)).
    t = steps * task.frame_skip * env.model.opt.timestep
    expected_velocity = action * (1 - math.exp(-t))
    assert obs[:, 2:4] == pytest.approx(expected_velocity, abs=0.02)
    expected_displacement = action * (t - (1 - math.exp(-t)))
    assert obs[:, 0:2] - start == pytest.approx(expected_displacement, abs=0.03)


def test_point_mass_does_not_pass_a_wall():
    task = make_task("point_mass_cross")
    env = BatchedEnv(task, 1, nthread=1, seed=0, horizon=1000)
    env.reset(np.array([far_goal(task)]))
    xs = []
    for _ in range(120):  # 12 s at full force towards +x: the corridor y = 0 ends at x = 3.5
        obs, *_ = env.step(np.array([[5.0, 0.0]]))  # clipped to 1
        xs.append(obs[0, 0])
    radius = 0.15
    assert max(xs) < 3.5 - radius + 0.02
    assert xs[-1] > 3.5 - radius - 0.05  # it did get there and rests against the wall


def test_ant_standing_still_stays_healthy_and_truncates_at_the_horizon():
    task = make_task("maze_ant")
    env = BatchedEnv(task, 2, nthread=2, seed=1)
    env.reset(np.tile(far_goal(task), (2, 1)))
    zero = np.zeros((2, 8))
    for step in range(1, task.horizon + 1):
        _, rew, terminated, truncated, _ = env.step(zero)
        assert not terminated.any(), f"terminated at step {step}"
        assert truncated.all() == (step == task.horizon)
        assert not rew.any()
    torso_z = env.qpos[:, 2]
    assert ((torso_z > 0.3) & (torso_z < 0.8)).all()


def test_ant_random_actions_stay_finite():
    task = make_task("free_ant")
    env = BatchedEnv(task, 8, nthread=2, seed=2)
    env.reset(np.tile(far_goal(task), (8, 1)))
    rng = np.random.default_rng(0)
    for _ in range(100):
        obs, *_ = env.step(rng.standard_normal((8, 8)))
    assert np.isfinite(obs).all()
    assert np.abs(env.qvel).max() < 1e3


@pytest.mark.parametrize("name", sorted(TASKS))
def test_goal_at_start_terminates_at_the_first_step(name):
    task = make_task(name)
    env = BatchedEnv(task, 3, nthread=1, seed=3)
    obs = env.reset(np.tile(task.start, (3, 1)))
    assert obs[:, -task.goal_dim:] == pytest.approx(np.tile(task.start, (3, 1)))
    _, rew, terminated, truncated, achieved = env.step(np.zeros((3, task.act_dim)))
    assert rew.tolist() == [1.0] * 3 and terminated.all() and not truncated.any()
    assert np.linalg.norm(achieved - np.asarray(task.start), axis=1).max() < task.success_radius


def test_truncation_exactly_at_the_horizon():
    task = make_task("point_mass_multipath")
    env = BatchedEnv(task, 2, nthread=1, seed=0, horizon=7)
    env.reset(np.tile(far_goal(task), (2, 1)))
    flags = [env.step(np.zeros((2, 2)))[2:4] for _ in range(7)]
    assert [bool(trunc.all()) for _, trunc in flags] == [False] * 6 + [True]
    assert not any(term.any() for term, _ in flags)
    # Resetting only copy 1 restarts its clock alone.
    env.reset(np.array([far_goal(task)]), mask=np.array([False, True]))
    assert env.steps.tolist() == [7, 0]


def run_actions(name, seed, actions):
    task = make_task(name)
    env = BatchedEnv(task, actions.shape[1], nthread=2, seed=seed)
    env.reset(np.tile(far_goal(task), (actions.shape[1], 1)))
    states = []
    for a in actions:
        env.step(a)
        states.append(env.state.copy())
    return np.array(states)


@pytest.mark.parametrize("name", ["point_mass_multipath", "point_mass_cross", "maze_ant"])
def test_same_seed_same_trajectory(name):
    act_dim = make_task(name).act_dim
    actions = np.random.default_rng(5).standard_normal((20, 4, act_dim))
    first, again = run_actions(name, 11, actions), run_actions(name, 11, actions)
    np.testing.assert_array_equal(first, again)
    # The seed draws the reset noise; the anchor's point starts at rest at the origin, so it has none.
    assert np.array_equal(first, run_actions(name, 12, actions)) == (make_task(name).qpos_noise == 0)


@pytest.mark.parametrize("name", ["point_mass_multipath", "free_ant"])
def test_batched_rollout_equals_plain_mj_step(name):
    task = make_task(name)
    num_envs, steps = 4, 20
    env = BatchedEnv(task, num_envs, nthread=2, seed=4)
    env.reset(np.tile(far_goal(task), (num_envs, 1)))
    initial = env.state.copy()
    actions = 0.7 * np.random.default_rng(6).standard_normal((steps, num_envs, task.act_dim))
    batched = []
    for a in actions:
        env.step(a)
        batched.append(env.state.copy())
    batched = np.array(batched)

    model = mujoco.MjModel.from_xml_string(task.xml)
    for b in range(num_envs):
        for zero_warmstart in (True, False):
            data = mujoco.MjData(model)
            mujoco.mj_setState(model, data, initial[b], FULL_STATE)
            state = np.empty(env.nstate)
            for t in range(steps):
                if zero_warmstart:  # what rollout does at the start of each call
                    data.qacc_warmstart[:] = 0
                data.ctrl[:] = np.clip(actions[t, b], -1, 1)
                for _ in range(task.frame_skip):
                    mujoco.mj_step(model, data)
                mujoco.mj_getState(model, data, state, FULL_STATE)
                if zero_warmstart:
                    np.testing.assert_array_equal(batched[t, b], state)
                else:
                    np.testing.assert_allclose(batched[t, b], state, rtol=0, atol=1e-6)


def test_ant_touches_maze_walls():
    task = make_task("maze_ant")
    model = mujoco.MjModel.from_xml_string(task.xml)
    data = mujoco.MjData(model)
    data.qpos[0:3] = (-2.0, 2.8, 0.55)  # torso 0.2 m from the top wall's face at y = 3
    mujoco.mj_forward(model, data)
    names = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, int(g))
             for c in data.contact[: data.ncon] for g in (c.geom1, c.geom2)}
    assert any(name.startswith("wall_") for name in names), names


def test_an_env_limits_numpy_blas_to_one_thread():
    # OpenBLAS's spinning workers slowed the policy's matmuls beside MuJoCo's threads.
    env = BatchedEnv(make_task("point_mass_multipath"), 2, nthread=1, seed=0)
    env.close()
    blas = [info for info in threadpool_info() if info["user_api"] == "blas"]
    assert blas and all(info["num_threads"] == 1 for info in blas)
