"""B copies of one task stepped together by `mujoco.rollout` on a persistent thread pool.

One `step` is one control step (the task's frame skip of physics steps) for every copy, in one call
into MuJoCo's C++ rollout; there is no Python loop over environments. The copies' states live in one
(B, nstate) array of MuJoCo's full physics state, so observations, achieved goals, rewards and
terminations are whole-batch numpy expressions.

MuJoCo's rollout starts each call from the given states with a zero solver warmstart
(`qacc_warmstart` is not part of the physics state), so a copy's trajectory equals a plain `mj_step`
loop up to the solver tolerance, not bit for bit (tests/test_envs.py checks both).

`ShardedEnv` splits the copies into a few `BatchedEnv`s that step side by side in their own threads,
which is what the sim node runs.
"""

from __future__ import annotations

import multiprocessing
import signal
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from threading import Lock
from typing import TypeVar

import mujoco
import mujoco.rollout
import numpy as np
from threadpoolctl import threadpool_limits

from goid_curriculum.common.cores import available_cores
from goid_curriculum.common.tasks import Task, maze_free_mask, reward

FULL_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
DEFAULT_SHARDS = 2
Result = TypeVar("Result")


def reset_to_start(model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """Reset `data` to the task's start pose: keyframe 0 where the model has one (the anchor's ants), else qpos0."""
    if model.nkey:
        mujoco.mj_resetDataKeyframe(model, data, 0)
    else:
        mujoco.mj_resetData(model, data)


def single_threaded_numpy_blas() -> None:
    """Limit numpy's BLAS (OpenBLAS) to one thread for the whole process.

    Why: the policy's small matmuls between rollout calls woke OpenBLAS's worker threads, which spin
    beside MuJoCo's and the shards' threads: with one thread the point mass's collect ran 1.26x
    (50 copies in 2 shards) to 1.6x (1,024 copies) faster on 2 cores. torch has its own threads.
    """
    threadpool_limits(limits=1, user_api="blas")


class BatchedEnv:
    """`num_envs` goal-conditioned copies of `task`, reset per copy and stepped as one batch.

    Episodes end by `terminated` (goal reached, or the ant's torso outside its healthy height range)
    or by `truncated` (the horizon); the two are exclusive (reaching the goal on the last step is a
    termination). The env never resets itself: the caller resets finished copies with `reset(mask=)`.
    """

    def __init__(self, task: Task, num_envs: int, nthread: int | None = None, seed: int | Sequence[int] = 0,
                 horizon: int | None = None):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        single_threaded_numpy_blas()
        self.task = task
        self.num_envs = num_envs
        self.horizon = task.horizon if horizon is None else int(horizon)
        self.nthread = available_cores() if nthread is None else int(nthread)
        self.model = mujoco.MjModel.from_xml_string(task.xml)
        self.rng = np.random.default_rng(seed)

        model = self.model
        self.nstate = mujoco.mj_stateSize(model, FULL_STATE)
        # State layout of mjSTATE_FULLPHYSICS: time, qpos, qvel, act, ...
        self.qpos_slice = slice(1, 1 + model.nq)
        self.qvel_slice = slice(1 + model.nq, 1 + model.nq + model.nv)
        self.ctrl_low = model.actuator_ctrlrange[:, 0].copy()
        self.ctrl_high = model.actuator_ctrlrange[:, 1].copy()
        # Quaternion address of a free joint (the ant's torso), renormalised after reset noise.
        free_joints = np.flatnonzero(model.jnt_type == mujoco.mjtJoint.mjJNT_FREE)
        self.free_quat_adr = [int(model.jnt_qposadr[j]) + 3 for j in free_joints]

        data = mujoco.MjData(model)
        reset_to_start(model, data)
        self.initial_state = np.empty(self.nstate)
        mujoco.mj_getState(model, data, self.initial_state, FULL_STATE)

        # The thread pool persists for the env's lifetime; MuJoCo wants one MjData per thread.
        self.pool = mujoco.rollout.Rollout(nthread=self.nthread)
        self.thread_data = [mujoco.MjData(model) for _ in range(max(1, self.nthread))]
        self.batch_models = [model] * num_envs

        self.state = np.tile(self.initial_state, (num_envs, 1))
        self.goals = np.zeros((num_envs, task.goal_dim))
        self.steps = np.zeros(num_envs, dtype=np.int64)
        self.was_reset = False
        self.goal_index = np.zeros(num_envs, dtype=np.int64)  # the runner's: row of its goal set per copy
        self.goal_queue = np.zeros(0, dtype=np.int64)  # the runner's: goal rows not yet served this iteration
        self.env_steps = 0  # control steps of single copies since construction (a 50-copy step counts 50)
        self.step_calls = 0  # batch steps (rollout calls) since construction
        # CPU seconds of the rollout calls since construction, counted while time_physics is on (it costs
        # two clock reads a step, ~1.4 µs): the physics as the run did it, on the machine as it was then.
        self.time_physics = False
        self.physics_seconds = 0.0
        # ShardedEnv.map's, set while this shard's loop holds it: handed to the other shards during rollout.
        self.python_turn: Lock | None = None
        # Buffers rollout writes into (skip_checks wants every array preallocated and contiguous).
        self.control = np.zeros((num_envs, task.frame_skip, model.nu))
        self.trajectory = np.zeros((num_envs, task.frame_skip, self.nstate))
        self.sensordata = np.zeros((num_envs, task.frame_skip, model.nsensordata))

    @property
    def qpos(self) -> np.ndarray:
        """(B, nq) view of the copies' generalised positions."""
        return self.state[:, self.qpos_slice]

    @property
    def qvel(self) -> np.ndarray:
        """(B, nv) view of the copies' generalised velocities."""
        return self.state[:, self.qvel_slice]

    def agent_pose(self, index: int = 0) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
        """Copy `index`'s agent position (x, y, z) and orientation (w, x, y, z): the ant's torso, the point at z 0."""
        qpos = self.state[index, self.qpos_slice]
        if self.free_quat_adr:  # MuJoCo's free joint: position, then the quaternion w x y z
            adr = self.free_quat_adr[0]
            return (float(qpos[adr - 3]), float(qpos[adr - 2]), float(qpos[adr - 1])), tuple(
                float(v) for v in qpos[adr:adr + 4])
        return (float(qpos[0]), float(qpos[1]), 0.0), (1.0, 0.0, 0.0, 0.0)

    def observations(self, count: int | None = None) -> np.ndarray:
        """(count, obs_dim) float32 of the first `count` copies (default all): agent state, then the goal."""
        count = self.num_envs if count is None else count
        obs = np.empty((count, self.task.obs_dim), dtype=np.float32)
        state = self.state[:count]
        self.task.agent_state(state[:, self.qpos_slice], state[:, self.qvel_slice], obs[:, : self.task.state_dim])
        obs[:, self.task.state_dim:] = self.goals[:count]
        return obs

    def reset(self, goals: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Start new episodes and return the observations of all copies, (B, obs_dim) float32.

        Without a mask every copy restarts and goals is (B, goal_dim). With a boolean mask (B,) only
        the masked copies restart and goals is (mask.sum(), goal_dim), one row per restarted copy.
        """
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        mask = np.asarray(mask, dtype=bool)
        count = int(mask.sum())
        goals = np.asarray(goals, dtype=np.float64).reshape(count, self.task.goal_dim)
        model, task = self.model, self.task
        new_state = np.tile(self.initial_state, (count, 1))
        qpos = new_state[:, self.qpos_slice]
        qpos += self.rng.uniform(-task.qpos_noise, task.qpos_noise, size=qpos.shape)
        for adr in self.free_quat_adr:
            quat = qpos[:, adr: adr + 4]
            quat /= np.linalg.norm(quat, axis=1, keepdims=True)
        if task.qvel_noise:
            new_state[:, self.qvel_slice] += task.qvel_noise * self.rng.standard_normal((count, model.nv))
        self.state[mask] = new_state
        self.goals[mask] = goals
        self.steps[mask] = 0
        self.was_reset = True
        return self.observations()

    def step(self, actions: np.ndarray, count: int | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One control step of the first `count` copies (default all), the others left as they are.

        Actions (count, act_dim) are clipped to the actuator ranges.

        Returns (obs (count, obs_dim) float32, reward (count,) float32, terminated (count,) bool,
        truncated (count,) bool, achieved goals (count, goal_dim)), all after the step.
        """
        count = self.num_envs if count is None else int(count)
        state, steps = self.state[:count], self.steps[:count]
        control = self.control[:count]
        np.clip(np.asarray(actions)[:, None, :], self.ctrl_low, self.ctrl_high, out=control)
        undo = self.task.undo_wall_steps
        x = self.qpos_slice.start
        position_before = state[:, x:x + 2].copy() if undo else None
        self.rollout(state, control, self.trajectory[:count], self.sensordata[:count])
        state[:] = self.trajectory[:count, -1]
        if undo:
            in_wall = ~maze_free_mask(self.task.maze, self.task.cell_size, state[:, x:x + 2])
            if in_wall.any():  # rllab-curriculum's MANUAL_COLLISION: back to x, y before the step, velocity kept
                state[in_wall, x:x + 2] = position_before[in_wall]
        if self.task.feasible_low is not None:  # the N-dim point mass: the anchor clips its state into bounds
            np.clip(state[:, self.qpos_slice], self.task.feasible_low, self.task.feasible_high,
                    out=state[:, self.qpos_slice])
            limit = self.task.velocity_limit
            np.clip(state[:, self.qvel_slice], -limit, limit, out=state[:, self.qvel_slice])
        steps += 1
        self.env_steps += count
        self.step_calls += 1

        achieved = state[:, x:x + self.task.goal_dim].copy()
        rewards = reward(achieved, self.goals[:count], self.task.success_radius)
        terminated = rewards > 0
        terminated |= ~np.isfinite(state).all(axis=1)
        if self.task.healthy_z_range is not None:
            low, high = self.task.healthy_z_range
            torso_z = state[:, x + 2]
            terminated |= (torso_z < low) | (torso_z > high)
        truncated = steps >= self.horizon
        truncated &= ~terminated
        return self.observations(count), rewards, terminated, truncated, achieved

    def rollout(self, state: np.ndarray, control: np.ndarray, trajectory: np.ndarray, sensordata: np.ndarray) -> None:
        """One `mujoco.rollout` call of len(state) copies, the Python turn handed to the other shards meanwhile.

        From `state` (n, nstate) under `control` (n, frame skip, nu), into `trajectory` and
        `sensordata`. `step` calls it; so do the benchmarks' raw stepping loops, which then overlap
        as the sim's do.
        """
        turn = self.python_turn
        if turn is not None:
            turn.release()
        started = self.physics_clock() if self.time_physics else 0.0
        try:
            self.pool.rollout(self.batch_models[:len(state)], self.thread_data, state, control, skip_checks=True,
                              nstep=self.task.frame_skip, state=trajectory, sensordata=sensordata)
        finally:
            if self.time_physics:
                self.physics_seconds += (self.physics_clock() - started) * max(1, self.nthread)
            if turn is not None:
                turn.acquire()

    def physics_clock(self) -> float:
        """The calling thread's CPU seconds where it steps the copies itself (nthread 0), else wall seconds.

        A pool's threads are not the caller's: its wall seconds times its threads bound their CPU.
        """
        return time.thread_time() if self.nthread == 0 else time.perf_counter()

    def keep(self, rows: np.ndarray) -> None:
        """Move the copies at `rows` (increasing) to the front, in order: copy rows[i] becomes copy i.

        The evaluation runs its unfinished episodes in a prefix of the copies and steps only that
        prefix (`step(count=)`), so copies whose episodes ended cost nothing.
        """
        kept = len(rows)
        for values in (self.state, self.goals, self.steps, self.goal_index):
            values[:kept] = values[rows]

    @property
    def shards(self) -> list[BatchedEnv]:
        """[self]: one BatchedEnv is one shard, so `runner` treats it like a ShardedEnv."""
        return [self]

    def map(self, work: Callable[[int, BatchedEnv], Result]) -> list[Result]:
        """[work(0, self)], as ShardedEnv.map for a single shard."""
        return [work(0, self)]

    def run(self, job: Callable[..., Result], kwargs: dict, on_step: Callable[[BatchedEnv], None] | None = None,
            should_stop: Callable[[], bool] | None = None) -> list[Result]:
        """[job(0, self, on_step=, should_stop=, **kwargs)], as ShardedEnv.run for a single shard."""
        return [job(0, self, on_step=on_step, should_stop=should_stop, **kwargs)]

    def close(self) -> None:
        """Stop the thread pool."""
        if self.pool is not None:
            self.pool.close()
            self.pool = None


class ShardedEnv:
    """`num_envs` copies of `task` as `shards` BatchedEnvs of near-equal size, stepped side by side.

    Why: a `rollout` call through MuJoCo's pool costs about 0.1 ms (a third of a 50-copy point-mass
    step), and the Python between calls leaves the pool idle. Shards whose loops run in their own
    threads (`rollout` releases the GIL) overlap one shard's Python with another's physics: 1.5x the
    point mass's collect, 1.08x the ant's on 2 cores (bench/sim_throughput.py). The shards' loops are
    spread over min(shards, nthread) threads (with one thread they run one after another), and a
    shard gets a pool of nthread / shards threads when that is 2 or more. Each shard has its own
    random stream (shard i is seeded with [seed, i]), so the samples depend on the number of shards,
    never on `nthread`. `runner.collect` and `runner.evaluate` take either class (both have
    `shards`, `map` and `run`).

    processes=True runs every shard but the first in a process of its own (`ShardProcess`): no GIL
    is shared, and jobs go through `run`. In threads the shards' loops take turns at Python: a loop
    holds `python_turn` except inside `rollout`, because numpy's matmul, tanh and random draws
    release the GIL too and the other shard's Python cut in there (the free ant's 2-shard collect
    1.43 times its raw stepping without turns, 1.36 with them: bench/sim_step_profile.py).
    """

    def __init__(self, task: Task, num_envs: int, nthread: int | None = None, seed: int = 0,
                 horizon: int | None = None, shards: int = DEFAULT_SHARDS, processes: bool = False):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if shards < 1:
            raise ValueError(f"shards must be >= 1, got {shards}")
        count = min(int(shards), num_envs)
        self.nthread = available_cores() if nthread is None else max(1, int(nthread))
        shard_threads = self.nthread // count if self.nthread // count > 1 else 0
        bounds = [num_envs * i // count for i in range(count + 1)]
        widths = [high - low for low, high in zip(bounds[:-1], bounds[1:])]
        horizon = task.horizon if horizon is None else int(horizon)
        self.processes = bool(processes) and count > 1
        if self.processes:  # shard 0 stays here (the pose the node publishes, its should_stop); the others go
            context = multiprocessing.get_context("spawn")  # no fork: the node's DDS threads are running
            stop_flag = context.RawValue("b", 0)
            # The processes build their envs in the background (the first job waits for them), so a
            # node's two envs and its DDS entities are set up while they start.
            others: list[ShardProcess] = []
            try:
                for i, width in enumerate(widths[1:], start=1):
                    others.append(ShardProcess(context, task, width, shard_threads, [int(seed), i], horizon,
                                               stop_flag))
                first = BatchedEnv(task, widths[0], nthread=shard_threads, seed=[int(seed), 0], horizon=horizon)
            except BaseException:
                for shard in others:
                    shard.close()
                raise
            self.shards: list[BatchedEnv | ShardProcess] = [first, *others]
        else:
            self.shards = [BatchedEnv(task, width, nthread=shard_threads, seed=[int(seed), i], horizon=horizon)
                           for i, width in enumerate(widths)]
        self.task, self.num_envs = task, num_envs
        self.horizon, self.model = self.shards[0].horizon, self.shards[0].model
        self.workers = min(count, self.nthread)  # threads running shard loops, the caller's included
        self.executor = None
        if self.workers > 1 and not self.processes:
            self.executor = ThreadPoolExecutor(self.workers - 1, thread_name_prefix="shard")
        self.python_turn = Lock() if self.executor is not None else None

    @property
    def steps(self) -> np.ndarray:
        """(B,) control steps of each copy's running episode, shard after shard (a new array)."""
        return np.concatenate([shard.steps for shard in self.shards])

    @property
    def env_steps(self) -> int:
        """Control steps of single copies since construction, all shards."""
        return sum(shard.env_steps for shard in self.shards)

    @property
    def step_calls(self) -> int:
        """Batch steps since construction, summed over the shards."""
        return sum(shard.step_calls for shard in self.shards)

    @property
    def physics_seconds(self) -> float:
        """CPU seconds inside the shards' rollout calls while time_physics was on, summed over the shards."""
        return sum(shard.physics_seconds for shard in self.shards)

    @property
    def time_physics(self) -> bool:
        """Whether the shards count their rollout calls' CPU seconds (`BatchedEnv.time_physics`)."""
        return self.shards[0].time_physics

    @time_physics.setter
    def time_physics(self, value: bool) -> None:
        for shard in self.shards:
            shard.time_physics = bool(value)

    def run(self, job: Callable[..., Result], kwargs: dict, on_step: Callable[[BatchedEnv], None] | None = None,
            should_stop: Callable[[], bool] | None = None) -> list[Result]:
        """[job(i, shard i, on_step=, should_stop=, **kwargs) for every shard], on_step for shard 0 only.

        `job` is a module-level function and kwargs picklable, so that process shards can run it too;
        there `should_stop` reaches them through a shared flag, and a shard's error is raised here
        once every shard has stopped.
        """
        if not self.processes:
            return self.map(lambda i, shard: job(i, shard, on_step=on_step if i == 0 else None,
                                                 should_stop=should_stop, **kwargs))
        others = self.shards[1:]
        for shard in others:  # all built (or the error raised) before any job is sent
            shard.wait_ready()
        for i, shard in enumerate(others, start=1):
            shard.start(job, i, kwargs)
        try:
            results = [job(0, self.shards[0], on_step=on_step, should_stop=should_stop, **kwargs)]
        except BaseException:
            for shard in others:  # they stop at their next step; their results are dropped
                shard.stop()
                shard.finish(None)
            raise
        outcomes = [shard.finish(should_stop) for shard in others]
        for ok, value in outcomes:
            if not ok:
                raise value
        return results + [value for _, value in outcomes]

    def map(self, work: Callable[[int, BatchedEnv], Result]) -> list[Result]:
        """[work(i, shard i) for every shard]: thread w runs shards w, w + workers, ... in turn (w = 0: the caller).

        Thread shards only (a closure does not cross into a process): process shards take `run`.
        """
        if self.processes:
            raise TypeError("process shards run module-level jobs: use ShardedEnv.run")
        def run_group(first: int) -> list[Result]:
            group = []
            with self.python_turn or nullcontext():
                for i in range(first, len(self.shards), self.workers):
                    shard = self.shards[i]
                    shard.python_turn = self.python_turn  # only while its loop holds the turn
                    try:
                        group.append(work(i, shard))
                    finally:
                        shard.python_turn = None
            return group

        futures = [self.executor.submit(run_group, w) for w in range(1, self.workers)] if self.executor else []
        try:
            groups = [run_group(0)]
        finally:  # the other threads must stop touching their shards before an error leaves here
            errors = [future.exception() for future in futures]
        for error in errors:
            if error is not None:
                raise error
        groups += [future.result() for future in futures]
        results: list[Result] = [None] * len(self.shards)  # type: ignore[list-item]
        for w, group in enumerate(groups):
            results[w::self.workers] = group
        return results

    def close(self) -> None:
        """Stop the shards' threads, processes and pools."""
        if self.executor is not None:
            self.executor.shutdown()
            self.executor = None
        for shard in self.shards:
            shard.close()


class ProcessEnvAttribute:
    """A ShardProcess attribute that mirrors its process's BatchedEnv's: setting it sends the value there.

    The value is kept here too, so reading it needs no round trip; the process applies it between jobs.
    """

    def __init__(self, convert: Callable[[object], object], doc: str):
        self.convert, self.__doc__ = convert, doc

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, shard: ShardProcess | None, owner: type | None = None):
        return self if shard is None else shard.__dict__[self.name]

    def __set__(self, shard: ShardProcess, value: object) -> None:
        shard.__dict__[self.name] = self.convert(value)
        shard.connection.send(("set", self.name, shard.__dict__[self.name]))


class ShardProcess:
    """One shard of a ShardedEnv(processes=True): a BatchedEnv in a process of its own, run over a pipe.

    Why: its Python then has a GIL of its own; in threads the shards hand one GIL back and forth at
    every step (bench/sim_step_profile.py: the point mass's 2-shard collect 1.22-1.32 times its raw
    stepping in processes, 1.42-1.84 in threads). The process ignores Ctrl-C (the node's process
    handles it and closes the shards) and exits when its pipe closes.
    """

    def __init__(self, context, task: Task, num_envs: int, nthread: int, seed: list[int], horizon: int,
                 stop_flag):
        self.num_envs, self.stop_flag = num_envs, stop_flag
        self.env_steps = self.step_calls = 0
        self.physics_seconds = 0.0
        self.connection, child_end = context.Pipe()
        self.process = context.Process(target=serve_shard, name=f"shard {seed[-1]}", daemon=True,
                                       args=(child_end, task, num_envs, nthread, seed, horizon, stop_flag))
        # Ctrl-C is the node's: the child starts with SIGINT blocked (the mask is inherited), so a
        # Ctrl-C while it is still importing cannot kill it before serve_shard ignores SIGINT.
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            self.process.start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        child_end.close()
        self.ready = False
        self.__dict__.update(horizon=int(horizon), time_physics=False)  # what the process's env starts with

    def wait_ready(self) -> None:
        """Wait until the process has built its env (its first reply); raises its error if it could not."""
        if self.ready:
            return
        ok, value = self.receive()
        if not ok:
            raise value
        self.ready = True

    horizon = ProcessEnvAttribute(int, "the shard's episode horizon")
    time_physics = ProcessEnvAttribute(bool, "whether the process's env counts its rollout calls' CPU seconds")

    def start(self, job: Callable[..., Result], index: int, kwargs: dict) -> None:
        """Send `job(index, the shard, **kwargs)` to the process (built: `wait_ready`); `finish` waits for it."""
        self.stop_flag.value = 0  # no job of the env's runs now: the last one's stop is over
        self.connection.send(("job", job, index, kwargs))

    def stop(self) -> None:
        """Make the running job stop at its next step (the flag is shared by the env's processes)."""
        self.stop_flag.value = 1

    def finish(self, should_stop: Callable[[], bool] | None) -> tuple[bool, Result | BaseException]:
        """(True, the job's result) or (False, its error), asking `should_stop()` every 20 ms while waiting."""
        while self.process.is_alive() and not self.connection.poll(0.02):
            if should_stop is not None and should_stop():
                self.stop()
        return self.receive()

    def receive(self) -> tuple[bool, object]:
        """The process's next reply, (ok, the value or the error), its counters kept; an error if it died."""
        try:
            ok, value, self.env_steps, self.step_calls, self.physics_seconds = self.connection.recv()
        except (EOFError, OSError):
            self.process.join(timeout=1)
            return False, RuntimeError(f"the sim's {self.process.name!r} process exited (exit code "
                                       f"{self.process.exitcode}); restart the sim node")
        return ok, value

    def close(self) -> None:
        """Ask the process to stop, then wait for it (and kill it if it does not)."""
        if self.process is None:
            return
        try:
            self.connection.send(("close",))
        except (BrokenPipeError, OSError):
            pass
        self.process.join(timeout=5)
        if self.process.is_alive():
            self.process.kill()
            self.process.join()
        self.connection.close()
        self.process = None


def serve_shard(connection, task: Task, num_envs: int, nthread: int, seed: list[int], horizon: int,
                stop_flag) -> None:
    """A shard process's loop: build the BatchedEnv, then run jobs and set horizons until told to close."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the node's to handle; it closes us

    def should_stop() -> bool:
        return stop_flag.value != 0

    def reply(ok: bool, value: object, env: BatchedEnv | None) -> None:
        counters = (env.env_steps, env.step_calls, env.physics_seconds) if env is not None else (0, 0, 0.0)
        try:
            connection.send((ok, value, *counters))
        except Exception as error:  # an error that does not pickle goes back as its text
            connection.send((False, RuntimeError(f"{type(value).__name__}: {value} ({error})"), *counters))

    try:
        env = BatchedEnv(task, num_envs, nthread=nthread, seed=seed, horizon=horizon)
    except Exception as error:
        reply(False, error, None)
        return
    reply(True, env.horizon, env)
    try:
        while True:
            try:
                message = connection.recv()
            except EOFError:  # the node's process is gone
                break
            if message[0] == "close":
                break
            if message[0] == "set":
                setattr(env, message[1], message[2])
                continue
            _, job, index, kwargs = message
            try:
                result = job(index, env, on_step=None, should_stop=should_stop, **kwargs)
            except Exception as error:
                reply(False, error, env)
            else:
                reply(True, result, env)
    finally:
        env.close()
