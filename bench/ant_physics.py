"""Ant physics settings: raw stepping speed against how far each setting moves the ant's trajectory.

For each ant (default `free_ant`, `maze_ant`; any ant task works) and each variant of its MuJoCo
settings (integrator, solver, iterations, tolerance, warm start, cone, Jacobian, contact margin,
collision pairs; walls as one box per maze cell, an arena's walls as planes, and no walls for
reference), all in one run:

- **speed**: env-steps/s of one `mujoco.rollout` call over B copies with a fixed action sequence
  (uniform random in the control range at each step, or `--actions zero`; each action held for the
  task's frame skip; the copies start from the task's start pose with small joint noise), the median
  over interleaved rounds, and the median and range of its ratio to the task's own settings;
- **trajectory**: over the same `--steps` steps, the largest distance between the variant's torso and
  the task's own (m) and the largest joint-angle difference (rad), over copies and steps; the last
  row is the task's settings started 1e-9 rad away, the trajectory's own amplification;
- **where a step goes**: for the task's settings, one copy under MuJoCo's stage timers, with its
  contacts and Newton iterations per step.

    .venv/bin/python bench/ant_physics.py [--envs free_ant maze_ant] [--copies 200] [--steps 100]
        [--rounds 5] [--threads 2] [--only WORD ...] [--actions random|zero]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import mujoco
import numpy as np
from mujoco import rollout

from goid_curriculum.common.cores import available_cores
from goid_curriculum.common.tasks import Task, make_task, maze_cell_centres, walls_xml


def set_options(**options) -> Callable[[mujoco.MjModel], None]:
    def apply(model: mujoco.MjModel) -> None:
        for name, value in options.items():
            setattr(model.opt, name, value)
    return apply


def no_margin(model: mujoco.MjModel) -> None:
    model.geom_margin[:] = 0.0


def legs_only_on_floor(model: mujoco.MjModel) -> None:
    """Only the lower legs (ankle geoms) may touch the floor; torso and hips still hit walls."""
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    model.geom_conaffinity[floor] = 2
    for geom in range(model.ngeom):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, geom) or ""
        if name.startswith("ankle_"):
            model.geom_contype[geom] = 3


def with_walls(task: Task, walls: str) -> str:
    """The task's XML with its wall geoms replaced by `walls` (MJCF geom lines)."""
    current = walls_xml(list(task.walls), 1.0)
    assert current in task.xml, "the task's walls are not walls_xml's"
    return task.xml.replace(current, walls)


def walls_per_cell(task: Task) -> str:
    """One box per wall cell (the anchor's maze_env.py), not one per run of cells."""
    half = task.cell_size / 2
    centres = maze_cell_centres(task.maze, task.cell_size, "1")
    return with_walls(task, walls_xml([(x, y, half, half) for x, y in centres], 1.0))


def walls_as_planes(task: Task) -> str:
    """The arena's four walls as inward-facing planes (half-spaces at their inner faces)."""
    inner = [(x - np.sign(x) * hx, y - np.sign(y) * hy) for x, y, hx, hy in task.walls]
    return with_walls(task, "\n".join(
        f'    <geom name="wall_{i}" type="plane" pos="{x:g} {y:g} 0" zaxis="{-np.sign(x):g} {-np.sign(y):g} 0" '
        f'size="0 0 1" contype="0" conaffinity="1"/>' for i, (x, y) in enumerate(inner)))


def without_walls(task: Task) -> str:
    """No walls at all: what the walls cost (not the task)."""
    return with_walls(task, "")


