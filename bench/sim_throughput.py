"""Simulation throughput per env, same model and thread count, all in one run (issue 5, "Measure").

(a)  raw batched `mujoco.rollout` with zero actions, one call per control step (frame skip physics
     steps), the states carried from call to call: the physics floor of closed-loop stepping;
(a1) the same physics as one long rollout call (no per-step return to Python), for reference;
(a2) as (a), but on the shards of the sim node's ShardedEnv (default 2), each in its own Python
     thread with its own call per step (`mujoco.rollout` releases the GIL; a shard gets a pool only
     with 2 or more threads of its own): the pool's per-call cost, which matters for small batches
     (the point mass's 50 copies in `goid train`);
(b)  our BatchedEnv with the policy acting: `sim_node.runner.collect` (policy forward, sampling,
     log-probs, rewards, terminations, auto-resets, experience arrays);
(b2) the same collect on the ShardedEnv the sim node runs (each shard's loop in its own thread);
(c)  Gymnasium itself: our task as a `gymnasium.envs.mujoco.MujocoEnv` (same MJCF file, same frame
     skip; its step is mj_step(nstep=frame_skip) + mj_rnePostConstraint, as Gymnasium-Robotics'
     maze envs do) under TimeLimit, in a `gymnasium.vector.SyncVectorEnv` (same-step autoreset), the
     policy evaluated on the stacked observations;
(c0) a lean hand-written loop of single envs, for reference: per env in Python set ctrl,
     mj_step(nstep=frame_skip), observation, reward, termination, reset when done; no Gymnasium.

(c) and (c0) run min(B, --num-envs-gym) single envs: their cost per env-step does not depend on B.
Rounds interleave all of them so that load from other processes hits each alike; we print each one's
median env-steps/s and the medians of the per-round ratios. Ratios that involve (b) need the cores
free: (b) uses nthread threads, (c) and (c0) one.

    .venv/bin/python bench/sim_throughput.py [--envs point_mass_multipath free_ant maze_ant]
        [--num-envs-point-mass 1024] [--num-envs-ant 256] [--num-envs-gym 64] [--nthread N]
        [--rounds 7] [--steps 40]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time

import gymnasium as gym
import mujoco
import numpy as np
import torch
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

from goid_curriculum.common.cores import available_cores, torch_threads
from goid_curriculum.common.policy import GaussianActor
from goid_curriculum.common.tasks import Task, make_task, reward
from sim_node.batched_env import FULL_STATE, BatchedEnv, ShardedEnv, reset_to_start
from sim_node.runner import collect

TARGETS = {"point_mass": (0.5, 4.0), "ant": (0.8, 2.0)}  # by agent: every point-mass maze, every ant


def raw_rollout(env: BatchedEnv, steps: int) -> float:
    """(a): env-steps/s of zero-action rollout calls, one per control step."""
    state = np.tile(env.initial_state, (env.num_envs, 1))
    control = np.zeros_like(env.control)
    trajectory = np.zeros_like(env.trajectory)
    start = time.perf_counter()
    for _ in range(steps):
        env.rollout(state, control, trajectory, env.sensordata)  # hands the shards' Python turn over
        state[:] = trajectory[:, -1]
    return steps * env.num_envs / (time.perf_counter() - start)


def raw_rollout_one_call(env: BatchedEnv, steps: int) -> float:
    """(a1): env-steps/s of one zero-action rollout call of steps * frame_skip physics steps."""
    nstep = steps * env.task.frame_skip
    state = np.tile(env.initial_state, (env.num_envs, 1))
    control = np.zeros((env.num_envs, nstep, env.model.nu))
    trajectory = np.zeros((env.num_envs, nstep, env.nstate))
    sensordata = np.zeros((env.num_envs, nstep, env.model.nsensordata))
    start = time.perf_counter()
    env.pool.rollout(env.batch_models, env.thread_data, state, control, skip_checks=True,
                     nstep=nstep, state=trajectory, sensordata=sensordata)
    return steps * env.num_envs / (time.perf_counter() - start)


def raw_rollout_split(envs: list[BatchedEnv], steps: int) -> float:
    """(a2): env-steps/s of (a) with one thread per env of `envs` (each nthread=0: no pool)."""
    threads = [threading.Thread(target=raw_rollout, args=(env, steps)) for env in envs]
    start = time.perf_counter()
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return steps * sum(env.num_envs for env in envs) / (time.perf_counter() - start)


def our_env(env: BatchedEnv | ShardedEnv, actor: GaussianActor, goals: np.ndarray, steps: int, seed: int) -> float:
    """(b), (b2): env-steps/s of `collect` with the policy acting."""
    start = time.perf_counter()
    collect(env, actor, goals, steps * env.num_envs, seed)
    return steps * env.num_envs / (time.perf_counter() - start)


class SingleEnv:
    """One Gymnasium-style MuJoCo env: its own MjData, stepped with mj_step(nstep=frame_skip)."""

    def __init__(self, task: Task, model: mujoco.MjModel, rng: np.random.Generator):
        self.task, self.model, self.data, self.rng = task, model, mujoco.MjData(model), rng
        self.goal = np.zeros(task.goal_dim)
        self.steps = 0

    def reset(self, goal: np.ndarray) -> np.ndarray:
        """Gymnasium-style reset: the start pose + noise, zero time; returns the observation."""
        reset_to_start(self.model, self.data)
        self.data.qpos[:] += self.rng.uniform(-self.task.qpos_noise, self.task.qpos_noise, self.model.nq)
        self.data.qvel[:] += self.task.qvel_noise * self.rng.standard_normal(self.model.nv)
        self.goal[:] = goal
        self.steps = 0
        return self.observation()

    def observation(self) -> np.ndarray:
        """Agent state followed by the goal, for this env alone."""
        state = np.empty((1, self.task.state_dim), dtype=np.float32)
        self.task.agent_state(self.data.qpos[None], self.data.qvel[None], state)
        return np.concatenate([state[0], self.goal.astype(np.float32)])

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        """Gymnasium-style step: ctrl, frame_skip physics steps, observation, reward, done flags."""
        self.data.ctrl[:] = np.clip(action, self.model.actuator_ctrlrange[:, 0],
                                    self.model.actuator_ctrlrange[:, 1])
        mujoco.mj_step(self.model, self.data, nstep=self.task.frame_skip)
        self.steps += 1
        achieved = self.data.qpos[: self.task.goal_dim]
        rew = float(reward(achieved[None], self.goal[None], self.task.success_radius)[0])
        terminated = rew > 0
        if self.task.healthy_z_range is not None:
            low, high = self.task.healthy_z_range
            terminated |= not (low <= self.data.qpos[2] <= high)
        truncated = self.steps >= self.task.horizon and not terminated
        return self.observation(), rew, terminated, truncated


class GymGoalEnv(MujocoEnv):
    """Our task as a Gymnasium MuJoCo env: goal-conditioned, indicator reward, ant health check."""

    metadata = {"render_modes": ["human", "rgb_array", "depth_array"]}

    def __init__(self, task: Task, xml_path: str, goals: np.ndarray):
        self.task, self.goals = task, goals
        self.goal = np.zeros(task.goal_dim)
        space = gym.spaces.Box(-np.inf, np.inf, (task.obs_dim,), np.float32)
        MujocoEnv.__init__(self, xml_path, task.frame_skip, observation_space=space)
        if self.model.nkey:  # the task's start pose (keyframe 0), not qpos0
            self.init_qpos = self.model.key_qpos[0].copy()

    def observation(self) -> np.ndarray:
        """Agent state followed by the goal."""
        state = np.empty((1, self.task.state_dim), dtype=np.float32)
        self.task.agent_state(self.data.qpos[None], self.data.qvel[None], state)
        return np.concatenate([state[0], self.goal.astype(np.float32)])

    def step(self, action):
        """Gymnasium step: do_simulation, then observation, reward, termination."""
        self.do_simulation(action, self.frame_skip)
        achieved = self.data.qpos[: self.task.goal_dim]
        rew = float(reward(achieved[None], self.goal[None], self.task.success_radius)[0])
        terminated = rew > 0
        if self.task.healthy_z_range is not None:
            low, high = self.task.healthy_z_range
            terminated |= not (low <= self.data.qpos[2] <= high)
        return self.observation(), rew, terminated, False, {"is_success": rew > 0}

    def reset_model(self) -> np.ndarray:
        """Start pose plus noise, a goal drawn from the set."""
        noise = self.task.qpos_noise
        qpos = self.init_qpos + self.np_random.uniform(-noise, noise, self.model.nq)
        qvel = self.init_qvel + self.task.qvel_noise * self.np_random.standard_normal(self.model.nv)
        self.set_state(qpos, qvel)
        self.goal[:] = self.goals[self.np_random.integers(len(self.goals))]
        return self.observation()


def gymnasium_vector(vector_env: gym.vector.SyncVectorEnv, actor: GaussianActor, steps: int) -> float:
    """(c): env-steps/s of Gymnasium's SyncVectorEnv with the policy batched over its envs."""
    generator = torch.Generator().manual_seed(0)
    start = time.perf_counter()
    obs, _ = vector_env.reset(seed=0)
    with torch_threads(1):
        for _ in range(steps):
            actions, _ = actor.act(torch.from_numpy(obs.astype(np.float32)), generator=generator)
            obs, *_ = vector_env.step(actions.numpy())
    return steps * vector_env.num_envs / (time.perf_counter() - start)


