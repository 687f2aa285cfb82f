"""The D4RL antmaze-*-v2 tasks and their gymnasium registration.

One id per task, ``diar_sim/<D4RL id>`` (``diar_sim/antmaze-umaze-v2``,
``diar_sim/antmaze-large-diverse-v2``, ...), each with D4RL's ``max_episode_steps`` (700 for
umaze, 1000 for medium and large), so ``gymnasium.make(id)`` wraps
:class:`diar_sim.antmaze.env.AntMazeEnv` in the ``TimeLimit`` that ends an episode, as D4RL's
registration did. Tasks of one maze share the evaluation env; they differ only in their data.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium

from .maps import MAZE_MAPS

#: Namespace of every id registered here (the maze2d ids' namespace).
NAMESPACE = "diar_sim"
ENTRY_POINT = "diar_sim.antmaze.env:AntMazeEnv"


@dataclass(frozen=True)
class AntMazeTask:
    """One D4RL antmaze-*-v2 task (fact sheet §1.1, §1.7)."""

    d4rl_env_id: str
    maze: str  # "umaze" | "medium" | "large"
    max_episode_steps: int
    multi_start: bool  # dataset: random start cells (file name's multistart flag)
    multi_goal: bool  # dataset: the file name's multigoal flag (unused by D4RL's script)

    @property
    def eval_map(self) -> str:
        return MAZE_MAPS[self.maze][0]

    @property
    def generation_map(self) -> str:
        return MAZE_MAPS[self.maze][1]


TASKS: dict[str, AntMazeTask] = {
    t.d4rl_env_id: t
    for t in (
        AntMazeTask("antmaze-umaze-v2", "umaze", 700, False, False),
        AntMazeTask("antmaze-umaze-diverse-v2", "umaze", 700, True, True),
        AntMazeTask("antmaze-medium-play-v2", "medium", 1000, True, False),
        AntMazeTask("antmaze-medium-diverse-v2", "medium", 1000, True, True),
        AntMazeTask("antmaze-large-play-v2", "large", 1000, True, False),
        AntMazeTask("antmaze-large-diverse-v2", "large", 1000, True, True),
    )
}


def is_antmaze_id(name: str) -> bool:
    """Whether ``name`` names an AntMaze task or map (``antmaze-...``, with or without the
    ``diar_sim/`` namespace), as opposed to a maze2d one."""
    return str(name).split("/")[-1].startswith("antmaze-")


def get_task(name: str) -> AntMazeTask:
    """A task by its D4RL id, with or without the ``-v2`` suffix or the namespace:
    ``"antmaze-umaze-diverse"`` -> ``antmaze-umaze-diverse-v2``."""
    key = name.split("/")[-1]
    key = key if key.endswith("-v2") else f"{key}-v2"
    try:
        return TASKS[key]
    except KeyError:
        raise ValueError(f"unknown AntMaze task {name!r}; choose one of {sorted(TASKS)}") from None


def antmaze_env_id(task: str) -> str:
    """``"antmaze-umaze-diverse"`` -> ``"diar_sim/antmaze-umaze-diverse-v2"``."""
    return f"{NAMESPACE}/{get_task(task).d4rl_env_id}"


def register_antmaze_envs() -> list[str]:
    """Registers every task's id (idempotent). Returns the ids."""
    ids = []
    for name, task in TASKS.items():
        eid = antmaze_env_id(name)
        if eid not in gymnasium.registry:
            gymnasium.register(id=eid, entry_point=ENTRY_POINT, max_episode_steps=task.max_episode_steps,
                               kwargs={"maze": task.maze})
        ids.append(eid)
    return ids


def make_antmaze_env(task: str, seed: int | None = 0, **kwargs) -> gymnasium.Env:
    """``gymnasium.make`` of the task's id (its ``TimeLimit`` included), ``np_random`` seeded
    with ``seed``. The :class:`~diar_sim.antmaze.env.AntMazeEnv` is ``env.unwrapped``."""
    return gymnasium.make(antmaze_env_id(task), seed=seed, **kwargs)
