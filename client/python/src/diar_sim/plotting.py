"""Trajectory figures for maze2d evaluations (matplotlib, the ``[plot]`` extra).

One PNG per episode, drawn like the DIAR paper's figures: the maze walls, the path the ball took,
its start (blue) and the goal (red, with D4RL's 0.5 reward disc), and the points where the
policy re-planned, marked by reason (end of the H-step horizon, or Adaptive Revaluation).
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
    from matplotlib.patches import Circle, Rectangle

    pos = np.asarray(positions, dtype=np.float64)
    h, w = spec.height, spec.width
    fig, ax = plt.subplots(figsize=(0.55 * w + 0.6, 0.55 * h + 0.6), dpi=120)
    grid = spec.grid
    for i in range(h):
        for j in range(w):
            if grid[i, j]:
                cx, cy = spec.cell_center_xy((i, j))
                ax.add_patch(Rectangle((cx - 0.5, cy - 0.5), 1.0, 1.0, facecolor="0.35", edgecolor="0.25", lw=0.5))
    ax.add_patch(Circle(tuple(goal), REWARD_THRESHOLD, facecolor=(1, 0, 0, 0.12), edgecolor="red", ls="--", lw=1))
    if len(pos):
        ax.plot(pos[:, 0], pos[:, 1], "-", color="0.15", lw=1.2, alpha=0.85, zorder=2, label="trajectory")
        for reason, style in REPLAN_STYLE.items():
            idx = [s for s, r in replans if r == reason and 0 <= s < len(pos)]
            if idx:
                ax.scatter(pos[idx, 0], pos[idx, 1], s=38, zorder=4, edgecolors="k", linewidths=0.4,
                           marker=style["marker"], color=style["color"], label=f"{style['label']} ({len(idx)})")
        ax.scatter([pos[0, 0]], [pos[0, 1]], s=90, color="tab:blue", edgecolors="k", zorder=5, label="start")
    ax.scatter([goal[0]], [goal[1]], s=160, marker="*", color="red", edgecolors="k", zorder=5, label="goal")
    ax.set_xlim(-w / 2, w / 2)
    ax.set_ylim(-h / 2, h / 2)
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
