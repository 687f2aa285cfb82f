"""Trajectory figures for maze2d and AntMaze evaluations (matplotlib, the ``[plot]`` extra).

One PNG per episode, drawn like the DIAR paper's figures: the maze walls, the path the ball (or
the ant's torso) took, its start (blue) and the goal (red, with D4RL's 0.5 reward disc), and the
points where the policy re-planned, marked by reason (end of the H-step horizon, or Adaptive
Revaluation). maze2d: :func:`plot_episode` (PointMaze frame, 1 m cells); AntMaze:
:func:`plot_antmaze_episode` (D4RL's AntMaze frame, 4 m cells, the episode's own goal).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .mazes import REWARD_THRESHOLD, MazeSpec

#: marker style per replan reason.
REPLAN_STYLE = {
    "horizon": dict(marker="^", color="tab:orange", label="re-plan: horizon"),
    "revaluation": dict(marker="X", color="tab:green", label="re-plan: revaluation"),
}


def plot_episode(spec: MazeSpec, positions, replans, goal, path: str | Path, title: str = "") -> Path:
    """Writes one trajectory figure.

    Args:
        spec: the maze.
        positions: (T, 2) ball positions (x, y), the first being the start.
        replans: ``[(step, reason_name), ...]`` (reasons ``"start"``, ``"horizon"``,
            ``"revaluation"``); the marker is drawn at ``positions[step]``.
        goal: (x, y) of the goal.
        path: output PNG.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    pos = np.asarray(positions, dtype=np.float64)
    h, w = spec.height, spec.width
    fig, ax = plt.subplots(figsize=(0.55 * w + 0.6, 0.55 * h + 0.6), dpi=120)
    grid = spec.grid
    for i in range(h):
        for j in range(w):
            if grid[i, j]:
                cx, cy = spec.cell_center_xy((i, j))
                ax.add_patch(Rectangle((cx - 0.5, cy - 0.5), 1.0, 1.0, facecolor="0.35", edgecolor="0.25", lw=0.5))
    _draw_path(ax, pos, replans, goal, REWARD_THRESHOLD)
    ax.set_xlim(-w / 2, w / 2)
    ax.set_ylim(-h / 2, h / 2)
    return _finish(fig, ax, path, title)


def plot_antmaze_episode(maze, positions, replans, goal, path: str | Path, title: str = "") -> Path:
    """Writes one AntMaze trajectory figure (arguments as :func:`plot_episode`).

    Args:
        maze: the :class:`diar_sim.antmaze.maps.AntMazeMap` (the evaluation map).
        positions: (T, 2) torso positions (x, y) in D4RL's AntMaze frame, metres.
        goal: the episode's evaluation goal (drawn per reset), with its 0.5 m reward disc.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    from .antmaze.env import GOAL_RADIUS
    from .antmaze.maps import CELL_SIZE

    pos = np.asarray(positions, dtype=np.float64)
    x0, x1, y0, y1 = maze.extent()
    fig, ax = plt.subplots(figsize=(0.55 * maze.width + 0.6, 0.55 * maze.height + 0.6), dpi=120)
    for cell in maze.wall_cells:
        cx, cy = maze.cell_center(cell)
        ax.add_patch(Rectangle((cx - CELL_SIZE / 2, cy - CELL_SIZE / 2), CELL_SIZE, CELL_SIZE,
                               facecolor="0.35", edgecolor="0.25", lw=0.5))
    _draw_path(ax, pos, replans, goal, GOAL_RADIUS)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)  # D4RL's frame as it is: +y (the map's row index) points up
    return _finish(fig, ax, path, title)


def _draw_path(ax, pos: np.ndarray, replans, goal, radius: float) -> None:
    """The goal disc, the path, its re-plan markers, the start and the goal."""
    from matplotlib.patches import Circle

    ax.add_patch(Circle(tuple(goal), radius, facecolor=(1, 0, 0, 0.12), edgecolor="red", ls="--", lw=1))
    if len(pos):
        ax.plot(pos[:, 0], pos[:, 1], "-", color="0.15", lw=1.2, alpha=0.85, zorder=2, label="trajectory")
        for reason, style in REPLAN_STYLE.items():
            idx = [s for s, r in replans if r == reason and 0 <= s < len(pos)]
            if idx:
                ax.scatter(pos[idx, 0], pos[idx, 1], s=38, zorder=4, edgecolors="k", linewidths=0.4,
                           marker=style["marker"], color=style["color"], label=f"{style['label']} ({len(idx)})")
        ax.scatter([pos[0, 0]], [pos[0, 1]], s=90, color="tab:blue", edgecolors="k", zorder=5, label="start")
    ax.scatter([goal[0]], [goal[1]], s=160, marker="*", color="red", edgecolors="k", zorder=5, label="goal")


def _finish(fig, ax, path, title: str) -> Path:
    import matplotlib.pyplot as plt

    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=8)
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7, frameon=False)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path
