"""Maze layouts, D4RL constants and the coordinate frame shared by datasets and evaluation.

The frame
---------
Everything this package writes or returns (dataset observations, ``infos/goal``,
``infos/qpos``, the evaluation env's observations and goal) is in the **PointMaze frame** of
gymnasium-robotics (``PointMaze_*-v3``):

* the maze is centred on the origin, one cell is 1 x 1;
* ``x`` grows with the column index ``j``, ``y`` grows *against* the row index ``i``;
* the centre of cell ``(i, j)`` of an ``H x W`` map is ``x = j + 0.5 - W/2``, ``y = H/2 - i - 0.5``;
* the ball's ``qpos`` *is* ``(x, y)`` (its body sits at the origin), ``qvel`` is ``(vx, vy)``.

D4RL's maze2d used another frame. There ``qpos = (q_r, q_c)`` runs along (row, column) and the
ball's body is placed at world ``(1.2, 1.2)`` while the wall box of cell ``(i, j)`` is centred at
world ``(i + 1, j + 1)``. So D4RL's integer point ``(i, j)`` (its goal, reset and waypoint
locations) is **0.2 past the centre of cell (i, j)** in the +row and +column directions. The
conversion used here keeps D4RL's geometry exactly (same walls, same offsets)::

    x  =  q_c + 0.5 + 0.2 - W/2          q_r = H/2 - 0.5 - 0.2 - y
    y  =  H/2 - 0.5 - 0.2 - q_r          q_c = x - 0.5 - 0.2 + W/2
    vx =  v_c,   vy = -v_r

With it the fixed D4RL evaluation goals become (PointMaze frame):
umaze (1,1) -> (-0.8, 0.8); medium (6,6) -> (2.7, -2.7); large (7,9) -> (3.7, -3.2).
(The cell centres would be (-1, 1), (2.5, -2.5), (3.5, -3); set ``offset=0`` to get those.)
The physics is identical in both projects (D4RL's point.xml), so this is a rigid
motion of the D4RL world: positions rotate/reflect, distances are unchanged.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property

import numpy as np

#: D4RL's qpos origin lies 0.2 beyond the cell centre along +row and +column (see module doc).
D4RL_OFFSET = 0.2

#: Sparse reward radius of D4RL maze2d (gymnasium-robotics itself uses 0.45).
REWARD_THRESHOLD = 0.5


@dataclass(frozen=True)
class MazeSpec:
    """One D4RL maze2d-*-v1 task."""

    name: str
    d4rl_env_id: str
    gym_env_id: str
    rows: tuple[str, ...]  # D4RL's maze string, one entry per row: '#' wall, 'O' free, 'G' goal
    horizon: int  # D4RL max_episode_steps (also the generator's goal timeout)
    default_steps: int  # size of the released D4RL dataset
    ref_min_score: float
    ref_max_score: float

    @property
    def height(self) -> int:
        return len(self.rows)

    @property
    def width(self) -> int:
        return len(self.rows[0])

    @cached_property
    def grid(self) -> np.ndarray:
        """(H, W) int8 map, 1 = wall, 0 = free (gymnasium-robotics' convention)."""
        return np.array([[1 if ch == "#" else 0 for ch in row] for row in self.rows], dtype=np.int8)

    def maze_map(self) -> list[list[int]]:
        return self.grid.tolist()

    def maze_map_json(self) -> str:
        return json.dumps(self.maze_map())

    @cached_property
    def goal_cell(self) -> tuple[int, int]:
        cells = [(i, j) for i, row in enumerate(self.rows) for j, ch in enumerate(row) if ch == "G"]
        assert len(cells) == 1
        return cells[0]

    @cached_property
    def free_cells(self) -> tuple[tuple[int, int], ...]:
        """All non-wall cells (goal cell included), sorted by (row, col) as D4RL sorted them."""
        return tuple(sorted((i, j) for i, row in enumerate(self.rows) for j, ch in enumerate(row) if ch != "#"))

    # ---- frame conversion -------------------------------------------------------------------
    def d4rl_to_xy(self, q, offset: float = D4RL_OFFSET) -> np.ndarray:
        """D4RL position(s) (q_r, q_c) -> PointMaze (x, y). Works on (..., 2) arrays."""
        q = np.asarray(q, dtype=np.float64)
        x = q[..., 1] + 0.5 + offset - self.width / 2.0
        y = self.height / 2.0 - 0.5 - offset - q[..., 0]
        return np.stack([x, y], axis=-1)

    def xy_to_d4rl(self, xy, offset: float = D4RL_OFFSET) -> np.ndarray:
        """PointMaze (x, y) -> D4RL position(s) (q_r, q_c)."""
        xy = np.asarray(xy, dtype=np.float64)
        q_r = self.height / 2.0 - 0.5 - offset - xy[..., 1]
        q_c = xy[..., 0] - 0.5 - offset + self.width / 2.0
        return np.stack([q_r, q_c], axis=-1)

    @staticmethod
    def d4rl_vel_to_xy(v) -> np.ndarray:
        v = np.asarray(v, dtype=np.float64)
        return np.stack([v[..., 1], -v[..., 0]], axis=-1)

    @staticmethod
    def xy_vel_to_d4rl(v) -> np.ndarray:
        v = np.asarray(v, dtype=np.float64)
        return np.stack([-v[..., 1], v[..., 0]], axis=-1)

    def cell_center_xy(self, cell) -> np.ndarray:
        """Geometric centre of cell (i, j) in the PointMaze frame."""
        return self.d4rl_to_xy(cell, offset=0.0)

    def eval_goal_xy(self, offset: float = D4RL_OFFSET) -> np.ndarray:
        """The fixed maze2d-*-v1 goal (D4RL's 'G' point) in the PointMaze frame."""
        return self.d4rl_to_xy(self.goal_cell, offset=offset)


MAZES: dict[str, MazeSpec] = {
    "umaze": MazeSpec(
        name="umaze",
        d4rl_env_id="maze2d-umaze-v1",
        gym_env_id="PointMaze_UMaze-v3",
        rows=("#####", "#GOO#", "###O#", "#OOO#", "#####"),
        horizon=300,
        default_steps=1_000_000,
        ref_min_score=23.85,
        ref_max_score=161.86,
    ),
    "medium": MazeSpec(
        name="medium",
        d4rl_env_id="maze2d-medium-v1",
        gym_env_id="PointMaze_Medium-v3",
        rows=(
            "########",
            "#OO##OO#",
            "#OO#OOO#",
            "##OOO###",
            "#OO#OOO#",
            "#O#OO#O#",
            "#OOO#OG#",
            "########",
        ),
        horizon=600,
        default_steps=2_000_000,
        ref_min_score=13.13,
        ref_max_score=277.39,
    ),
    "large": MazeSpec(
        name="large",
        d4rl_env_id="maze2d-large-v1",
        gym_env_id="PointMaze_Large-v3",
        rows=(
            "############",
            "#OOOO#OOOOO#",
            "#O##O#O#O#O#",
            "#OOOOOO#OOO#",
            "#O####O###O#",
            "#OO#O#OOOOO#",
            "##O#O#O#O###",
            "#OO#OOO#OGO#",
            "############",
        ),
        horizon=800,
        default_steps=4_000_000,
        ref_min_score=6.7,
        ref_max_score=273.99,
    ),
}


def get_maze(name: str) -> MazeSpec:
    try:
        return MAZES[name]
    except KeyError:
        raise ValueError(f"unknown maze {name!r}; choose one of {sorted(MAZES)}") from None


def frame_description(spec: MazeSpec) -> str:
    g = spec.eval_goal_xy()
    return (
        "gymnasium-robotics PointMaze frame: origin at the maze centre, x along +column, y along -row, "
        f"cell (i,j) centre = (j+0.5-W/2, H/2-i-0.5) with H={spec.height}, W={spec.width}; "
        "obs = [x, y, vx, vy] = [qpos, qvel] of the ball. "
        f"D4RL (q_r, q_c) maps to (x, y) = (q_c+0.7-W/2, H/2-0.7-q_r) (D4RL's +{D4RL_OFFSET} qpos offset kept); "
        f"eval goal D4RL {spec.goal_cell} -> ({g[0]:.6g}, {g[1]:.6g})"
    )


def make_pointmaze(spec: MazeSpec, seed: int | None = None):
    """The gymnasium-robotics PointMaze env for this layout (continuing task, goal never moved by
    the env itself), reset once. Returns the unwrapped ``PointMazeEnv``."""
    from gymnasium_robotics.envs.maze import maps
    from gymnasium_robotics.envs.maze.point_maze import PointMazeEnv

    reference = {"umaze": maps.U_MAZE, "medium": maps.MEDIUM_MAZE, "large": maps.LARGE_MAZE}[spec.name]
    if [[int(v == 1) for v in row] for row in reference] != spec.maze_map():
        raise RuntimeError(f"gymnasium-robotics' map for {spec.name} differs from D4RL's")
    env = PointMazeEnv(maze_map=spec.maze_map(), reward_type="sparse", continuing_task=True, reset_target=False)
    env.reset(seed=seed)
    return env


def set_ball_state(env, qpos, qvel) -> None:
    """Put the ball at ``qpos``/``qvel`` (PointMaze frame) from a clean MuJoCo state."""
    import mujoco

    pe = env.point_env
    mujoco.mj_resetData(pe.model, pe.data)
    pe.set_state(np.asarray(qpos, dtype=np.float64), np.asarray(qvel, dtype=np.float64))


def set_marker(env, goal_xy) -> None:
    """Move PointMaze's goal (and its red marker site; no physical effect)."""
    env.goal = np.asarray(goal_xy, dtype=np.float64).copy()
    env.update_target_site_pos()