def gym_loop(envs: list[SingleEnv], actor: GaussianActor, goals: np.ndarray, steps: int,
             rng: np.random.Generator) -> float:
    """(c0): env-steps/s of a lean Python loop over single envs, the policy batched over them."""
    generator = torch.Generator().manual_seed(0)
    start = time.perf_counter()
    obs = np.stack([env.reset(goals[rng.integers(len(goals))]) for env in envs])
    with torch_threads(1):
        for _ in range(steps):
            actions, _ = actor.act(torch.from_numpy(obs), generator=generator)
            actions = actions.numpy()
            for i, env in enumerate(envs):
                ob, _, terminated, truncated = env.step(actions[i])
                obs[i] = env.reset(goals[rng.integers(len(goals))]) if terminated or truncated else ob
    return steps * len(envs) / (time.perf_counter() - start)


def bench_env(name: str, num_envs: int, num_envs_gym: int, nthread: int, rounds: int,
              steps: int) -> dict[str, float]:
    """Interleaved rounds of (a), (a1), (b), (c), (c0) for one env; prints and returns the medians."""
    task = make_task(name)
    env = BatchedEnv(task, num_envs, nthread=nthread, seed=0)
    sharded = ShardedEnv(task, num_envs, nthread=nthread, seed=0)
    actor = GaussianActor(task.obs_dim, task.act_dim)
    rng = np.random.default_rng(0)
    goals = task.sample_feasible(300, rng)
    num_single = min(num_envs, num_envs_gym)
    singles = [SingleEnv(task, env.model, rng) for _ in range(num_single)]
    assert mujoco.mj_stateSize(env.model, FULL_STATE) == env.nstate
    with tempfile.TemporaryDirectory() as tmp:
        xml_path = os.path.join(tmp, f"{name}.xml")
        with open(xml_path, "w") as f:
            f.write(task.xml)
        vector_env = gym.vector.SyncVectorEnv(
            [lambda: gym.wrappers.TimeLimit(GymGoalEnv(task, xml_path, goals), task.horizon)] * num_single,
            autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    # Warm-up: thread pool, torch kernels, caches.
    raw_rollout(env, 3), our_env(env, actor, goals, 3, 0), gym_loop(singles, actor, goals, 3, rng)
    gymnasium_vector(vector_env, actor, 3)
    raw_rollout_split(sharded.shards, 3), our_env(sharded, actor, goals, 3, 0)
    results: dict[str, list[float]] = {"a": [], "a1": [], "a2": [], "b": [], "b2": [], "c": [],
                                        "c0": []}
    gym_steps = max(steps // 2, 5)
    for r in range(rounds):
        results["a"].append(raw_rollout(env, steps))
        results["a1"].append(raw_rollout_one_call(env, steps))
        results["a2"].append(raw_rollout_split(sharded.shards, steps))
        results["b"].append(our_env(env, actor, goals, steps, seed=r))
        results["b2"].append(our_env(sharded, actor, goals, steps, seed=r))
        results["c"].append(gymnasium_vector(vector_env, actor, gym_steps))
        results["c0"].append(gym_loop(singles, actor, goals, gym_steps, rng))
    median = {key: float(np.median(values)) for key, values in results.items()}
    ratio_ba = float(np.median(np.divide(results["b"], results["a"])))
    ratio_ba1 = float(np.median(np.divide(results["b"], results["a1"])))
    ratio_bc = float(np.median(np.divide(results["b"], results["c"])))
    ratio_bc0 = float(np.median(np.divide(results["b"], results["c0"])))
    target_ba, target_bc = TARGETS["point_mass" if name.startswith("point_mass") else "ant"]
    verdict_ba = "ok" if ratio_ba >= target_ba else "MISSED"
    verdict_bc = "ok" if ratio_bc >= target_bc else "MISSED"
    load = os.getloadavg()[0]
    print(f"{name}: B={num_envs} (c: {num_single} envs) nthread={nthread} frame_skip={task.frame_skip} "
          f"rounds={rounds} steps/round={steps} load(1 min)={load:.1f} on {os.cpu_count()} cores")
    print(f"  (a)  raw rollout, zero actions, call per step : {median['a']:10.0f} env-steps/s")
    print(f"  (a1) raw rollout, zero actions, one call      : {median['a1']:10.0f} env-steps/s")
    print(f"  (a2) raw rollout, {len(sharded.shards)} shards in threads        : {median['a2']:10.0f} env-steps/s "
          f"(a2)/(a) {float(np.median(np.divide(results['a2'], results['a']))):.2f}")
    print(f"  (b)  BatchedEnv + policy (collect)            : {median['b']:10.0f} env-steps/s")
    print(f"  (b2) ShardedEnv + policy (the sim node's)     : {median['b2']:10.0f} env-steps/s "
          f"(b2)/(a) {float(np.median(np.divide(results['b2'], results['a']))):.2f}, "
          f"(b2)/(a2) {float(np.median(np.divide(results['b2'], results['a2']))):.2f}")
    print(f"  (c)  Gymnasium MujocoEnv in SyncVectorEnv     : {median['c']:10.0f} env-steps/s")
    print(f"  (c0) lean hand-written single-env loop        : {median['c0']:10.0f} env-steps/s")
    print(f"  (b)/(a)  = {ratio_ba:5.2f}  (target >= {target_ba})  {verdict_ba}")
    print(f"  (b)/(a1) = {ratio_ba1:5.2f}   (ratios are medians of per-round ratios; of the medians: "
          f"(b)/(a) {median['b'] / median['a']:.2f}, (b)/(c) {median['b'] / median['c']:.2f})")
    print(f"  (b)/(c)  = {ratio_bc:5.2f}  (target >= {target_bc})  {verdict_bc}")
    print(f"  (b)/(c0) = {ratio_bc0:5.2f}")
    env.close()
    sharded.close()
    vector_env.close()
    return {**median, "b/a": ratio_ba, "b/a1": ratio_ba1, "b/c": ratio_bc, "b/c0": ratio_bc0}


def main() -> None:
    """Run the benchmark for the chosen envs."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["point_mass_multipath", "free_ant", "maze_ant"])
    parser.add_argument("--num-envs-point-mass", type=int, default=1024)
    parser.add_argument("--num-envs-ant", type=int, default=256)
    parser.add_argument("--num-envs-gym", type=int, default=64)
    parser.add_argument("--nthread", type=int, default=available_cores())
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--steps", type=int, default=40)
    args = parser.parse_args()
    for name in args.envs:
        num_envs = args.num_envs_point_mass if name.startswith("point_mass") else args.num_envs_ant
        bench_env(name, num_envs, args.num_envs_gym, args.nthread, args.rounds, args.steps)


if __name__ == "__main__":
    main()
