"""Seconds per TRPO update against seconds to simulate its samples, in the same run.

For each env: collect one batch of the env's samples per update (20k point mass, 100k ant) with a
fresh policy on the sim's default batch (samples_per_update / horizon copies), then time
`trpo_update` on it (median of --repeats, each on a fresh copy of the networks), also without the
value fit, and with the settings before they were tuned for speed (Fisher-vector products on every
sample, value fit in 256-sample minibatches at lr 1e-3), to show where the time goes. Also timed: one
full-batch forward pass of the actor without a graph, the pass the policy step saves by taking pi_old
from its gradient's own forward pass.

    .venv/bin/python bench/trpo_update.py [--envs point_mass_multipath free_ant] [--repeats 3]
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import time

import numpy as np
import torch

from goid_curriculum.common.policy import GaussianActor
from goid_curriculum.common.tasks import make_task
from learner_node.critic import ValueFunction
from learner_node.trpo import TRPOConfig, make_critic_optimizer, trpo_update
from sim_node.batched_env import BatchedEnv
from sim_node.runner import collect


def time_updates(actor: GaussianActor, critic: ValueFunction, batch, config: TRPOConfig, repeats: int
                 ) -> tuple[float, dict[str, float]]:
    """Median seconds of `repeats` updates, each from the same starting networks; the last stats."""
    seconds, stats = [], {}
    for repeat in range(repeats):
        a, c = copy.deepcopy(actor), copy.deepcopy(critic)
        optimizer = make_critic_optimizer(c, config)
        start = time.perf_counter()
        stats = trpo_update(a, c, optimizer, batch, config, torch.Generator().manual_seed(repeat))
        seconds.append(time.perf_counter() - start)
    return statistics.median(seconds), stats


def forward_seconds(actor: GaussianActor, obs: torch.Tensor, repeats: int) -> float:
    """Median seconds of one no-grad forward pass of the actor's distribution over the whole batch."""
    seconds = []
    for _ in range(repeats):
        start = time.perf_counter()
        with torch.no_grad():
            actor.distribution(obs)
        seconds.append(time.perf_counter() - start)
    return statistics.median(seconds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["point_mass_multipath", "free_ant"])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--torch-threads", type=int, default=0, help="0: torch's default")
    args = parser.parse_args()
    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    print(f"cores {len(os.sched_getaffinity(0))}, torch threads {torch.get_num_threads()}, "
          f"load {os.getloadavg()[0]:.2f}")
    for name in args.envs:
        task = make_task(name)
        num_envs = task.default_num_envs()
        env = BatchedEnv(task, num_envs, seed=0)
        torch.manual_seed(0)
        actor, critic = GaussianActor(task.obs_dim, task.act_dim), ValueFunction(task.obs_dim)
        goals = task.sample_feasible(300, np.random.default_rng(0))
        start = time.perf_counter()
        batch, _ = collect(env, actor, goals, task.samples_per_update, seed=0)
        sim_seconds = time.perf_counter() - start
        env.close()
        samples = batch.num_steps * batch.num_envs
        full, stats = time_updates(actor, critic, batch, TRPOConfig(), args.repeats)
        no_value, _ = time_updates(actor, critic, batch, TRPOConfig(value_epochs=0), args.repeats)
        untuned = TRPOConfig(fisher_subsample=1, value_minibatch=256, value_lr=1e-3)
        untuned_seconds, _ = time_updates(actor, critic, batch, untuned, args.repeats)
        print(f"{name}: {samples} samples ({num_envs} envs x {batch.num_steps} steps)")
        print(f"  simulate          {sim_seconds:7.2f} s  ({samples / sim_seconds:,.0f} samples/s, "
              f"{env.nthread} MuJoCo threads)")
        print(f"  TRPO update       {full:7.2f} s  (median of {args.repeats}; update / simulate = "
              f"{full / sim_seconds:.2f}; line search ok {stats['train/line_search_success']:.0f}, "
              f"kl {stats['train/kl']:.4f})")
        print(f"    policy step only (no value fit)   {no_value:7.2f} s")
        print(f"    value fit ({TRPOConfig().value_epochs} epochs x {TRPOConfig().value_minibatch})  "
              f"{full - no_value:7.2f} s")
        forward = forward_seconds(actor, torch.from_numpy(batch.observations), args.repeats)
        print(f"    one forward pass, no graph        {forward:7.3f} s  (saved per step: "
              f"{100 * forward / (no_value + forward):.0f} % of a policy step that made it)")
        config = TRPOConfig()
        print(f"    (Fisher on every {config.fisher_subsample}th sample; untuned: every sample, value "
              f"minibatch 256 -> {untuned_seconds:.2f} s, {untuned_seconds / full:.1f}x)")


if __name__ == "__main__":
    main()
