"""``value-map`` for AntMaze bundles (29-dim observations): V over the maze as a heat-map PNG.

The states are the ant's nominal standing pose (:class:`diar_sim.antmaze.env.AntMazeEnv`'s
``init_qpos`` = ``model.qpos0``, zero velocities) with the torso x, y moved to points of a grid
over the map (``resolution`` x ``resolution`` points per 4 m cell, at sub-cell centres), in D4RL's
frame (:mod:`diar_sim.antmaze.maps`). The observation is the env's: ``qpos[:15] ++ qvel[:14]``.

The evaluation goal is drawn per reset (G cell centre + U(0, 1) + U(0, 0.5) per axis, clamped at
>= 0); the figure marks the square those draws fall in and their mean, the point where
``v_at_goal`` is taken. Path distances are in cells, to the evaluation map's G cell.
"""

from __future__ import annotations

import numpy as np

from ..antmaze.maps import CELL_SIZE, MAZE_MAPS, AntMazeMap, get_map
from ..antmaze.tasks import get_task, is_antmaze_id
from ..model_np import Bundle
from .maze_paths import goal_path_distances
from .ranks import spearman

#: ``--maze`` values of the AntMaze maps (a D4RL task id such as ``antmaze-umaze-diverse-v2`` is
#: also accepted by :func:`antmaze_map`).
ANTMAZE_MAZES = tuple(f"antmaze-{size}" for size in MAZE_MAPS)


def antmaze_map(maze: str) -> AntMazeMap:
    """The evaluation map of ``antmaze-{umaze,medium,large}`` or of a D4RL task id."""
    name = str(maze).split("/")[-1]
    size = name.removeprefix("antmaze-")
    return get_map(size if size in MAZE_MAPS else get_task(name).maze)


def goal_region(maze: AntMazeMap) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lowest, highest, mean) (x, y) of the evaluation goal's draws
    (:func:`diar_sim.antmaze.env.sample_goal`; every G cell centre is at x, y >= 0)."""
    from ..antmaze.env import GOAL_NOISE_1, GOAL_NOISE_2  # MuJoCo is imported only when needed

    (cell,) = maze.goal_cells
    centre = maze.cell_center(cell)
    hi = np.maximum(centre + GOAL_NOISE_1 + GOAL_NOISE_2, 0.0)
    return np.maximum(centre, 0.0), hi, np.maximum(centre + (GOAL_NOISE_1 + GOAL_NOISE_2) / 2, 0.0)


def standing_states(env, xy) -> np.ndarray:
    """(..., 2) torso positions -> (..., 29) observations of the standing ant there at rest, as
    ``env.set_state(qpos, 0)`` then ``env._obs()`` give them (``env``: an
    :class:`~diar_sim.antmaze.env.AntMazeEnv`, for its ``init_qpos`` and ``init_qvel``)."""
    xy = np.asarray(xy, dtype=np.float64)
    qpos = np.broadcast_to(env.init_qpos, xy.shape[:-1] + env.init_qpos.shape).copy()
    qpos[..., :2] = xy
    qvel = np.broadcast_to(env.init_qvel, xy.shape[:-1] + env.init_qvel.shape)
    return np.concatenate([qpos[..., :15], qvel[..., :14]], axis=-1)


def cell_grid(maze: AntMazeMap, resolution: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grid points over the whole map: (xy (R, C, 2), row (R, C), col (R, C)) with R = H res and
    C = W res; image row r lies in map row r // res (y grows with the map's row index)."""
    row, col = np.meshgrid(np.arange(maze.height * resolution) // resolution,
                           np.arange(maze.width * resolution) // resolution, indexing="ij")
    off = ((np.arange(resolution) + 0.5) / resolution - 0.5) * CELL_SIZE
    ox, oy = np.meshgrid(np.tile(off, maze.width), np.tile(off, maze.height))
    xy = maze.cell_center(np.stack([row, col], axis=-1)) + np.stack([ox, oy], axis=-1)
    return xy, row, col


def value_map_antmaze(bundle_dir: str, maze: str, out: str, resolution: int = 8) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    from ..antmaze.env import GOAL_RADIUS, AntMazeEnv

    b = Bundle(bundle_dir)
    if int(b.manifest["obs_dim"]) != 29:
        raise ValueError(f"{maze}: needs an AntMaze bundle (29-dim observations), "
                         f"{b.manifest['name']!r} has {b.manifest['obs_dim']}")
    amap = antmaze_map(maze)
    env = AntMazeEnv(amap)
    xy, row, col = cell_grid(amap, resolution)
    v = b.value(b.normalize(standing_states(env, xy)))
    vm = np.where(amap.grid[row, col] == 0, v, np.nan)
    goal_lo, goal_hi, goal = goal_region(amap)
    # Does V rise toward the goal? Rank correlation, over reachable free cells, of the cell's
    # mean V with minus its shortest-path distance (in cells) to the goal cell.
    geo = goal_path_distances(amap)
    cells = [c for c in amap.open_cells if np.isfinite(geo[c])]
    cell_v = [float(np.mean(vm[(row == i) & (col == j)])) for i, j in cells]
    corr = spearman(np.array(cell_v), -np.array([geo[c] for c in cells]))

    x0, x1, y0, y1 = amap.extent()
    fig, ax = plt.subplots(figsize=(0.55 * amap.width + 1.6, 0.55 * amap.height + 0.6), dpi=120)
    im = ax.imshow(vm, origin="lower", extent=(x0, x1, y0, y1), cmap="viridis", interpolation="nearest")
    for cell in amap.wall_cells:
        cx, cy = amap.cell_center(cell)
        ax.add_patch(Rectangle((cx - CELL_SIZE / 2, cy - CELL_SIZE / 2), CELL_SIZE, CELL_SIZE,
                               facecolor="0.35", edgecolor="0.25", lw=0.5))
    ax.add_patch(Rectangle(tuple(goal_lo), *(goal_hi - goal_lo), fill=False, edgecolor="red", ls=":", lw=1,
                           label="goal draws"))
    ax.add_patch(Circle(tuple(goal), GOAL_RADIUS, facecolor=(1, 0, 0, 0.12), edgecolor="red", ls="--", lw=1))
    ax.scatter([goal[0]], [goal[1]], s=160, marker="*", color="red", edgecolors="k", zorder=5, label="goal (mean)")
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)  # D4RL's frame as it is: +y (the map's row index) points up
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"V(standing ant at x, y, at rest) — {b.manifest['name']} ({maze}, {amap.name})", fontsize=8)
    fig.colorbar(im, ax=ax, shrink=0.8)
    ax.legend(loc="upper left", bbox_to_anchor=(1.25, 1.0), fontsize=7, frameon=False)
    fig.savefig(out, bbox_inches="tight")
    plt.close(fig)
    return {
        "maze": maze,
        "map": amap.name,
        "out": out,
        "v_min": float(np.nanmin(vm)),
        "v_max": float(np.nanmax(vm)),
        "v_at_goal": float(b.value(b.normalize(standing_states(env, goal)))),
        "spearman_v_vs_negative_path_distance": corr,
        "cells": len(cells),
    }