TASK = "task (Newton, 100 it, tol 1e-8)"
# by the kind of walls they apply to: a maze's, an open arena's, or any
XML_VARIANTS: dict[str, tuple[str, Callable[[Task], str]]] = {
    "walls: one box per wall cell": ("maze", walls_per_cell),
    "walls: the arena's four as planes": ("arena", walls_as_planes),
    "no walls (what they cost; not the task)": ("any", without_walls),
}
VARIANTS: dict[str, Callable[[mujoco.MjModel], None]] = {
    TASK: lambda model: None,
    "integrator Euler": set_options(integrator=mujoco.mjtIntegrator.mjINT_EULER),
    "integrator implicit": set_options(integrator=mujoco.mjtIntegrator.mjINT_IMPLICIT),
    "integrator RK4": set_options(integrator=mujoco.mjtIntegrator.mjINT_RK4),
    "tolerance 1e-6": set_options(tolerance=1e-6),
    "tolerance 1e-4": set_options(tolerance=1e-4),
    "iterations 10": set_options(iterations=10),
    "iterations 4, ls 10": set_options(iterations=4, ls_iterations=10),
    "cone elliptic": set_options(cone=mujoco.mjtCone.mjCONE_ELLIPTIC),
    "solver CG": set_options(solver=mujoco.mjtSolver.mjSOL_CG),
    "solver PGS": set_options(solver=mujoco.mjtSolver.mjSOL_PGS),
    "jacobian sparse": set_options(jacobian=mujoco.mjtJacobian.mjJAC_SPARSE),
    "jacobian dense": set_options(jacobian=mujoco.mjtJacobian.mjJAC_DENSE),
    "warmstart off": set_options(disableflags=mujoco.mjtDisableBit.mjDSBL_WARMSTART),
    "margin 0": no_margin,
    "only lower legs touch the floor": legs_only_on_floor,
}


CHAOS = "task, joints at the start moved by 1e-9 rad"


def start_states(model: mujoco.MjModel, copies: int, rng: np.random.Generator) -> np.ndarray:
    data = mujoco.MjData(model)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    states = np.empty((copies, mujoco.mj_stateSize(model, spec)))
    pose = model.key_qpos[0] if model.nkey else model.qpos0
    for i in range(copies):
        data.qpos[:] = pose
        data.qpos[7:] += rng.uniform(-0.1, 0.1, model.nq - 7)
        data.qvel[:] = rng.normal(0.0, 0.1, model.nv)
        mujoco.mj_forward(model, data)
        mujoco.mj_getState(model, data, states[i], spec)
    return states


def run(model: mujoco.MjModel, states: np.ndarray, controls: np.ndarray, threads: int, frame_skip: int
        ) -> tuple[float, np.ndarray]:
    """env-steps/s of one rollout call over every copy, and the full physics state after each env step."""
    datas = [mujoco.MjData(model) for _ in range(threads)]
    with rollout.Rollout(nthread=threads) as pool:
        start = time.perf_counter()
        trajectory, _ = pool.rollout(model, datas, states, controls)
        seconds = time.perf_counter() - start
    return controls.shape[0] * controls.shape[1] / frame_skip / seconds, trajectory[:, frame_skip - 1::frame_skip]


STAGES = ("POS_KINEMATICS", "POS_INERTIA", "COL_BROAD", "COL_NARROW", "POS_MAKE", "POS_PROJECT",
          "VELOCITY", "ACTUATION", "CONSTRAINT", "ADVANCE")


