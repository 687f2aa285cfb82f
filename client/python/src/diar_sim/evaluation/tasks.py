"""What ``diar-eval`` needs to know about an evaluation env: an :class:`EvalTask`.

Three families, one description each:

* **maze2d** (``maze2d-{umaze,medium,large}[-v1]``, :mod:`diar_sim.envs`): fixed goal, never
  terminates, 300 / 600 / 800 steps, return = steps within 0.5 of the goal, normalised with
  D4RL's reference scores; 4-dim observations, 2-dim actions.
* **antmaze** (``antmaze-{umaze,umaze-diverse,medium-play,medium-diverse,large-play,
  large-diverse}[-v2]``, :mod:`diar_sim.antmaze.env`): fixed start, the evaluation goal drawn
  from the env's seeded RNG at every reset, **terminates** on reaching it, 700 / 1000 steps,
  return 0 or 1 with reference scores 0 / 1, so the score is 100 x the success rate; 29-dim
  observations, 8-dim actions.

* **kitchen** (``kitchen-{complete,partial,mixed}[-v0]``, :mod:`diar_sim.kitchen.env`): D4RL's fixed
  reset, four target subtasks in any order, each paying 1 once, **terminates** when all four are
  done, 280 steps, reference scores 0 / 4, so the score is 25 x the tasks completed; 60-dim
  observations, 9-dim actions. The reference code's kitchen loop (LDCQ
  eval/plan_skills_diffusion_franka.py) reports the same number (sum of rewards / episodes x 25),
  so the first-reach score is the D4RL score here too.

The runner, the scores, the report and the plots read only this description, so maze2d's
behaviour and result JSON are those of the maze2d-only ``diar-eval`` it replaced.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

#: What the reference code's first-reach rule gives on AntMaze (said in the report and the JSON).
ANTMAZE_FIRST_REACH = (
    "AntMaze: the reference code's loop (LDCQ eval/plan_skills_diffusion.py) scores an episode by its "
    "reward at termination (done on reaching the goal), i.e. success 0/1, and reports the success %; "
    "with termination at the goal the T - k credit is also 1 for every reached episode. So the first-reach "
    "score IS the D4RL score (100 x success rate), not a second number; held fraction does not apply."
)


KITCHEN_FIRST_REACH = (
    "Kitchen: the reference code's loop (LDCQ eval/plan_skills_diffusion_franka.py) reports the sum of the "
    "env's rewards over episodes x 25, each task paying once and the episode ending when all four are done: "
    "that is D4RL's normalised score, so the first-reach score IS the D4RL score, not a second number."
)


@dataclass(frozen=True)
class EvalTask:
    """One evaluation env as ``diar-eval`` runs it.

    ``name`` keys the result (its ``"maze"`` field, the plot file names, :func:`eval_task`):
    ``"umaze"`` for maze2d-umaze-v1 (as before), ``"antmaze-umaze-diverse"`` for AntMaze.
    """

    family: str  # "maze2d" | "antmaze" | "kitchen"
    name: str
    env_id: str  # the D4RL id: "maze2d-umaze-v1", "antmaze-umaze-diverse-v2"
    gym_id: str  # the registered gymnasium id ("diar_sim/<env_id>"), TimeLimit included
    horizon: int  # D4RL max_episode_steps
    obs_dim: int
    act_dim: int
    terminates_at_goal: bool
    ref_min_score: float
    ref_max_score: float
    maze: str  # the layout: "umaze" | "medium" | "large" ("" for kitchen)

    @property
    def is_antmaze(self) -> bool:
        return self.family == "antmaze"

    @property
    def is_kitchen(self) -> bool:
        return self.family == "kitchen"

    def first_reach_credit(self, episode: dict) -> float:
        """An episode's first-reach return: the reference code's T - k from the first reward
        (maze2d; 1 for a reached AntMaze episode, which ends there), or on kitchen the return
        itself (its loop sums the once-paid task rewards)."""
        if self.is_kitchen:
            return float(episode["return"])
        k = episode["first_success_step"]
        return float(episode["steps"] - k) if k is not None else 0.0

    def normalized_score(self, ret: float) -> float:
        """D4RL normalisation in percent: 100 (ret - ref_min) / (ref_max - ref_min)."""
        return 100.0 * (ret - self.ref_min_score) / (self.ref_max_score - self.ref_min_score)

    def episode_goal(self, info: dict):
        """The goal of an episode from its reset ``info``: AntMaze draws one per reset (returned as
        [x, y]); maze2d's is fixed (None: :meth:`plot_goal` knows it)."""
        if self.is_antmaze:
            return [float(v) for v in info["goal"]]
        return None

    def plot_goal(self, episode_goal):
        if self.is_antmaze:
            return episode_goal
        from ..mazes import get_maze

        return get_maze(self.maze).eval_goal_xy()

    def plot(self, positions, replans, goal, path: str | Path, title: str = "") -> Path:
        """One trajectory PNG over the maze's walls, re-plans marked (:mod:`diar_sim.plotting`)."""
        if self.is_kitchen:
            raise ValueError("kitchen episodes have no top-down trajectory figure (--plot is for the mazes)")
        from .. import plotting

        if self.is_antmaze:
            from ..antmaze.maps import get_map

            return plotting.plot_antmaze_episode(get_map(self.maze), positions, replans, goal, path, title)
        from ..mazes import get_maze

        return plotting.plot_episode(get_maze(self.maze), positions, replans, goal, path, title)

    def info(self) -> dict | None:
        """The result's ``"antmaze"`` or ``"kitchen"`` block (None for maze2d, whose result has none)."""
        if self.is_kitchen:
            from ..kitchen.model import BONUS_THRESH
            from ..kitchen.tasks import get_task

            return {"targets": list(get_task(self.env_id).targets), "threshold": BONUS_THRESH,
                    "terminates_when_all_done": True, "max_episode_steps": self.horizon,
                    "score": "25 x tasks completed (D4RL normalised return, ref min 0, max 4)",
                    "first_reach": KITCHEN_FIRST_REACH}
        if not self.is_antmaze:
            return None
        from ..antmaze.env import GOAL_RADIUS
        from ..antmaze.tasks import get_task

        return {"maze": self.maze, "eval_map": get_task(self.env_id).eval_map, "goal_radius": GOAL_RADIUS,
                "terminates_at_goal": True, "max_episode_steps": self.horizon,
                "score": "100 x success rate (D4RL normalised return, ref min 0, max 1)",
                "first_reach": ANTMAZE_FIRST_REACH}


