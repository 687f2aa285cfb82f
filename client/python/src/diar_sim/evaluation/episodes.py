"""One evaluation episode: which maze2d maze an env name means, the episode's seeds, and its
record (return, first success, replans, path; AntMaze: its goal)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..mazes import MAZES

ENV_IDS = {spec.d4rl_env_id.removesuffix("-v1"): name for name, spec in MAZES.items()}  # maze2d-umaze -> umaze
REASONS = ("start", "horizon", "revaluation")


def maze_of(env: str) -> str:
    """``maze2d-umaze`` / ``maze2d-umaze-v1`` / ``umaze`` -> ``umaze``."""
    e = env.removesuffix("-v1")
    if e in ENV_IDS:
        return ENV_IDS[e]
    if e in MAZES:
        return e
    raise ValueError(f"unknown env {env!r}; choose one of {sorted(ENV_IDS)}")


def episode_seeds(seed: int, episode: int) -> tuple[int, int]:
    """(env reset seed, server episode seed) for episode ``episode`` of seed ``seed``."""
    w = np.random.SeedSequence([int(seed), int(episode)]).generate_state(3, dtype=np.uint32)
    return int(w[0]), int(w[1]) | (int(w[2]) << 32)


@dataclass
class Episode:
    """One episode's record: its seeds, summed reward ``ret``, ``steps`` taken, the first rewarded
    step, replan counts by reason, and (when plotted) the (x, y) path and replan points.
    ``goal``: the episode's own goal where the env draws one per reset (AntMaze), else None.
    ``tasks``: on kitchen, the subtasks completed, in the order they were done (else None)."""

    seed: int
    episode: int
    env_seed: int
    server_seed: int
    ret: float = 0.0
    steps: int = 0
    first_success_step: int | None = None
    replans: dict = field(default_factory=lambda: dict.fromkeys(REASONS, 0))
    positions: list = field(default_factory=list)
    replan_points: list = field(default_factory=list)
    episode_id: str = ""
    server_summary: dict | None = None
    goal: list | None = None
    tasks: list | None = None

    def note_completions(self, info) -> None:
        """Kitchen: appends the subtasks the env reports as completed on this step."""
        done = info.get("step_completions") if isinstance(info, dict) else None
        if done is not None:
            self.tasks = [*(self.tasks or []), *done]

    def record(self, t: int, pos, reason: str, reward: float, keep_path: bool) -> None:
        if reason != "none":
            self.replans[reason] = self.replans.get(reason, 0) + 1
            if keep_path:
                self.replan_points.append((t, reason))
        if keep_path:
            self.positions.append((float(pos[0]), float(pos[1])))
        self.ret += reward
        if reward > 0 and self.first_success_step is None:
            self.first_success_step = t
        self.steps += 1

    def first_reach_return(self, horizon: int) -> float:
        """The reference code's credit: ``horizon - k`` for the first rewarded step k, else 0.
        (On an env that terminates at the goal, AntMaze, ``steps - k`` is 1 for a reached episode:
        the credit is the success, as in the reference code's AntMaze loop.)"""
        return float(horizon - self.first_success_step) if self.first_success_step is not None else 0.0

    def held_fraction(self) -> float | None:
        """Fraction of the steps from the first arrival on that earned a reward (None if never)."""
        if self.first_success_step is None:
            return None
        return self.ret / (self.steps - self.first_success_step)

    def to_json(self, task) -> dict:
        """The result's record of the episode; ``task``: an :class:`~.tasks.EvalTask` or its name
        (``"umaze"``). AntMaze records add ``goal`` and have no held fraction (None: the episode
        ends on arrival)."""
        from .tasks import eval_task

        task = eval_task(task)
        d = {
            "seed": self.seed, "episode": self.episode, "env_seed": self.env_seed, "server_seed": self.server_seed,
            "episode_id": self.episode_id, "return": self.ret, "normalized_score": task.normalized_score(self.ret),
            "success": self.first_success_step is not None, "first_success_step": self.first_success_step,
            "first_reach_return": self.first_reach_return(self.steps),
            "held_fraction": None if task.terminates_at_goal else self.held_fraction(),
            "steps": self.steps, "replans": dict(self.replans), "server_summary": self.server_summary,
        }
        if self.goal is not None:
            d["goal"] = list(self.goal)
        if task.is_kitchen:
            d["tasks"] = list(self.tasks or [])
        return d