def stage_profile(model: mujoco.MjModel, state: np.ndarray, controls: np.ndarray) -> str:
    """One copy stepped by mj_step with MuJoCo's own stage timers: contacts, solver iterations, stage shares."""
    data = mujoco.MjData(model)
    mujoco.mj_setState(model, data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    contacts, iterations = [], []
    mujoco.set_mjcb_time(time.perf_counter)  # the timers' callback adds its own Python call to each stage
    try:
        for control in controls:
            data.ctrl[:] = control
            mujoco.mj_step(model, data)
            contacts.append(data.ncon)
            iterations.append(data.solver_niter[0])
    finally:
        mujoco.set_mjcb_time(None)
    step = data.timer[mujoco.mjtTimer.mjTIMER_STEP]
    timers = {stage: data.timer[getattr(mujoco.mjtTimer, "mjTIMER_" + stage)] for stage in STAGES}
    shares = ", ".join(f"{stage.lower()} {timer.duration / step.duration:.0%}" for stage, timer in timers.items())
    return (f"contacts per step {np.mean(contacts):.2f}, solver iterations {np.mean(iterations):.2f} (max "
            f"{max(iterations)}); mj_step {1e6 * step.duration / step.number:.1f} us with timers: {shares}")


def bench_env(name: str, copies: int, steps: int, rounds: int, threads: int, only: list[str] | None,
              actions: str) -> None:
    task = make_task(name)
    rng = np.random.default_rng(0)
    models = {}
    for label, edit in VARIANTS.items():
        if only is None or label == TASK or any(word in label for word in only):
            models[label] = mujoco.MjModel.from_xml_string(task.xml)
            edit(models[label])
    if task.walls:
        for label, (kind, xml) in XML_VARIANTS.items():
            applies = kind == "any" or kind == ("maze" if task.maze is not None else "arena")
            if applies and (only is None or any(word in label for word in only)):
                models[label] = mujoco.MjModel.from_xml_string(xml(task))
    base = models[TASK]
    states = start_states(base, copies, rng)
    # one action per control step, held for the task's frame skip
    scale = 1.0 if actions == "random" else 0.0
    controls = np.repeat(scale * rng.uniform(-1.0, 1.0, (copies, steps, base.nu)), task.frame_skip, axis=1)
    speeds = {label: [] for label in models}
    trajectories = {}
    # how far the task's own settings drift from a start moved by 1e-9 rad: the trajectory's own chaos
    nudged = states.copy()
    nudged[:, 1 + 7:1 + base.nq] += 1e-9
    _, trajectories[CHAOS] = run(base, nudged, controls, threads, task.frame_skip)
    for _ in range(rounds):
        for label, model in models.items():
            speed, trajectories[label] = run(model, states, controls, threads, task.frame_skip)
            speeds[label].append(speed)
    # qpos sits after time in the full physics state
    qpos = slice(1, 1 + base.nq)
    reference = trajectories[TASK][:, :, qpos]
    ratios = {label: [s / b for s, b in zip(speeds[label], speeds[TASK])] for label in models}
    print(f"\n{name}: {copies} copies x {steps} steps of {actions} actions, {threads} threads, {rounds} rounds "
          f"(timestep {base.opt.timestep:g} s, {mujoco.mjtIntegrator(base.opt.integrator).name})")
    print(f"The task's settings, one copy: {stage_profile(base, states[0], controls[0])}\n")
    print("| setting | env-steps/s | against the task's (range over rounds) "
          "| torso moved, max (m) | joints, max (rad) |")
    print("|---|---|---|---|---|")
    for label in [*models, CHAOS]:
        path = trajectories[label][:, :, qpos]
        torso = np.linalg.norm(path[:, :, :3] - reference[:, :, :3], axis=-1).max()
        joints = np.abs(path[:, :, 7:] - reference[:, :, 7:]).max()
        speed = (f"{statistics.median(speeds[label]) / 1e3:.1f}k | {statistics.median(ratios[label]):.2f} "
                 f"({min(ratios[label]):.2f}-{max(ratios[label]):.2f})") if label in speeds else "| "
        print(f"| {label} | {speed} | {torso:.2g} | {joints:.2g} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["free_ant", "maze_ant"])
    parser.add_argument("--copies", type=int, default=200)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=available_cores())
    parser.add_argument("--only", nargs="+", metavar="WORD",
                        help="measure only the settings whose label contains one of these words (and the task's)")
    parser.add_argument("--actions", choices=["random", "zero"], default="random",
                        help="random: uniform in the control range, each step (an untrained policy: the ant "
                             "hops, < 1 contact per step); zero: it stands on its four feet")
    args = parser.parse_args()
    for name in args.envs:
        bench_env(name, args.copies, args.steps, args.rounds, args.threads, args.only, args.actions)


if __name__ == "__main__":
    main()
