"""`goid train` against its field's peers on the same MuJoCo task and machine: samples/s, as ratios.

Per env (default the anchor's point mass), rounds interleave, every one with the same model, the same
number of copies (the sim node's default, samples_per_update / horizon) and the same machine:

(a) raw: zero-action stepping of our ShardedEnv, the sim node's shards and threads ((a2) of
    bench/throughput.py): the physics floor;
(g) a Gymnasium vector loop: `gymnasium.vector.SyncVectorEnv` of the copies of `MujocoGoalEnv`, a
    `gymnasium.Env` over the same MJCF model (same frame skip, reset noise, wall undo, health check,
    success radius and horizon; observation = agent state + goal), stepped with random actions;
(s) sb3-contrib's TRPO learning the same env, as its users run it: stable-baselines3's DummyVecEnv of
    the copies, n_steps = the horizon (so one update is the paper's samples_per_update), the learner's
    (32, 32) hidden sizes for actor and critic, every other setting sb3-contrib's default;
(c) `goid train` (curriculum, sim, learner and recorder on loopback DDS) for a few iterations without
    coverage measurement, samples/s over its training window (bench/throughput.py's (c)).

(g) and (s) run in their own venv, bags/peer_venv, made on first use from bench/requirements-peers.txt
(the project's requirements plus sb3-contrib; torch stays torch==2.13.0); that venv imports the task
definitions from this checkout. Figures are medians over rounds; the ratios (c)/(s) (learning systems)
and (a)/(g) (stepping alone) are per round, then the median. The machine should be quiet: the load
average is printed with each env.

    .venv/bin/python bench/peers.py [--envs point_mass_multipath free_ant] [--rounds 2] [--updates 3]
        [--iterations 2] [--json results/peers.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PEER_VENV = ROOT / "bags" / "peer_venv"
PEER_REQUIREMENTS = ROOT / "bench" / "requirements-peers.txt"


def make_goal_env_class():
    """The peers' env: one copy of a task as a `gymnasium.Env` (imported here so the file loads without gymnasium)."""
    import gymnasium
    import mujoco
    import numpy as np

    from goid_curriculum.common.tasks import make_task, maze_free_mask, reward
    from sim_node.batched_env import reset_to_start

    class MujocoGoalEnv(gymnasium.Env):
        """A task's MuJoCo model stepped as `BatchedEnv` steps one copy; goals uniform over the feasible ones."""

        def __init__(self, env_name: str):
            self.task = task = make_task(env_name)
            self.model = mujoco.MjModel.from_xml_string(task.xml)
            self.data = mujoco.MjData(self.model)
            low, high = self.model.actuator_ctrlrange.T.astype(np.float32)
            self.action_space = gymnasium.spaces.Box(low, high, dtype=np.float32)
            self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (task.obs_dim,), dtype=np.float32)
            free = self.model.jnt_type == mujoco.mjtJoint.mjJNT_FREE
            self.quat_adr = [int(adr) + 3 for adr in self.model.jnt_qposadr[free]]
            self.goal = np.zeros(task.goal_dim)
            self.steps = 0

        def observation(self) -> np.ndarray:
            obs = np.empty((1, self.task.obs_dim), dtype=np.float32)
            self.task.agent_state(self.data.qpos[None], self.data.qvel[None], obs[:, : self.task.state_dim])
            obs[0, self.task.state_dim:] = self.goal
            return obs[0]

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            task, data = self.task, self.data
            reset_to_start(self.model, data)
            data.qpos[:] += self.np_random.uniform(-task.qpos_noise, task.qpos_noise, size=self.model.nq)
            for adr in self.quat_adr:
                data.qpos[adr:adr + 4] /= np.linalg.norm(data.qpos[adr:adr + 4])
            data.qvel[:] += task.qvel_noise * self.np_random.standard_normal(self.model.nv)
            self.goal = task.sample_feasible(1, self.np_random)[0]
            self.steps = 0
            return self.observation(), {}

        def step(self, action):
            task, data = self.task, self.data
            data.ctrl[:] = np.clip(action, self.action_space.low, self.action_space.high)
            before = data.qpos[:2].copy()
            for _ in range(task.frame_skip):
                mujoco.mj_step(self.model, data)
            if task.undo_wall_steps and not maze_free_mask(task.maze, task.cell_size, data.qpos[None, :2])[0]:
                data.qpos[:2] = before  # rllab-curriculum's MANUAL_COLLISION, as BatchedEnv.step
            if task.feasible_low is not None:
                np.clip(data.qpos, task.feasible_low, task.feasible_high, out=data.qpos)
                np.clip(data.qvel, -task.velocity_limit, task.velocity_limit, out=data.qvel)
            self.steps += 1
            achieved = data.qpos[None, : task.goal_dim]
            gained = float(reward(achieved, self.goal[None], task.success_radius)[0])
            terminated = gained > 0 or not np.isfinite(data.qpos).all()
            if task.healthy_z_range is not None:
                terminated |= not task.healthy_z_range[0] <= data.qpos[2] <= task.healthy_z_range[1]
            truncated = self.steps >= task.horizon and not terminated
            return self.observation(), gained, bool(terminated), bool(truncated), {}

    return MujocoGoalEnv


