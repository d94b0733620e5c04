"""The three goal-reaching tasks of the GOID paper (docs/design.md §5), as MJCF models plus their task facts.

A task knows its model (MJCF generated from the maze grid, walls are real box geoms with contacts),
its start, its goal space (bounds, feasibility, the coverage grid over free space), its success radius,
horizon and samples per update, how its agent's state is read from MuJoCo's qpos/qvel, and when its
agent is unhealthy. Nothing here steps physics; `batched_env.BatchedEnv` does.

Integrators and timesteps (docs/design.md §5 asks us to say which and why):

- point_mass_multipath: the anchor code's model (rllab-curriculum's point2.xml in maze_id 11): RK4,
  timestep 0.02 s, one physics step per action (rllab's MujocoEnv has frame_skip 1), no damping,
  a 0.1 m sphere of density 100 (0.419 kg) pushed by motors of force clip(2a, -2, 2).
- point_mass_cross: Euler, timestep 0.02 s, frame skip 5 (control at 10 Hz). The only forces are the
  motor, joint damping (which MuJoCo's Euler integrates implicitly) and wall contacts.
- free_ant, maze_ant: the anchor's ant (rllab-curriculum's ant_target.xml) at its 0.02 s step, one
  physics step per action, with implicitfast instead of its RK4: a quarter of the cost per step, and
  at 0.02 s RK4 is no closer to the converged motion (docs/design.md §5, results/ant_integrator.md).
  free_ant_rk4 and maze_ant_rk4 keep RK4.
- free_ant_20hz, maze_ant_20hz (the first ants): implicitfast, timestep 0.01 s, frame skip 5
  (control at 20 Hz, Gymnasium's Ant values).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# rllab-curriculum's maze_id 11 (`construct_maze` in curriculum/envs/maze/maze_env_utils.py), the
# anchor's point-mass maze: 1 wall, 0 free, S start; row 0 is +y (the anchor lists row 0 as -y).
SPIRAL_MAZE = (
    "1111111",
    "1000001",
    "1011111",
    "101S001",
    "1011101",
    "1000001",
    "1111111",
)

# docs/design.md §5 cross maze (this project's first point-mass maze): 1 wall, 0 free, S start.
CROSS_MAZE = (
    "111111111",
    "100000001",
    "101101101",
    "101000101",
    "1000S0001",
    "101000101",
    "101101101",
    "100000001",
    "111111111",
)

# The project's first U-maze (maze_ant_20hz): the anchor's mirrored in y; the U's far end is the hardest region.
U_MAZE = (
    "11111",
    "1S001",
    "11101",
    "10001",
    "11111",
)

# rllab-curriculum's maze_id 0, the U of maze_ant_gan.py, as its robot sees it: the anchor lists row 0
# at -y, so its rows appear here bottom up; the start 'r' is S, its 'g' a free cell. Our coordinates
# are the anchor's shifted by (-2, -2), which centres the goal space (the anchor's [-3, 7]^2).
ANCHOR_U_MAZE = (
    "11111",
    "10001",
    "11101",
    "1S001",
    "11111",
)

FREE_CELLS = "0S"
# The ants' integrator at the anchor's 0.02 s step (docs/design.md §5 says why not the anchor's RK4).
ANT_INTEGRATOR = "implicitfast"
MAX_NUM_ENVS = 65_536  # the most copies one sim node steps (its num_envs parameter, goid train --num-envs)


def format_goal(goal) -> str:
    """A goal as '(x, y)' (any dimension) for messages."""
    return "(" + ", ".join(f"{v:g}" for v in np.asarray(goal, dtype=float).reshape(-1)) + ")"


def reward(achieved: np.ndarray, desired: np.ndarray, success_radius: float) -> np.ndarray:
    """Sparse indicator reward, (N,) float32: 1 where ||achieved - desired|| < success_radius."""
    difference = np.asarray(achieved) - np.asarray(desired)
    difference *= difference
    # np.linalg.norm's own sum of squares and square root, without its per-call checks (the sim asks every step).
    distance = np.sqrt(difference.sum(axis=-1))
    return (distance < success_radius).astype(np.float32)


def maze_cell_centres(maze: tuple[str, ...], cell_size: float, cells: str) -> np.ndarray:
    """(K, 2) centres of the maze cells whose character is in `cells`, the maze centred on the origin."""
    rows, cols = len(maze), len(maze[0])
    centres = [((c - (cols - 1) / 2) * cell_size, ((rows - 1) / 2 - r) * cell_size)
               for r in range(rows) for c in range(cols) if maze[r][c] in cells]
    return np.asarray(centres, dtype=np.float64).reshape(-1, 2)


@functools.lru_cache(maxsize=16)
def free_cells(maze: tuple[str, ...]) -> np.ndarray:
    """(rows, cols) bool, read-only: the maze's free cells (built once per maze: the sim asks every step)."""
    free = np.array([[ch in FREE_CELLS for ch in row] for row in maze], dtype=bool)
    free.flags.writeable = False
    return free


