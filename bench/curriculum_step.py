"""Time of one curriculum iteration, perturbation vs GoalGAN, next to one iteration's simulation time.

One curriculum iteration = the episode reports of the iteration (`add_reports`, which matches every
episode to a served goal) + `request_goals` (estimate success, label, update the buffers / train the
GAN, sample 300 goals). The synthetic agent's success falls off with distance from the start and its
reach grows every iteration, so the buffers keep changing as in training.

Simulation time of one iteration: K = 5 updates x 20,000 point-mass control steps at the raw batched
`mujoco.rollout` rate of sim_node's BatchedEnv (zero actions, no policy: the physics floor, so the
ratio is an upper bound on the curriculum's share). Without sim_node it falls back to a tiny
point-mass model stepped with mujoco directly.

    .venv/bin/python bench/curriculum_step.py [--iterations 30] [--episodes 1000] [--num-envs 1024]
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np
import torch

from goid_curriculum.curriculum import Curriculum, CurriculumConfig, GoalSpace

UPDATES_PER_ITERATION = 5
SAMPLES_PER_UPDATE = 20_000


def raw_point_mass_steps_per_second(num_envs: int, steps: int = 40, rounds: int = 5) -> tuple[float, str]:
    """Median control steps/s of the point mass, and how it was measured."""
    try:
        from goid_curriculum.common.tasks import make_task
        from sim_node.batched_env import BatchedEnv
    except ImportError:
        return _tiny_model_steps_per_second(steps * num_envs), "mujoco.mj_step on a tiny point-mass model"
    env = BatchedEnv(make_task("point_mass_multipath"), num_envs)
    rates = []
    state = np.tile(env.initial_state, (num_envs, 1))
    control, trajectory = np.zeros_like(env.control), np.zeros_like(env.trajectory)
    for _ in range(rounds):
        start = time.perf_counter()
        for _ in range(steps):
            env.pool.rollout(
                env.batch_models,
                env.thread_data,
                state,
                control,
                skip_checks=True,
                nstep=env.task.frame_skip,
                state=trajectory,
                sensordata=env.sensordata,
            )
            state[:] = trajectory[:, -1]
        rates.append(steps * num_envs / (time.perf_counter() - start))
    env.close()
    how = f"sim_node BatchedEnv raw rollout, {num_envs} envs, frame skip {env.task.frame_skip}, "
    how += f"{env.nthread} threads"
    return float(np.median(rates)), how


def _tiny_model_steps_per_second(steps: int) -> float:
    xml = """<mujoco><option timestep="0.02"/><worldbody><body><joint type="slide" axis="1 0 0"/>
    <joint type="slide" axis="0 1 0"/><geom type="sphere" size="0.1"/></body></worldbody>
    <actuator><motor joint="0"/></actuator></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    start = time.perf_counter()
    mujoco.mj_step(model, data, nstep=5 * steps)
    return steps / (time.perf_counter() - start)


def iteration_times(generator: str, iterations: int, episodes: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Per iteration: seconds of add_reports and of request_goals (label + update + sample 300)."""
    space = GoalSpace(low=(-3.5, -3.5), high=(3.5, 3.5), success_radius=0.3)
    curriculum = Curriculum(CurriculumConfig(generator=generator, seed=seed), space)
    rng = np.random.default_rng(seed)
    radius = 0.5

    def success_of(goals: np.ndarray) -> np.ndarray:
        return np.clip(radius + 0.5 - np.linalg.norm(goals, axis=1), 0.0, 1.0)

    curriculum.bootstrap(rng.normal(0.0, 0.7, size=(4000, 2)), success_of)
    curriculum.request_goals(1)
    reports, requests = [], []
    for iteration in range(2, iterations + 2):
        goals, _ = curriculum.served
        episode_goals = goals[rng.integers(0, len(goals), size=episodes)].astype(np.float32)
        outcomes = (rng.random(episodes) < success_of(episode_goals.astype(np.float64))).astype(np.float64)
        start = time.perf_counter()
        curriculum.add_reports(iteration - 1, episode_goals, outcomes)
        middle = time.perf_counter()
        curriculum.request_goals(iteration)
        end = time.perf_counter()
        reports.append(middle - start)
        requests.append(end - middle)
        radius += 0.05
    return {"reports": np.array(reports), "request": np.array(requests)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=30)
    parser.add_argument("--episodes", type=int, default=1000, help="episode reports per iteration")
    parser.add_argument("--num-envs", type=int, default=1024)
    args = parser.parse_args()
    torch.set_num_threads(1)

    rate, how = raw_point_mass_steps_per_second(args.num_envs)
    sim_seconds = UPDATES_PER_ITERATION * SAMPLES_PER_UPDATE / rate
    print(f"simulation: {rate:,.0f} point-mass control steps/s ({how})")
    steps = f"{UPDATES_PER_ITERATION} x {SAMPLES_PER_UPDATE:,} steps"
    print(f"one iteration's simulation ({steps}): {sim_seconds * 1e3:.1f} ms")
    print(f"curriculum iteration, median of {args.iterations}, {args.episodes} episode reports, 300 goals:")
    for generator in ("perturbation", "goalgan"):
        times = iteration_times(generator, args.iterations, args.episodes)
        total = times["reports"] + times["request"]
        median = float(np.median(total))
        print(
            f"  {generator:>12}: {median * 1e3:8.2f} ms "
            f"(reports {np.median(times['reports']) * 1e3:.2f} ms, "
            f"label+update+sample {np.median(times['request']) * 1e3:.2f} ms)  = "
            f"{100 * median / sim_seconds:.2f} % of the simulation time"
        )


if __name__ == "__main__":
    main()