def copies(env_name: str) -> int:
    """The sim node's default number of copies: one update's samples over the horizon."""
    from goid_curriculum.common.tasks import make_task

    return make_task(env_name).default_num_envs()


def gym_loop_rate(env_name: str, num_envs: int, seconds: float) -> float:
    """(g): samples/s of a SyncVectorEnv with random actions, about `seconds` of stepping (median of runs)."""
    import gymnasium

    goal_env = make_goal_env_class()
    vector = gymnasium.vector.SyncVectorEnv([lambda: goal_env(env_name) for _ in range(num_envs)])
    vector.reset(seed=0)
    vector.action_space.seed(0)
    steps, rates, start = 200, [], time.perf_counter()
    while time.perf_counter() - start < seconds or len(rates) < 3:
        actions = [vector.action_space.sample() for _ in range(steps)]
        began = time.perf_counter()
        for action in actions:
            vector.step(action)
        rates.append(steps * num_envs / (time.perf_counter() - began))
    vector.close()
    return statistics.median(rates)


def sb3_trpo_rate(env_name: str, num_envs: int, updates: int) -> dict:
    """(s): sb3-contrib's TRPO on DummyVecEnv copies: samples/s over `updates` updates after one warm-up update."""
    from sb3_contrib import TRPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from goid_curriculum.common.tasks import make_task

    goal_env = make_goal_env_class()
    horizon = make_task(env_name).horizon
    vector = DummyVecEnv([lambda: goal_env(env_name) for _ in range(num_envs)])
    model = TRPO("MlpPolicy", vector, n_steps=horizon, seed=0, device="cpu", verbose=0,
                 policy_kwargs={"net_arch": {"pi": [32, 32], "vf": [32, 32]}})
    model.learn(total_timesteps=num_envs * horizon)  # warm-up: torch's first calls, allocations
    began = time.perf_counter()
    model.learn(total_timesteps=updates * num_envs * horizon, reset_num_timesteps=False)
    seconds = time.perf_counter() - began
    return {"samples_per_s": updates * num_envs * horizon / seconds, "seconds": seconds,
            "samples": updates * num_envs * horizon}


def peer_side(args: argparse.Namespace) -> None:
    """In the peer venv: one figure as a JSON line on stdout."""
    sys.path.insert(0, str(ROOT))
    if args.peer == "gym":
        print(json.dumps({"samples_per_s": gym_loop_rate(args.envs[0], args.num_envs, args.seconds)}))
    else:
        print(json.dumps(sb3_trpo_rate(args.envs[0], args.num_envs, args.updates)))


def ensure_peer_venv() -> Path:
    """bags/peer_venv's python, made from bench/requirements-peers.txt if it is not there."""
    python = PEER_VENV / "bin" / "python"
    stamp = PEER_VENV / ".installed"
    if not stamp.is_file():
        print(f"making {PEER_VENV} from {PEER_REQUIREMENTS.relative_to(ROOT)} (once; about a minute)", flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(PEER_VENV)], check=True)
        subprocess.run([str(python), "-m", "pip", "install", "-q", "-r", str(PEER_REQUIREMENTS)], check=True)
        stamp.touch()
    return python