@functools.lru_cache(maxsize=16)
def cell_lookup(maze: tuple[str, ...], cell_size: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`free_cells` inside a border of wall cells, and the divisor, offset and top index of (x, y) -> cell.

    Every point outside the maze maps onto the border, so it is not free.
    """
    rows, cols = len(maze), len(maze[0])
    padded = np.zeros((rows + 2, cols + 2), dtype=bool)
    padded[1:-1, 1:-1] = free_cells(maze)
    padded.flags.writeable = False
    largest = np.array([cols + 1, rows + 1], dtype=np.float64)
    return padded, np.array([cell_size, -cell_size]), np.array([cols / 2, rows / 2]), largest


def maze_free_mask(maze: tuple[str, ...], cell_size: float, points: np.ndarray) -> np.ndarray:
    """(N,) bool: which points lie in a free maze cell (points outside the maze, or not finite, are not free)."""
    padded, divisor, offset, largest = cell_lookup(maze, cell_size)
    # (column, row) of each point, + 1 for the padded table; fmax / fmin send NaN to the border too.
    cells = np.floor(np.asarray(points, dtype=np.float64) / divisor + offset)
    cells += 1
    np.fmax(cells, 0, out=cells)
    np.fmin(cells, largest, out=cells)
    index = cells.astype(np.intp)
    return padded[index[:, 1], index[:, 0]]


def wall_boxes(maze: tuple[str, ...], cell_size: float) -> list[tuple[float, float, float, float]]:
    """Wall boxes (centre x, centre y, half x, half y): each row's runs of wall cells merged into one."""
    rows, cols = len(maze), len(maze[0])
    boxes = []
    for r in range(rows):
        c = 0
        while c < cols:
            if maze[r][c] in FREE_CELLS:
                c += 1
                continue
            start = c
            while c < cols and maze[r][c] not in FREE_CELLS:
                c += 1
            centre_col = (start + c - 1) / 2
            boxes.append(((centre_col - (cols - 1) / 2) * cell_size, ((rows - 1) / 2 - r) * cell_size,
                          (c - start) * cell_size / 2, cell_size / 2))
    return boxes


def arena_boxes(half_size: float, thickness: float) -> list[tuple[float, float, float, float]]:
    """Four walls whose inner faces enclose the square [-half_size, half_size]^2."""
    outer = half_size + thickness / 2
    span = half_size + thickness
    return [(0.0, outer, span, thickness / 2), (0.0, -outer, span, thickness / 2),
            (outer, 0.0, thickness / 2, span), (-outer, 0.0, thickness / 2, span)]


def walls_xml(boxes: list[tuple[float, float, float, float]], height: float) -> str:
    """MJCF box geoms for walls; they only collide with the agent (contype 0, conaffinity 1)."""
    return "\n".join(
        f'    <geom name="wall_{i}" type="box" pos="{x:g} {y:g} {height / 2:g}" '
        f'size="{hx:g} {hy:g} {height / 2:g}" contype="0" conaffinity="1" rgba="0.5 0.5 0.6 1"/>'
        for i, (x, y, hx, hy) in enumerate(boxes))


def slide_motors_xml(gear: float) -> str:
    """The point mass's x and y motors on its slide joints, ctrlrange [-1, 1] times `gear` newtons."""
    motors = "\n".join(f'    <motor name="force_{axis}" joint="slide_{axis}" gear="{gear:g}" ctrlrange="-1 1" '
                        f'ctrllimited="true"/>' for axis in ("x", "y"))
    return f"  <actuator>\n{motors}\n  </actuator>"


def point_mass_xml(boxes: list[tuple[float, float, float, float]], start: tuple[float, float]) -> str:
    """A 1 kg sphere on two damped slide joints with x/y motors; it touches only the walls."""
    return f"""<mujoco model="point_mass_maze">
  <option timestep="0.02" integrator="Euler" gravity="0 0 0"/>
  <worldbody>
    <geom name="floor" type="plane" size="10 10 0.1" contype="0" conaffinity="0" rgba="0.9 0.9 0.9 1"/>
{walls_xml(boxes, 0.5)}
    <body name="agent" pos="{start[0]:g} {start[1]:g} 0.15">
      <joint name="slide_x" type="slide" axis="1 0 0" damping="1"/>
      <joint name="slide_y" type="slide" axis="0 1 0" damping="1"/>
      <geom name="agent_geom" type="sphere" size="0.15" mass="1" contype="1" conaffinity="0"
            rgba="0.9 0.4 0.1 1"/>
    </body>
  </worldbody>
{slide_motors_xml(gear=1)}
</mujoco>
"""


def anchor_point_xml(boxes: list[tuple[float, float, float, float]], start: tuple[float, float]) -> str:
    """rllab-curriculum's point2.xml in its maze: RK4 at 0.02 s, no damping, a 0.1 m sphere of density 100.

    The motors take the policy's action a directly: rllab's `normalize` maps a onto the ctrlrange
    [-2, 2] as clip(2a, -2, 2), which is gear 2 on clip(a, -1, 1). The anchor's floor is left out:
    the sphere rests on it at distance 0 with no vertical joint, and a constant push moves the point
    the same with and without it (checked in MuJoCo 3). Walls are the anchor's 1 m high blocks.
    """
    return f"""<mujoco model="point_mass_maze11">
  <option timestep="0.02" integrator="RK4"/>
  <default>
    <joint limited="false" armature="0" damping="0"/>
    <geom condim="3" conaffinity="0" margin="0" friction="1 0.5 0.5" density="100"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="10 10 0.1" contype="0" conaffinity="0" rgba="0.9 0.9 0.9 1"/>
{walls_xml(boxes, 1.0)}
    <body name="agent" pos="{start[0]:g} {start[1]:g} 0">
      <joint name="slide_x" type="slide" axis="1 0 0"/>
      <joint name="slide_y" type="slide" axis="0 1 0"/>
      <geom name="agent_geom" type="sphere" size="0.1" pos="0 0 0.1" contype="1" conaffinity="0"
            rgba="0.9 0.4 0.1 1"/>
    </body>
  </worldbody>
{slide_motors_xml(gear=2)}
</mujoco>
"""


# rllab-curriculum's ant_target.xml start pose (its numeric init_qpos) after the free joint's x, y:
# torso 0.55 m high and upright, hips at 0, ankles at +-1 rad (inside their 30-70 degree ranges).
ANCHOR_ANT_POSE = (0.55, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0, -1.0, 0.0, 1.0)


def ant_xml(boxes: list[tuple[float, float, float, float]], start: tuple[float, float],
            option: str = 'integrator="implicitfast" timestep="0.01"', contact_defaults: str = "",
            start_pose: tuple[float, ...] | None = None) -> str:
    """The standard 8-actuator MuJoCo ant (rllab's and Gymnasium's ant.xml), plus walls.

    `option` is the model's <option> attributes, `contact_defaults` extra default geom attributes
    (solref, solimp) and `start_pose` the qpos after the torso's x, y, written as keyframe 0 (the
    pose `BatchedEnv` resets to); without it the ant starts at qpos0 (legs straight out).
    """
    legs = []
    # (body name, hip-to-knee direction, ankle axis, ankle range) as in Gymnasium's ant.xml
    for i, (name, sx, sy, axis, ankle_range) in enumerate((
            ("front_left_leg", 1, 1, "-1 1 0", "30 70"),
            ("front_right_leg", -1, 1, "1 1 0", "-70 -30"),
            ("back_leg", -1, -1, "-1 1 0", "-70 -30"),
            ("right_back_leg", 1, -1, "1 1 0", "30 70")), start=1):
        legs.append(f"""      <body name="{name}" pos="0 0 0">
        <geom fromto="0 0 0 {0.2 * sx:g} {0.2 * sy:g} 0" name="aux_{i}_geom" size="0.08" type="capsule"/>
        <body name="aux_{i}" pos="{0.2 * sx:g} {0.2 * sy:g} 0">
          <joint axis="0 0 1" name="hip_{i}" pos="0 0 0" range="-30 30" type="hinge"/>
          <geom fromto="0 0 0 {0.2 * sx:g} {0.2 * sy:g} 0" name="leg_{i}_geom" size="0.08" type="capsule"/>
          <body pos="{0.2 * sx:g} {0.2 * sy:g} 0">
            <joint axis="{axis}" name="ankle_{i}" pos="0 0 0" range="{ankle_range}" type="hinge"/>
            <geom fromto="0 0 0 {0.4 * sx:g} {0.4 * sy:g} 0" name="ankle_{i}_geom" size="0.08"
                  type="capsule"/>
          </body>
        </body>
      </body>""")
    legs_xml = "\n".join(legs)
    keyframe = ""
    if start_pose is not None:
        qpos = " ".join(f"{v:g}" for v in (*start, *start_pose))
        keyframe = f'  <keyframe>\n    <key name="start" qpos="{qpos}"/>\n  </keyframe>\n'

    # Gymnasium's actuator order: leg 4, leg 1, leg 2, leg 3 (hip then ankle).
    motors = "\n".join(
        f'    <motor ctrllimited="true" ctrlrange="-1 1" joint="{joint}_{leg}" gear="150"/>'
        for leg in (4, 1, 2, 3) for joint in ("hip", "ankle"))
    return f"""<mujoco model="ant_maze">
  <compiler angle="degree" inertiafromgeom="true"/>
  <option {option}/>
  <default>
    <joint armature="1" damping="1" limited="true"/>
    <geom conaffinity="0" condim="3" density="5.0" friction="1 0.5 0.5" margin="0.01" {contact_defaults}
          rgba="0.8 0.6 0.4 1"/>
  </default>
  <worldbody>
    <light directional="true" pos="0 0 5" dir="0 0 -1"/>
    <geom conaffinity="1" condim="3" name="floor" pos="0 0 0" rgba="0.8 0.9 0.8 1" size="40 40 40"
          type="plane"/>
{walls_xml(boxes, 1.0)}
    <body name="torso" pos="{start[0]:g} {start[1]:g} 0.75">
      <geom name="torso_geom" pos="0 0 0" size="0.25" type="sphere"/>
      <joint armature="0" damping="0" limited="false" margin="0.01" name="root" pos="0 0 0" type="free"/>
{legs_xml}
    </body>
  </worldbody>
  <actuator>
{motors}
  </actuator>
{keyframe}</mujoco>
"""


def point_mass_state(qpos: np.ndarray, qvel: np.ndarray, out: np.ndarray) -> None:
    """Point-mass state (positions, then velocities: x, y, vx, vy in 2-D) for a batch, written into out (B, 2n)."""
    count = qpos.shape[1]
    out[:, 0:count] = qpos
    out[:, count:2 * count] = qvel


def ant_state(qpos: np.ndarray, qvel: np.ndarray, out: np.ndarray) -> None:
    """Ant state, 41 dims for a batch, written into out (B, 41).

    rllab's AntEnv observation without its contact forces (the paper's 41-dim ant): qpos (15: torso
    position, torso quaternion w x y z, 8 joint angles), qvel (14), the torso's rotation matrix (9,
    row-major, from the quaternion) and the torso's position again (3, qpos[0:3]). rllab's last three
    are `get_body_com("torso")`, which is MuJoCo 1.31's `com_subtree`: the whole ant's centre of mass,
    0.02 m from the torso in x, y on average (0.07 m lower at the start pose); goals are reached by it
    there and by the torso here.
    """
    out[:, 0:15] = qpos
    out[:, 15:29] = qvel
    w, x, y, z = qpos[:, 3], qpos[:, 4], qpos[:, 5], qpos[:, 6]
    # Unit-quaternion rotation matrix (MuJoCo's mju_quat2Mat).
    out[:, 29] = 1 - 2 * (y * y + z * z)
    out[:, 30] = 2 * (x * y - w * z)
    out[:, 31] = 2 * (x * z + w * y)
    out[:, 32] = 2 * (x * y + w * z)
    out[:, 33] = 1 - 2 * (x * x + z * z)
    out[:, 34] = 2 * (y * z - w * x)
    out[:, 35] = 2 * (x * z - w * y)
    out[:, 36] = 2 * (y * z + w * x)
    out[:, 37] = 1 - 2 * (x * x + y * y)
    out[:, 38:41] = qpos[:, 0:3]


@dataclass(frozen=True)
class Task:
    """Everything about one goal-reaching task except the stepping.

    Goals are positions of the agent: (x, y) (the torso's for the ant), or the N coordinates of the
    N-dim point mass; observations are the agent's state followed by the goal.
    """

    name: str
    xml: str
    start: tuple[float, float]
    goal_low: tuple[float, float]
    goal_high: tuple[float, float]
    success_radius: float
    horizon: int
    samples_per_update: int
    frame_skip: int
    state_dim: int
    act_dim: int
    agent_state: Callable[[np.ndarray, np.ndarray, np.ndarray], None]
    # Noise added to the start pose at reset: uniform on qpos, Gaussian on qvel (Gymnasium style).
    qpos_noise: float
    qvel_noise: float
    # Torso height range outside which the ant is unhealthy and its episode terminates; None: always.
    healthy_z_range: tuple[float, float] | None = None
    maze: tuple[str, ...] | None = None
    cell_size: float = 1.0
    goal_dim: int = 2
    # rllab-curriculum's MANUAL_COLLISION: a step that ends with the agent's centre inside a wall cell
    # is undone (x, y restored, the velocity kept), on top of the walls' contacts.
    undo_wall_steps: bool = False
    # The wall boxes (centre x, y, half sizes) the model was built with: plots and figures draw them.
    walls: tuple[tuple[float, float, float, float], ...] = ()
    # Bumped when a task of the same name changes; bags log it (`env_revision`) so old ones still read.
    revision: int = 1
    # The N-dim point mass's feasible region: positions are clipped into this box after every step (and
    # velocities into +-velocity_limit), as rllab-curriculum's ndim_point env clips its state; goals
    # outside it are infeasible. None: no such box.
    feasible_low: tuple[float, ...] | None = None
    feasible_high: tuple[float, ...] | None = None
    velocity_limit: float | None = None

    @property
    def obs_dim(self) -> int:
        """Observation size: agent state followed by the goal."""
        return self.state_dim + self.goal_dim

    def in_bounds(self, goals: np.ndarray) -> np.ndarray:
        """(N,) bool: goals inside the goal-space bounds."""
        goals = np.asarray(goals, dtype=np.float64).reshape(-1, self.goal_dim)
        return np.all((goals >= self.goal_low) & (goals <= self.goal_high), axis=1)

    def is_feasible(self, goals: np.ndarray) -> np.ndarray:
        """(N,) bool: goals inside the bounds and in free space (not inside a wall cell)."""
        goals = np.asarray(goals, dtype=np.float64).reshape(-1, self.goal_dim)
        feasible = self.in_bounds(goals) & np.all(np.isfinite(goals), axis=1)
        if self.maze is not None:
            feasible &= maze_free_mask(self.maze, self.cell_size, goals)
        if self.feasible_low is not None:
            feasible &= np.all((goals >= self.feasible_low) & (goals <= self.feasible_high), axis=1)
        return feasible

    def sampling_box(self) -> tuple[np.ndarray, np.ndarray]:
        """The box feasible goals lie in: the goal bounds, cut to the feasible box where there is one."""
        low, high = np.asarray(self.goal_low, dtype=float), np.asarray(self.goal_high, dtype=float)
        if self.feasible_low is not None:
            low, high = np.maximum(low, self.feasible_low), np.minimum(high, self.feasible_high)
        return low, high

    def default_num_envs(self, horizon: int | None = None) -> int:
        """The sim's default copy count: one update's samples over the horizon, so a collect spans an episode."""
        return max(1, self.samples_per_update // (horizon or self.horizon))

    def coverage_grid(self, spacing: float = 0.5) -> np.ndarray:
        """(G, goal_dim) grid of feasible goals, cell-centred at `spacing` inside the goal bounds.

        Points sit at low + spacing/2 + k*spacing, so with 0.5 m spacing every 1 m (2 m) maze cell
        holds exactly 4 (16) points and none lies on a wall boundary. With a feasible box the grid
        covers that box only: each side in max(2, round(width / spacing)) equal cells, their centres
        (the N-dim point mass: 4 x 20 x 2^(N-2) points, 1,280 at N = 6, where a grid of the whole
        goal box would hold 20^N).
        """
        if self.feasible_low is not None:
            low, high = self.sampling_box()
            counts = self.coverage_axis_counts(spacing)
            axes = [lo + (np.arange(n) + 0.5) * (hi - lo) / n for lo, hi, n in zip(low, high, counts)]
            grid = np.stack(np.meshgrid(*axes, indexing="xy"), axis=-1).reshape(-1, self.goal_dim)
            return grid[self.is_feasible(grid)]
        axes = [np.arange(low + spacing / 2, high, spacing)
                for low, high in zip(self.goal_low, self.goal_high)]
        grid = np.stack(np.meshgrid(*axes, indexing="xy"), axis=-1).reshape(-1, self.goal_dim)
        return grid[self.is_feasible(grid)]

    def coverage_axis_counts(self, spacing: float) -> list[float]:
        """Points per axis of `coverage_grid(spacing)` (before its feasibility test), without building it."""
        low, high = self.sampling_box()
        if self.feasible_low is not None:
            return [max(2, int(round((hi - lo) / spacing))) for lo, hi in zip(low, high)]
        return [max(1.0, (hi - lo) / spacing) for lo, hi in zip(low, high)]

    def sample_feasible(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, goal_dim) goals uniform over the feasible goal space (rejection sampling in `sampling_box`)."""
        low, high = self.sampling_box()
        found: list[np.ndarray] = []
        count = 0
        while count < n:
            candidates = rng.uniform(low, high, size=(max(2 * (n - count), 16), self.goal_dim))
            candidates = candidates[self.is_feasible(candidates)]
            found.append(candidates)
            count += len(candidates)
        return np.concatenate(found)[:n]


def point_mass_multipath() -> Task:
    """The anchor's point-mass benchmark: rllab-curriculum's maze_id 11 with 2 m cells, start at the origin.

    As its `maze_gan.py` sets it up: goals in [-7, 7]^2 (goal_range 7 around (0, 0)), only the free
    cells feasible, terminal_eps 0.3, the point starting at rest at the origin (no reset noise), one
    0.02 s physics step per action; the horizon is the GOID paper's 400.
    """
    start = tuple(float(v) for v in maze_cell_centres(SPIRAL_MAZE, 2.0, "S")[0])
    return Task(
        name="point_mass_multipath",
        xml=anchor_point_xml(wall_boxes(SPIRAL_MAZE, 2.0), start),
        start=start, goal_low=(-7.0, -7.0), goal_high=(7.0, 7.0),
        success_radius=0.3, horizon=400, samples_per_update=20_000, frame_skip=1,
        state_dim=4, act_dim=2, agent_state=point_mass_state,
        qpos_noise=0.0, qvel_noise=0.0,
        maze=SPIRAL_MAZE, cell_size=2.0, undo_wall_steps=True, revision=2,
        walls=tuple(wall_boxes(SPIRAL_MAZE, 2.0)),
    )


def point_mass_cross() -> Task:
    """The project's first point-mass maze (the cross, 1 m cells), named point_mass_multipath before revision 2."""
    start = tuple(float(v) for v in maze_cell_centres(CROSS_MAZE, 1.0, "S")[0])
    free = maze_cell_centres(CROSS_MAZE, 1.0, FREE_CELLS)
    # Goal space: the bounding box of the free cells ([-3.5, 3.5]^2).
    low = tuple(float(v) for v in free.min(axis=0) - 0.5)
    high = tuple(float(v) for v in free.max(axis=0) + 0.5)
    return Task(
        name="point_mass_cross",
        xml=point_mass_xml(wall_boxes(CROSS_MAZE, 1.0), start),
        start=start, goal_low=low, goal_high=high,
        success_radius=0.3, horizon=400, samples_per_update=20_000, frame_skip=5,
        state_dim=4, act_dim=2, agent_state=point_mass_state,
        qpos_noise=0.1, qvel_noise=0.0,
        maze=CROSS_MAZE, cell_size=1.0, walls=tuple(wall_boxes(CROSS_MAZE, 1.0)),
    )


def anchor_ant_xml(boxes: list[tuple[float, float, float, float]], start: tuple[float, float],
                   integrator: str) -> str:
    """rllab-curriculum's ant (ant_target.xml): timestep 0.02 s, solref .02 1, solimp .8 .8 .01, its start pose."""
    return ant_xml(boxes, start, option=f'integrator="{integrator}" timestep="0.02"',
                   contact_defaults='solref=".02 1" solimp=".8 .8 .01"', start_pose=ANCHOR_ANT_POSE)


def anchor_ant_task(name: str, maze: tuple[str, ...] | None, integrator: str) -> Task:
    """An ant task as rllab-curriculum's maze_ant_gan.py and ant_gan.py set it up (docs/design.md §5).

    One 0.02 s physics step per action (rllab's MujocoEnv frame_skip 1, so a 500-step episode is 10 s),
    the anchor's start pose with no reset noise (its random_init_state is False), torso height kept in
    [0.3, 1.0], goals in [-5, 5]^2 reached within 1 m (the GOID paper's epsilon). The free ant has no
    walls, as the anchor's; the maze ant is maze_id 0's U of 2 m cells.
    """
    walls = wall_boxes(maze, 2.0) if maze is not None else []
    # The start cell's centre: (-2, -2) in the U, the origin in the free ant's open plane.
    start = tuple(float(v) for v in maze_cell_centres(maze, 2.0, "S")[0]) if maze is not None else (0.0, 0.0)
    return Task(
        name=name,
        xml=anchor_ant_xml(walls, start, integrator),
        start=start, goal_low=(-5.0, -5.0), goal_high=(5.0, 5.0),
        success_radius=1.0, horizon=500, samples_per_update=100_000, frame_skip=1,
        state_dim=41, act_dim=8, agent_state=ant_state,
        qpos_noise=0.0, qvel_noise=0.0, healthy_z_range=(0.3, 1.0),
        maze=maze, cell_size=2.0, walls=tuple(walls), revision=2,
    )


def free_ant() -> Task:
    """The anchor's free ant (ant_gan.py): no walls, goals anywhere in [-5, 5]^2."""
    return anchor_ant_task("free_ant", None, ANT_INTEGRATOR)


def maze_ant() -> Task:
    """The anchor's maze ant (maze_ant_gan.py, maze_id 0): the U of 2 m cells, free goals in [-5, 5]^2."""
    return anchor_ant_task("maze_ant", ANCHOR_U_MAZE, ANT_INTEGRATOR)


def free_ant_rk4() -> Task:
    """free_ant with the anchor's own integrator, RK4."""
    return anchor_ant_task("free_ant_rk4", None, "RK4")


def maze_ant_rk4() -> Task:
    """maze_ant with the anchor's own integrator, RK4."""
    return anchor_ant_task("maze_ant_rk4", ANCHOR_U_MAZE, "RK4")


def free_ant_20hz() -> Task:
    """The project's first free ant (Gymnasium's ant at 20 Hz in a walled square), named free_ant before revision 2.

    implicitfast 0.01 s x 5 per action (25 s episodes), qpos0 plus noise at reset, torso height kept
    in (0.2, 1.0), walls' inner faces at +-6 m.
    """
    walls = arena_boxes(6.0, 0.5)
    return Task(
        name="free_ant_20hz",
        xml=ant_xml(walls, (0.0, 0.0)),
        start=(0.0, 0.0), goal_low=(-5.0, -5.0), goal_high=(5.0, 5.0),
        success_radius=1.0, horizon=500, samples_per_update=100_000, frame_skip=5,
        state_dim=41, act_dim=8, agent_state=ant_state,
        qpos_noise=0.1, qvel_noise=0.1, healthy_z_range=(0.2, 1.0), walls=tuple(walls),
    )


def maze_ant_20hz() -> Task:
    """The project's first maze ant (Gymnasium's ant at 20 Hz in the U), named maze_ant before revision 2."""
    start = tuple(float(v) for v in maze_cell_centres(U_MAZE, 2.0, "S")[0])
    walls = wall_boxes(U_MAZE, 2.0)
    return Task(
        name="maze_ant_20hz",
        xml=ant_xml(walls, start),
        start=start, goal_low=(-5.0, -5.0), goal_high=(5.0, 5.0),
        success_radius=1.0, horizon=500, samples_per_update=100_000, frame_skip=5,
        state_dim=41, act_dim=8, agent_state=ant_state,
        qpos_noise=0.1, qvel_noise=0.1, healthy_z_range=(0.2, 1.0),
        maze=U_MAZE, cell_size=2.0, walls=tuple(walls),
    )


# rllab-curriculum's N-dim point mass (curriculum/envs/ndim_point/point_env.py with goal_point_nd_gan.py's
# variant): position bounds (1, 5, 0.3, ...), velocity bound 5, goals in [-5, 5]^N.
POINT_ND_GOAL_RANGE = 5.0
POINT_ND_VELOCITY_LIMIT = 5.0
POINT_ND_DIMS = (2, 3, 4, 5, 6)


def point_nd_box(dim: int) -> tuple[float, ...]:
    """Upper position bounds of the N-dim point mass: 1 on the first axis, 5 on the second, 0.3 on the rest."""
    return (1.0, POINT_ND_GOAL_RANGE) + (0.3,) * (dim - 2)


def point_nd_xml(dim: int) -> str:
    """N independent unit masses on one slide joint each (the N coordinates), pushed by motors of force 2a.

    MuJoCo's Euler at 0.02 s is the anchor's update (v += a dt, then p += v dt, with a = 2 x the action in
    [-1, 1]: rllab's normalize onto its action bound 2). Each coordinate has a body of its own, so the
    mass matrix is the identity for any N; the bodies sit 0.4 m apart in y only to be drawn, and touch
    nothing (no contacts, no gravity). `BatchedEnv` clips the state into the anchor's bounds.
    """
    bodies = "\n".join(
        f'    <body name="coordinate_{i}" pos="0 {0.4 * i:g} 0">\n'
        f'      <joint name="slide_{i}" type="slide" axis="1 0 0"/>\n'
        f'      <inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/>\n'
        f'      <geom name="coordinate_{i}_geom" type="sphere" size="0.05" contype="0" conaffinity="0" '
        f'rgba="0.9 0.4 0.1 1"/>\n'
        f'    </body>' for i in range(dim))
    motors = "\n".join(f'    <motor name="force_{i}" joint="slide_{i}" gear="2" ctrlrange="-1 1" ctrllimited="true"/>'
                        for i in range(dim))
    return f"""<mujoco model="point_nd{dim}">
  <option timestep="0.02" integrator="Euler" gravity="0 0 0"/>
  <worldbody>
{bodies}
  </worldbody>
  <actuator>
{motors}
  </actuator>
</mujoco>
"""


def point_nd(dim: int) -> Task:
    """GoalGAN's N-dim point mass: goals in [-5, 5]^N, feasible only in the box (1, 5, 0.3, ...), eps 0.3 sqrt(N/2).

    As the anchor's goal_point_nd_gan.py sets it up: horizon 200, 20,000 samples per update, the point
    starting at rest at the origin, success within terminal_eps = 0.3 sqrt(N / 2) (L2). The feasible
    goals fill a 2 x 10 x 0.6^(N-2) box of the 10^N goal box: 20 % at N = 2, 1.2 % at N = 3, 0.0003 % at N = 6.
    """
    high = point_nd_box(dim)
    return Task(
        name=f"point_nd{dim}",
        xml=point_nd_xml(dim),
        start=(0.0,) * dim, goal_low=(-POINT_ND_GOAL_RANGE,) * dim, goal_high=(POINT_ND_GOAL_RANGE,) * dim,
        success_radius=0.3 * float(np.sqrt(dim / 2)), horizon=200, samples_per_update=20_000, frame_skip=1,
        state_dim=2 * dim, act_dim=dim, agent_state=point_mass_state,
        qpos_noise=0.0, qvel_noise=0.0, goal_dim=dim,
        feasible_low=tuple(-v for v in high), feasible_high=high, velocity_limit=POINT_ND_VELOCITY_LIMIT,
    )


# The task registry: a task is chosen by one parameter (`env`).
TASKS: dict[str, Callable[[], Task]] = {
    "point_mass_multipath": point_mass_multipath,
    "point_mass_cross": point_mass_cross,
    "free_ant": free_ant,
    "maze_ant": maze_ant,
    "free_ant_rk4": free_ant_rk4,
    "maze_ant_rk4": maze_ant_rk4,
    "free_ant_20hz": free_ant_20hz,
    "maze_ant_20hz": maze_ant_20hz,
    **{f"point_nd{dim}": functools.partial(point_nd, dim) for dim in POINT_ND_DIMS},
}


# Bags of an older revision of a task name hold another task's runs: (name, revision) -> task now.
RENAMED_REVISIONS = {("point_mass_multipath", 1): "point_mass_cross",
                     ("free_ant", 1): "free_ant_20hz", ("maze_ant", 1): "maze_ant_20hz"}


def logged_task_name(name: str, revision: str | int | None) -> str:
    """The task a bag's runs used: its logged env name, unless that name's logged revision was renamed.

    Bags without an `env_revision` value were written at revision 1.
    """
    try:
        number = int(revision) if revision not in (None, "") else 1
    except (TypeError, ValueError):
        number = 1
    return RENAMED_REVISIONS.get((name, number), name)


def make_task(name: str) -> Task:
    """The task registered under `name`; raises KeyError naming the known tasks."""
    try:
        return TASKS[name]()
    except KeyError:
        raise KeyError(f"unknown env {name!r}; known: {', '.join(sorted(TASKS))}") from None