def _maze2d(maze: str) -> EvalTask:
    from ..mazes import get_maze
    from ..registration import env_id

    s = get_maze(maze)
    return EvalTask("maze2d", maze, s.d4rl_env_id, env_id(maze), s.horizon, 4, 2, False,
                    s.ref_min_score, s.ref_max_score, maze)


def _antmaze(name: str) -> EvalTask:
    from ..antmaze.env import REF_MAX_SCORE, REF_MIN_SCORE
    from ..antmaze.tasks import antmaze_env_id, get_task

    t = get_task(name)
    return EvalTask("antmaze", t.d4rl_env_id.removesuffix("-v2"), t.d4rl_env_id, antmaze_env_id(t.d4rl_env_id),
                    t.max_episode_steps, 29, 8, True, REF_MIN_SCORE, REF_MAX_SCORE, t.maze)


def _kitchen(name: str) -> EvalTask:
    from ..kitchen.model import ACT_DIM, MAX_EPISODE_STEPS, OBS_DIM
    from ..kitchen.tasks import REF_MAX_SCORE, REF_MIN_SCORE, get_task, kitchen_env_id

    t = get_task(name)
    return EvalTask("kitchen", t.name, t.d4rl_env_id, kitchen_env_id(t.d4rl_env_id), MAX_EPISODE_STEPS,
                    OBS_DIM, ACT_DIM, True, REF_MIN_SCORE, REF_MAX_SCORE, "")


def env_names() -> list[str]:
    """Every ``--env`` value (without version suffix)."""
    from ..antmaze.tasks import TASKS
    from ..kitchen.tasks import TASKS as KITCHEN
    from .episodes import ENV_IDS

    return sorted(ENV_IDS) + sorted(k.removesuffix("-v2") for k in TASKS) + sorted(k.removesuffix("-v0") for k in KITCHEN)


def eval_task(env) -> EvalTask:
    """An :class:`EvalTask` from a ``--env`` value or a result's ``"maze"`` field:
    ``maze2d-umaze`` / ``maze2d-umaze-v1`` / ``umaze``, ``antmaze-umaze-diverse`` /
    ``antmaze-umaze-diverse-v2``. An :class:`EvalTask` is returned as it is."""
    if isinstance(env, EvalTask):
        return env
    from .episodes import maze_of

    from ..antmaze.tasks import is_antmaze_id
    from ..kitchen.tasks import is_kitchen_id

    e = str(env).split("/")[-1]
    if is_kitchen_id(e):
        try:
            return _kitchen(e)
        except ValueError:
            pass
    elif is_antmaze_id(e):
        try:
            return _antmaze(e)
        except ValueError:
            pass
    else:
        try:
            return _maze2d(maze_of(e))
        except ValueError:
            pass
    raise ValueError(f"unknown env {env!r}; choose one of {env_names()}")
