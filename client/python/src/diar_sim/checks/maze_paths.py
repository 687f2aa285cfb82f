"""Maze grid geometry for the checks: which cell a point lies in, shortest paths between cells."""

from __future__ import annotations

import numpy as np


def cell_distances(grid: np.ndarray, goal_cell: tuple[int, int]) -> np.ndarray:
    """Shortest-path distance (4-neighbour moves) from every free cell to ``goal_cell``."""
    from collections import deque

    dist = np.full(grid.shape, np.inf)
    dist[goal_cell] = 0
    q = deque([goal_cell])
    while q:
        r, c = q.popleft()
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            rr, cc = r + dr, c + dc
            if 0 <= rr < grid.shape[0] and 0 <= cc < grid.shape[1] and grid[rr, cc] == 0 and dist[rr, cc] == np.inf:
                dist[rr, cc] = dist[r, c] + 1
                q.append((rr, cc))
    return dist


def cell_of(grid: np.ndarray, x, y) -> tuple:
    """The (row, column) of the grid cell holding world point(s) (x, y), clipped to the grid."""
    hgt, wid = grid.shape
    row = np.clip((hgt / 2 - np.asarray(y)).astype(int), 0, hgt - 1)
    col = np.clip((np.asarray(x) + wid / 2).astype(int), 0, wid - 1)
    return row, col


def goal_path_distances(spec) -> np.ndarray:
    """Shortest-path distance in cells from every free cell to the evaluation goal's cell: the
    cell of a maze2d :class:`~diar_sim.mazes.MazeSpec`'s evaluation goal, or the one G cell of an
    AntMaze evaluation map (:class:`~diar_sim.antmaze.maps.AntMazeMap`, whose goal is drawn per
    reset inside that cell)."""
    if hasattr(spec, "goal_cells"):  # AntMazeMap: 4 m cells in D4RL's frame, not maze2d's
        if len(spec.goal_cells) != 1:
            raise ValueError(f"map {spec.name!r}: needs exactly one G cell (an evaluation map)")
        return cell_distances(spec.grid, spec.goal_cells[0])
    goal = spec.eval_goal_xy()
    return cell_distances(spec.grid, tuple(int(i) for i in cell_of(spec.grid, goal[0], goal[1])))
