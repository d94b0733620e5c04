"""Does a run's policy reach more of the maze when its episodes may last longer than the horizon?

Rebuilds the policy logged for an iteration (default: the last) and measures its coverage on the env's
grid with episodes of each horizon given, sampling its actions and with its mean action. With the mean
action a longer episode can only add successes (the start and the physics are deterministic), so if the
coverage does not grow with the horizon, the horizon is not what limits the policy: the goals it misses
it does not reach at all.

    .venv/bin/python bench/horizon_probe.py RUN [--horizons 400 800 1200] [--iteration N] [--rollouts 3]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from goid_curriculum.runs.evaluation import grid_success, logged_policy_of, run_policies


def coverage_by_horizon(run: Path, horizons: list[int], rollouts: int = 3, iteration: int | None = None,
                        seed: int = 0) -> tuple[int, list[dict]]:
    """(policy version, one row per horizon and action mode: horizon, deterministic, coverage)."""
    policies, env = run_policies(run, None)
    _, version = logged_policy_of(run, policies, iteration)
    rows = []
    for horizon in horizons:
        for deterministic in (False, True):
            _, success = grid_success(env, policies[version], rollouts, seed, horizon=horizon,
                                      deterministic=deterministic)
            rows.append({"horizon": horizon, "deterministic": deterministic, "coverage": float(success.mean())})
    return version, rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path)
    parser.add_argument("--horizons", nargs="+", type=int, default=[400, 800, 1200])
    parser.add_argument("--iteration", type=int, default=None, help="outer iteration (default: the last logged)")
    parser.add_argument("--rollouts", type=int, default=3)
    args = parser.parse_args()
    if min(args.horizons) < 1:
        parser.error(f"--horizons must be >= 1, got {min(args.horizons)}")
    version, rows = coverage_by_horizon(args.run, args.horizons, args.rollouts, args.iteration)
    print(f"{args.run}: policy version {version}, {args.rollouts} rollouts per grid goal")
    for row in rows:
        mode = "mean action" if row["deterministic"] else "sampled"
        print(f"  horizon {row['horizon']:5d}, {mode:11s}: coverage {row['coverage']:.3f}")


if __name__ == "__main__":
    main()
