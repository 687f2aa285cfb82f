"""``value-map``: V(x, y, v = 0) over the maze as a heat-map PNG (see :mod:`diar_sim.checks`)."""

from __future__ import annotations

import numpy as np

from ..mazes import get_maze
from ..model_np import Bundle
from .maze_paths import cell_of, goal_path_distances
from .ranks import spearman


def value_map(bundle_dir: str, maze: str, out: str, resolution: int | None = None) -> dict:
    """maze2d ``umaze`` / ``medium`` / ``large`` (V(x, y, v = 0), ``resolution`` points per 1 m
    cell, default 24), or AntMaze ``antmaze-umaze`` / ``antmaze-medium`` / ``antmaze-large``
    (:func:`.value_map_antmaze.value_map_antmaze`, per 4 m cell, default 8)."""
    from ..antmaze.tasks import is_antmaze_id
    from .value_map_antmaze import value_map_antmaze

    if is_antmaze_id(maze):
        return value_map_antmaze(bundle_dir, maze, out, 8 if resolution is None else resolution)
    resolution = 24 if resolution is None else resolution
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    b = Bundle(bundle_dir)
    spec = get_maze(maze)
    grid = spec.grid
    hgt, wid = grid.shape
    xs = np.linspace(-wid / 2, wid / 2, wid * resolution)
    ys = np.linspace(-hgt / 2, hgt / 2, hgt * resolution)
    xx, yy = np.meshgrid(xs, ys)
    states = np.stack([xx, yy, np.zeros_like(xx), np.zeros_like(xx)], axis=-1).reshape(-1, 4)
    v = b.value(b.normalize(states)).reshape(xx.shape)
    row, col = cell_of(grid, xx, yy)
    free = grid[row, col] == 0
    goal = spec.eval_goal_xy()
    vm = np.where(free, v, np.nan)
    # Does V rise toward the goal? Rank correlation, over free cells, of the cell's mean V with
    # minus its shortest-path distance (in cells) to the goal cell.
    geo = goal_path_distances(spec)
    cells = [(r, c) for r in range(hgt) for c in range(wid) if grid[r, c] == 0 and np.isfinite(geo[r, c])]
    cell_v = [np.nanmean(np.where((row == r) & (col == c), vm, np.nan)) for r, c in cells]
    corr = spearman(np.array(cell_v), -np.array([geo[r, c] for r, c in cells]))
    fig, ax = plt.subplots(figsize=(wid * 0.9, hgt * 0.9))
    im = ax.imshow(vm, origin="lower", extent=(xs[0], xs[-1], ys[0], ys[-1]), cmap="viridis")
    for r in range(hgt):
        for c in range(wid):
            if grid[r, c]:
                ax.add_patch(plt.Rectangle((c - wid / 2, hgt / 2 - r - 1), 1, 1, color="0.25"))
    ax.plot(goal[0], goal[1], "r*", markersize=16, label="goal")
    ax.set_title(f"V(x, y, v=0) — {b.manifest['name']} ({maze})")
    fig.colorbar(im, ax=ax, shrink=0.8)
    ax.legend(loc="upper right")
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return {
        "maze": maze,
        "out": out,
        "v_min": float(np.nanmin(vm)),
        "v_max": float(np.nanmax(vm)),
        "v_at_goal": float(b.value(b.normalize(np.array([goal[0], goal[1], 0.0, 0.0])))),
        "spearman_v_vs_negative_path_distance": corr,
        "cells": len(cells),
    }
