"""Simulation throughput per env, same model and thread count, all in one run (issue 5, "Measure").

(a)  raw batched `mujoco.rollout` with zero actions, one call per control step (frame skip physics
     steps), the states carried from call to call: the physics floor of closed-loop stepping;
(a1) the same physics as one long rollout call (no per-step return to Python), for reference;
(b)  our BatchedEnv with the policy acting: `sim_node.runner.collect` (policy forward, sampling,
     log-probs, rewards, terminations, auto-resets, experience arrays);
(c)  a Gymnasium-style loop of single environments: one MjData per env, the same policy evaluated on
     the stacked observations (as with a SyncVectorEnv), then per env in Python: set ctrl,
     `mj_step(nstep=frame_skip)` as Gymnasium's MujocoEnv.do_simulation does, observation, reward,
     termination, reset when done.

Rounds interleave (a), (a1), (b), (c) so that load from other processes hits all of them alike; we
print each one's median env-steps/s and the medians of the per-round ratios.

    .venv/bin/python bench/sim_throughput.py [--envs point_mass_multipath free_ant maze_ant]
        [--num-envs-point-mass 1024] [--num-envs-ant 256] [--nthread N] [--rounds 7] [--steps 40]
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np
import torch

from learner_node.policy import GaussianActor
from sim_node.batched_env import FULL_STATE, BatchedEnv, default_nthread
from sim_node.runner import collect, torch_threads
from sim_node.tasks import Task, make_task, reward

TARGETS = {"point_mass_multipath": (0.5, 4.0), "free_ant": (0.8, 2.0), "maze_ant": (0.8, 2.0)}


def raw_rollout(env: BatchedEnv, steps: int) -> float:
    """(a): env-steps/s of zero-action rollout calls, one per control step."""
    state = np.tile(env.initial_state, (env.num_envs, 1))
    control = np.zeros_like(env.control)
    trajectory = np.zeros_like(env.trajectory)
    start = time.perf_counter()
    for _ in range(steps):
        env.pool.rollout(env.batch_models, env.thread_data, state, control, skip_checks=True,
                         nstep=env.task.frame_skip, state=trajectory, sensordata=env.sensordata)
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


def our_env(env: BatchedEnv, actor: GaussianActor, goals: np.ndarray, steps: int, seed: int) -> float:
    """(b): env-steps/s of `collect` with the policy acting."""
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
        """Gymnasium-style reset: qpos0 + noise, zero time; returns the observation."""
        mujoco.mj_resetData(self.model, self.data)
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


def gym_loop(envs: list[SingleEnv], actor: GaussianActor, goals: np.ndarray, steps: int,
             rng: np.random.Generator) -> float:
    """(c): env-steps/s of a Python loop over single envs, the policy batched over them."""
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


def bench_env(name: str, num_envs: int, nthread: int, rounds: int, steps: int) -> dict[str, float]:
    """Interleaved rounds of (a), (a1), (b), (c) for one env; prints and returns the medians."""
    task = make_task(name)
    env = BatchedEnv(task, num_envs, nthread=nthread, seed=0)
    actor = GaussianActor(task.obs_dim, task.act_dim)
    rng = np.random.default_rng(0)
    goals = task.sample_feasible(300, rng)
    singles = [SingleEnv(task, env.model, rng) for _ in range(num_envs)]
    assert mujoco.mj_stateSize(env.model, FULL_STATE) == env.nstate
    # Warm-up: thread pool, torch kernels, caches.
    raw_rollout(env, 3), our_env(env, actor, goals, 3, 0), gym_loop(singles[:8], actor, goals, 3, rng)
    results: dict[str, list[float]] = {"a": [], "a1": [], "b": [], "c": []}
    for r in range(rounds):
        results["a"].append(raw_rollout(env, steps))
        results["a1"].append(raw_rollout_one_call(env, steps))
        results["b"].append(our_env(env, actor, goals, steps, seed=r))
        results["c"].append(gym_loop(singles, actor, goals, max(steps // 4, 5), rng))
    median = {key: float(np.median(values)) for key, values in results.items()}
    ratio_ba = float(np.median(np.divide(results["b"], results["a"])))
    ratio_ba1 = float(np.median(np.divide(results["b"], results["a1"])))
    ratio_bc = float(np.median(np.divide(results["b"], results["c"])))
    target_ba, target_bc = TARGETS[name]
    verdict_ba = "ok" if ratio_ba >= target_ba else "MISSED"
    verdict_bc = "ok" if ratio_bc >= target_bc else "MISSED"
    print(f"{name}: B={num_envs} nthread={nthread} frame_skip={task.frame_skip} rounds={rounds} "
          f"steps/round={steps}")
    print(f"  (a)  raw rollout, zero actions, call per step : {median['a']:10.0f} env-steps/s")
    print(f"  (a1) raw rollout, zero actions, one call      : {median['a1']:10.0f} env-steps/s")
    print(f"  (b)  BatchedEnv + policy (collect)            : {median['b']:10.0f} env-steps/s")
    print(f"  (c)  Gymnasium-style single-env loop          : {median['c']:10.0f} env-steps/s")
    print(f"  (b)/(a)  = {ratio_ba:5.2f}  (target >= {target_ba})  {verdict_ba}")
    print(f"  (b)/(a1) = {ratio_ba1:5.2f}")
    print(f"  (b)/(c)  = {ratio_bc:5.2f}  (target >= {target_bc})  {verdict_bc}")
    env.close()
    return {**median, "b/a": ratio_ba, "b/a1": ratio_ba1, "b/c": ratio_bc}


def main() -> None:
    """Run the benchmark for the chosen envs."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["point_mass_multipath", "free_ant", "maze_ant"])
    parser.add_argument("--num-envs-point-mass", type=int, default=1024)
    parser.add_argument("--num-envs-ant", type=int, default=256)
    parser.add_argument("--nthread", type=int, default=default_nthread())
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--steps", type=int, default=40)
    args = parser.parse_args()
    for name in args.envs:
        num_envs = args.num_envs_point_mass if name.startswith("point_mass") else args.num_envs_ant
        bench_env(name, num_envs, args.nthread, args.rounds, args.steps)


if __name__ == "__main__":
    main()
