"""TRPO (learner_node.trpo) on a standard gymnasium MuJoCo task: return against samples.

Checks the learner on a task with published TRPO curves (e.g. Schulman et al. 2015; SB3 / rl-zoo:
InvertedPendulum reaches 1000 within ~100k samples, Hopper ~1500-2500 after 1M).

    .venv/bin/python bench/learning_curve.py                       # InvertedPendulum-v5, ~60k samples
    .venv/bin/python bench/learning_curve.py --env Hopper-v5 --long # 1M samples
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch

from goid_curriculum.common.experience import ExperienceBatch
from goid_curriculum.common.policy import GaussianActor
from learner_node.critic import ValueFunction
from learner_node.trpo import TRPOConfig, make_critic_optimizer, trpo_update


class GymCollector:
    """num_envs gymnasium envs stepped in lockstep into the time-major ExperienceBatch layout."""

    def __init__(self, env_id: str, num_envs: int, seed: int):
        self.envs = [gym.make(env_id) for _ in range(num_envs)]
        first_obs = [env.reset(seed=seed + i)[0] for i, env in enumerate(self.envs)]
        self.obs = np.stack(first_obs).astype(np.float32)
        self.episode_return = np.zeros(num_envs)
        self.finished_returns: list[float] = []
        space = self.envs[0].action_space
        self.low, self.high = space.low, space.high

    def collect(self, actor: GaussianActor, num_steps: int, generator: torch.Generator) -> ExperienceBatch:
        num_envs, obs_dim = self.obs.shape
        act_dim = actor.act_dim
        rows = num_steps * num_envs
        observations = np.zeros((rows, obs_dim), np.float32)
        actions = np.zeros((rows, act_dim), np.float32)
        log_probs = np.zeros(rows, np.float32)
        rewards = np.zeros(rows, np.float32)
        terminated = np.zeros(rows, np.uint8)
        truncated = np.zeros(rows, np.uint8)
        bootstrap_rows: list[int] = []
        bootstrap_obs: list[np.ndarray] = []
        for t in range(num_steps):
            action, log_prob = actor.act(torch.from_numpy(self.obs), generator=generator)
            action = action.numpy()
            rows_t = slice(t * num_envs, (t + 1) * num_envs)
            observations[rows_t], actions[rows_t], log_probs[rows_t] = self.obs, action, log_prob.numpy()
            for b, env in enumerate(self.envs):
                # The env sees the clipped action; the batch keeps the sampled one (its log-prob).
                next_obs, reward, term, trunc, _ = env.step(np.clip(action[b], self.low, self.high))
                row = t * num_envs + b
                rewards[row], terminated[row], truncated[row] = reward, term, trunc and not term
                self.episode_return[b] += reward
                if term or trunc:
                    self.finished_returns.append(self.episode_return[b])
                    self.episode_return[b] = 0.0
                    if not term:
                        bootstrap_rows.append(row)
                        bootstrap_obs.append(next_obs)
                    next_obs, _ = env.reset()
                elif t == num_steps - 1:
                    bootstrap_rows.append(row)
                    bootstrap_obs.append(next_obs)
                self.obs[b] = next_obs
        return ExperienceBatch(
            num_steps=num_steps, num_envs=num_envs, obs_dim=obs_dim, act_dim=act_dim, goal_dim=0,
            observations=observations, actions=actions, log_probs=log_probs, rewards=rewards,
            terminated=terminated, truncated=truncated, achieved_goals=np.zeros((rows, 0), np.float32),
            bootstrap_rows=np.asarray(bootstrap_rows, np.int64),
            bootstrap_observations=np.asarray(bootstrap_obs, np.float32).reshape(-1, obs_dim),
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="InvertedPendulum-v5")
    parser.add_argument("--samples", type=int, default=60_000, help="total environment steps")
    parser.add_argument("--long", action="store_true", help="1M samples (published-curve budget)")
    parser.add_argument("--samples-per-update", type=int, default=2048)
    parser.add_argument("--num-envs", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--gamma", type=float, default=0.99, help="rl-zoo's TRPO MuJoCo setting")
    parser.add_argument("--lam", type=float, default=0.95)
    args = parser.parse_args()
    total = 1_000_000 if args.long else args.samples

    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    generator = torch.Generator().manual_seed(args.seed)
    collector = GymCollector(args.env, args.num_envs, args.seed)
    space = collector.envs[0].action_space
    actor = GaussianActor(collector.obs.shape[1], space.shape[0])
    critic = ValueFunction(collector.obs.shape[1])
    config = TRPOConfig(gamma=args.gamma, lam=args.lam, value_epochs=10, value_minibatch=128)
    optimizer = make_critic_optimizer(critic, config)
    steps_per_env = max(1, args.samples_per_update // args.num_envs)

    print(f"env {args.env}  samples/update {steps_per_env * args.num_envs}  gamma {args.gamma} "
          f"lam {args.lam}  max_kl {config.max_kl}")
    print(f"{'samples':>9} {'return':>9} {'episodes':>8} {'kl':>7} {'ev':>6} {'ls':>3} "
          f"{'sim s':>6} {'upd s':>6}")
    samples, start = 0, time.perf_counter()
    curve = []
    while samples < total:
        t0 = time.perf_counter()
        collector.finished_returns.clear()
        batch = collector.collect(actor, steps_per_env, generator)
        t1 = time.perf_counter()
        stats = trpo_update(actor, critic, optimizer, batch, config, generator)
        t2 = time.perf_counter()
        samples += steps_per_env * args.num_envs
        finished = collector.finished_returns
        mean_return = float(np.mean(finished)) if finished else float("nan")
        curve.append((samples, mean_return))
        print(f"{samples:9d} {mean_return:9.1f} {len(collector.finished_returns):8d} "
              f"{stats['train/kl']:7.4f} {stats['train/explained_variance']:6.2f} "
              f"{int(stats['train/line_search_success']):3d} {t1 - t0:6.2f} {t2 - t1:6.2f}")
    last = [r for _, r in curve[-max(1, len(curve) // 10):] if np.isfinite(r)]
    print(f"final return (mean of last 10% of updates): {np.mean(last):.1f} after {samples} samples, "
          f"{time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
