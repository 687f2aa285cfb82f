"""Top-down figure of an antmaze dataset (matplotlib, the ``[plot]`` extra), like the D4RL
paper's: the maze walls, a few dozen episodes' torso paths (one colour each, a dot at the start,
a star at the episode's commanded goal) and the evaluation goal with its 0.5 m reward disc."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .env import GOAL_RADIUS
from .maps import CELL_SIZE, AntMazeMap


def episode_bounds(timeouts: np.ndarray) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` row ranges of the episodes (each ending at a timeout; a trailing
    unfinished episode is included)."""
    ends = np.flatnonzero(timeouts) + 1
    starts = np.concatenate([[0], ends])
    stops = np.concatenate([ends, [len(timeouts)]])
    return [(int(a), int(b)) for a, b in zip(starts, stops) if b > a]


def plot_dataset(path, out, episodes: int = 40, seed: int = 0, title: str | None = None) -> Path:
    """Writes the figure of the file ``path`` (from :mod:`diar_sim.antmaze.generate`) to ``out``;
    ``episodes`` complete episodes drawn without replacement with a ``seed``-ed RNG."""
    import h5py
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    with h5py.File(path, "r") as f:
        timeouts = f["timeouts"][:]
        xy = f["observations"][:, :2]
        goals = f["infos/goal"][:]
        post_xy = f["infos/qpos"][:, :2]
        a = f.attrs
        maze = AntMazeMap(str(a["generation_map"]), tuple(json.loads(a["generation_map_rows"])))
        eval_goal = np.asarray(a["eval_goal"])
        env_id = str(a["env_id"])
        reach = float(a["goal_reach_rate"])
        rfrac = float(a["reward_fraction"])
    eps = [(s, e) for s, e in episode_bounds(timeouts) if timeouts[e - 1]]
    rng = np.random.default_rng(seed)
    pick = sorted(rng.choice(len(eps), size=min(episodes, len(eps)), replace=False))

    x0, x1, y0, y1 = maze.extent()
    fig, ax = plt.subplots(figsize=(max(0.6 * maze.width + 1.0, 5.2), max(0.6 * maze.height + 1.0, 5.0)), dpi=130)
    for i, j in maze.wall_cells:
        cx, cy = maze.cell_center((i, j))
        ax.add_patch(Rectangle((cx - CELL_SIZE / 2, cy - CELL_SIZE / 2), CELL_SIZE, CELL_SIZE, facecolor="0.35",
                               edgecolor="0.25", lw=0.5))
    for i, j in maze.goal_cells:  # the generation map's G cells
        cx, cy = maze.cell_center((i, j))
        ax.add_patch(Rectangle((cx - CELL_SIZE / 2, cy - CELL_SIZE / 2), CELL_SIZE, CELL_SIZE, facecolor=(1, 0.85, 0.3, 0.25),
                               edgecolor="none"))
    cmap = plt.get_cmap("turbo")
    for n, k in enumerate(pick):
        s, e = eps[k]
        path_xy = np.concatenate([xy[s:e], post_xy[e - 1:e]])
        c = cmap(n / max(len(pick) - 1, 1))
        ax.plot(path_xy[:, 0], path_xy[:, 1], "-", color=c, lw=0.8, alpha=0.8, zorder=2)
        ax.scatter([path_xy[0, 0]], [path_xy[0, 1]], s=14, color=c, edgecolors="k", linewidths=0.3, zorder=3)
        ax.scatter([goals[s, 0]], [goals[s, 1]], s=40, marker="*", color=c, edgecolors="k", linewidths=0.3, zorder=4)
    ax.add_patch(Circle(tuple(eval_goal), GOAL_RADIUS, facecolor=(1, 0, 0, 0.25), edgecolor="red", lw=1.0, zorder=5))
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or f"{env_id}: {len(pick)} of {len(eps)} episodes\n"
                 f"goal reached in {100 * reach:.0f}% of episodes; reward 1 on {100 * rfrac:.2f}% of rows", fontsize=8)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out
