"""D4RL's data planner for AntMaze (the ``create_navigation_policy`` rule, fact sheet §1.7): every
step a BFS over the grid, on D4RL's floored cells, picks the next cell toward the goal; the
waypoint is that cell's centre + U(0, 1) per axis, re-drawn every step, or the exact goal when the
next cell is the goal's. Used by :mod:`diar_sim.antmaze.generate`.
"""

from __future__ import annotations

import numpy as np

from .maps import AntMazeMap, d4rl_xy_to_rowcol

WAYPOINT_NOISE = 1.0  # next cell's centre + U(0, 1) per axis
_NEIGHBOURS = ((0, -1), (0, 1), (1, 0), (-1, 0))  # left, right, down, up (D4RL's BFS order)


#: D4RL's ``_xy_to_rowcol`` (floored cells, coordinates clamped at >= 0).
d4rl_cell = d4rl_xy_to_rowcol


def bfs_next_cell(grid: np.ndarray, current: tuple[int, int], target: tuple[int, int]):
    """The cell after ``current`` on a shortest 4-connected path to ``target`` over the non-wall
    cells of ``grid`` (1 = wall), searched from ``target`` layer by layer with neighbours in
    D4RL's order (left, right, down, up): the first searched cell adjacent to ``current``.
    ``target`` when ``current == target``; ``None`` when no path exists. ``current`` itself may
    be a wall (it is never entered, only looked for)."""
    if current == target:
        return target
    h, w = grid.shape
    seen = {target}
    layer = [target]
    while layer:
        nxt = []
        for c in layer:
            for di, dj in _NEIGHBOURS:
                n = (c[0] + di, c[1] + dj)
                if n == current:
                    return c
                if 0 <= n[0] < h and 0 <= n[1] < w and not grid[n] and n not in seen:
                    seen.add(n)
                    nxt.append(n)
        layer = nxt
    return None


class Navigator:
    """D4RL's waypoint rule on a map (module doc), with a cache of BFS answers."""

    def __init__(self, maze: AntMazeMap):
        self.maze, self.grid = maze, maze.grid
        self._cache: dict = {}
        self.fallback_steps = 0

    def _next(self, cur, tgt):
        key = (cur, tgt)
        if key not in self._cache:
            self._cache[key] = bfs_next_cell(self.grid, cur, tgt)
        return self._cache[key]

    def waypoint(self, xy, goal, rng: np.random.Generator) -> np.ndarray:
        h, w = self.grid.shape
        i, j = d4rl_cell(xy)
        cur = (min(i, h - 1), min(j, w - 1))
        tgt = d4rl_cell(goal)
        nxt = self._next(cur, tgt)
        if nxt is None:  # D4RL raises here (module doc); use the geometric cell for this step
            self.fallback_steps += 1
            nxt = self._next(self.maze.xy_to_cell(xy), tgt)
            if nxt is None:
                return np.asarray(goal, dtype=np.float64)
        if nxt == tgt:
            return np.asarray(goal, dtype=np.float64)
        return self.maze.cell_center(nxt) + rng.uniform(0.0, WAYPOINT_NOISE, size=2)


