"""D4RL's maze2d waypoint controller, re-implemented for the PointMaze frame.

Behaviour follows ``d4rl/pointmaze/waypoint_controller.py`` and ``q_iteration.py``:

* Planning happens in D4RL's integer grid: tabular Q-iteration (50 sweeps, discount 0.99,
  reward 1 in the target cell, deterministic moves NOOP / col-1 / col+1 / row-1 / row+1 in that
  order, blocked moves stay put), then a greedy roll-out of at most 100 cells. Ties go to the
  first action in that order, as ``np.argmax`` did in D4RL. Q tables are cached per target cell.
* Each intermediate waypoint is the next cell's D4RL integer point minus ``U(0,1) * 0.2`` per
  axis (in D4RL's (row, col) axes); the last waypoint is the target cell's integer point, exact.
* The controller re-plans only when the *gridified* target (rounded D4RL coordinates) changes,
  and it steers to that integer point, not to the jittered target itself.
* PD law ``a = 10 * (waypoint - pos) - 1 * vel``, clipped to [-1, 1].
* Waypoint advance / goal solved: distance < 0.1 and displacement since the previous call < 0.1.

Positions handed in and actions handed out are in the PointMaze frame (see ``mazes``). The PD law
and the per-axis clip commute with the frame change (a signed axis permutation).
"""

from __future__ import annotations

import numpy as np

from .mazes import MazeSpec

# D4RL GridEnv action order: NOOP, UP (col-1), DOWN (col+1), LEFT (row-1), RIGHT (row+1)
_MOVES = ((0, 0), (0, -1), (0, 1), (-1, 0), (1, 0))


class GridPlanner:
    """Q-iteration shortest paths on the maze grid, D4RL semantics."""

    def __init__(self, spec: MazeSpec, iterations: int = 50, discount: float = 0.99, max_len: int = 100):
        self.spec = spec
        self.iterations, self.discount, self.max_len = iterations, discount, max_len
        h, w = spec.height, spec.width
        grid = spec.grid
        nxt = np.empty((h * w, len(_MOVES)), dtype=np.int64)
        for i in range(h):
            for j in range(w):
                for a, (di, dj) in enumerate(_MOVES):
                    ni, nj = i + di, j + dj
                    if 0 <= ni < h and 0 <= nj < w and grid[ni, nj] != 1:
                        nxt[i * w + j, a] = ni * w + nj
                    else:
                        nxt[i * w + j, a] = i * w + j
        self._next = nxt
        self._q_cache: dict[tuple[int, int], np.ndarray] = {}

    def q_values(self, target: tuple[int, int]) -> np.ndarray:
        q = self._q_cache.get(target)
        if q is None:
            w = self.spec.width
            reward = np.zeros(self._next.shape[0])
            reward[target[0] * w + target[1]] = 1.0
            q = np.zeros(self._next.shape)
            for _ in range(self.iterations):
                v = q.max(axis=1)
                q = reward[:, None] + self.discount * v[self._next]
            self._q_cache[target] = q
        return q

    def cells(self, start: tuple[int, int], target: tuple[int, int]) -> list[tuple[int, int]]:
        """Cells visited after ``start`` by the greedy roll-out (ends with ``target`` if reached)."""
        w = self.spec.width
        q = self.q_values(target)
        s, goal = start[0] * w + start[1], target[0] * w + target[1]
        out = []
        for _ in range(self.max_len):
            s = int(self._next[s, int(np.argmax(q[s]))])
            out.append(divmod(s, w))
            if s == goal:
                break
        return out


class WaypointController:
    """Stateful waypoint PD controller (one instance per continuous run, as in D4RL)."""

    def __init__(
        self,
        spec: MazeSpec,
        rng: np.random.Generator,
        p_gain: float = 10.0,
        d_gain: float = -1.0,
        solve_thresh: float = 0.1,
        vel_thresh: float = 0.1,
        waypoint_jitter: float = 0.2,
    ):
        self.spec, self.rng = spec, rng
        self.planner = GridPlanner(spec)
        self.p_gain, self.d_gain = p_gain, d_gain
        self.solve_thresh, self.vel_thresh = solve_thresh, vel_thresh
        self.waypoint_jitter = waypoint_jitter
        self.target_cell: tuple[int, int] | None = None  # D4RL starts with a target that matches no cell
        self.target_xy = np.zeros(2)
        self.waypoints: list[np.ndarray] = []
        self.idx = 0
        self.prev_loc = np.zeros(2)

    # D4RL: gridify_state = (int(round(q_r)), int(round(q_c)))
    def gridify(self, xy) -> tuple[int, int]:
        q = self.spec.xy_to_d4rl(xy)
        i, j = int(round(float(q[0]))), int(round(float(q[1])))
        return (min(max(i, 0), self.spec.height - 1), min(max(j, 0), self.spec.width - 1))

    def plan(self, location, target_cell: tuple[int, int]) -> None:
        start = self.gridify(location)
        wps = []
        for cell in self.planner.cells(start, target_cell):
            q = np.array(cell, dtype=np.float64)
            if cell != target_cell:
                q = q - self.rng.uniform(size=2) * self.waypoint_jitter
            wps.append(self.spec.d4rl_to_xy(q))
        self.waypoints, self.idx = wps, 0
        self.prev_loc = self.spec.d4rl_to_xy(start)
        self.target_cell = target_cell
        self.target_xy = self.spec.d4rl_to_xy(target_cell)

    def get_action(self, location, velocity, target) -> tuple[np.ndarray, bool]:
        """D4RL ``get_action``: returns (clipped action, solved)."""
        location = np.asarray(location, dtype=np.float64)
        cell = self.gridify(target)
        if cell != self.target_cell:
            self.plan(location, cell)
        dist = float(np.linalg.norm(location - self.target_xy))
        moved = float(np.linalg.norm(self.prev_loc - location))
        unsolved = dist >= self.solve_thresh or moved >= self.vel_thresh
        wp = self.waypoints[self.idx] if unsolved else self.target_xy
        action = self.p_gain * (wp - location) + self.d_gain * np.asarray(velocity, dtype=np.float64)
        if unsolved and moved < self.vel_thresh and float(np.linalg.norm(location - wp)) < self.solve_thresh:
            self.idx = min(self.idx + 1, len(self.waypoints) - 1)
        self.prev_loc = location.copy()
        return np.clip(action, -1.0, 1.0), not unsolved

    # ---- checkpointing (JSON-safe; Python floats round-trip float64 exactly) -----------------
    def state_dict(self) -> dict:
        return {
            "target_cell": None if self.target_cell is None else list(self.target_cell),
            "target_xy": self.target_xy.tolist(),
            "waypoints": [w.tolist() for w in self.waypoints],
            "idx": self.idx,
            "prev_loc": self.prev_loc.tolist(),
        }

    def load_state_dict(self, d: dict) -> None:
        self.target_cell = None if d["target_cell"] is None else tuple(d["target_cell"])
        self.target_xy = np.array(d["target_xy"], dtype=np.float64)
        self.waypoints = [np.array(w, dtype=np.float64) for w in d["waypoints"]]
        self.idx = int(d["idx"])
        self.prev_loc = np.array(d["prev_loc"], dtype=np.float64)