def run_peer(python: Path, kind: str, env_name: str, num_envs: int, args: argparse.Namespace) -> dict:
    """(g) or (s) in the peer venv, one process each."""
    command = [str(python), str(Path(__file__).resolve()), "--peer", kind, "--envs", env_name,
               "--num-envs", str(num_envs), "--updates", str(args.updates), "--seconds", str(args.seconds)]
    result = subprocess.run(command, capture_output=True, text=True, timeout=3600,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    if result.returncode:
        raise RuntimeError(f"the peer's {kind} run exited {result.returncode}: {result.stderr.strip()[-2000:]}")
    return json.loads(result.stdout.strip().splitlines()[-1])


def bench_env(env_name: str, python: Path, args: argparse.Namespace, work: Path, domain: int) -> dict:
    """Interleaved rounds of (a), (g), (s), (c) for one env; prints and returns the medians and ratios."""
    from throughput import raw_rate, run_goid_train

    from goid_curriculum.common.cores import available_cores
    from goid_curriculum.common.tasks import make_task
    from sim_node.batched_env import ShardedEnv

    task, num_envs = make_task(env_name), copies(env_name)
    sharded = ShardedEnv(task, num_envs, nthread=available_cores(), seed=0)
    raw_rate(sharded, 0.5)  # warm-up
    updates_per_iteration = max(1, args.updates // args.iterations)
    rows = []
    for r in range(args.rounds):
        raw = raw_rate(sharded, args.seconds)
        gym = run_peer(python, "gym", env_name, num_envs, args)["samples_per_s"]
        sb3 = run_peer(python, "sb3", env_name, num_envs, args)
        name = f"{env_name}_r{r}"
        run = run_goid_train(env_name, args.iterations, updates_per_iteration, num_envs, 0, domain + r,
                             work / name, work / f"{name}.log", args.value_baseline)
        rows.append({"raw": raw, "gym_loop": gym, "sb3_trpo": sb3["samples_per_s"], "goid_train": run.samples_per_s,
                     "goid_over_sb3": run.samples_per_s / sb3["samples_per_s"], "raw_over_gym": raw / gym,
                     "goid_over_raw": run.samples_per_s / raw, "sb3_over_gym": sb3["samples_per_s"] / gym})
        print(f"  round {r}: raw {raw:,.0f}, Gymnasium loop {gym:,.0f}, sb3-contrib TRPO {sb3['samples_per_s']:,.0f}, "
              f"goid train {run.samples_per_s:,.0f} samples/s", flush=True)
    sharded.close()
    result = {"env": env_name, "num_envs": num_envs, "rounds": rows,
              "load_average": os.getloadavg()[0],
              **{key: statistics.median(row[key] for row in rows) for key in rows[0]}}
    print(f"{env_name} ({num_envs} copies, load {result['load_average']:.1f}): goid train / sb3-contrib TRPO "
          f"{result['goid_over_sb3']:.2f}x, raw ShardedEnv / Gymnasium loop {result['raw_over_gym']:.2f}x; "
          f"goid train at {result['goid_over_raw']:.2f} of its raw stepping, sb3 at "
          f"{result['sb3_over_gym']:.2f} of its loop", flush=True)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", nargs="+", default=["point_mass_multipath"])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--updates", type=int, default=4, help="learning updates timed per system and round")
    parser.add_argument("--iterations", type=int, default=2, help="goid train's outer iterations (the updates split)")
    parser.add_argument("--seconds", type=float, default=2.0, help="stepping time per raw / loop figure")
    parser.add_argument("--value-baseline", default="mlp", help="goid train's critic")
    parser.add_argument("--num-envs", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--peer", choices=["gym", "sb3"], help=argparse.SUPPRESS)
    parser.add_argument("--domain", type=int, default=205)
    parser.add_argument("--json", type=Path, default=None, help="write the figures here too")
    args = parser.parse_args()
    if args.peer:
        peer_side(args)
        return
    sys.path.insert(0, str(ROOT / "bench"))
    python = ensure_peer_venv()
    results = []
    with tempfile.TemporaryDirectory(prefix="goid_peers_") as work:
        for index, env_name in enumerate(args.envs):
            results.append(bench_env(env_name, python, args, Path(work), args.domain + 10 * index))
    if args.json:
        args.json.write_text(json.dumps({"machine_cores": os.cpu_count(), "envs": results}, indent=1) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
