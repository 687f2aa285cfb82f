"""Gymnasium registration of the evaluation envs (run on ``import diar_sim``).

One id per maze, ``diar_sim/<D4RL id>`` (``diar_sim/maze2d-umaze-v1``, ``-medium-v1``,
``-large-v1``), each with D4RL's ``max_episode_steps`` (300 / 600 / 800), so
``gymnasium.make(id)`` wraps :class:`diar_sim.envs.Maze2dEvalEnv` in the ``TimeLimit`` that
ends an episode, as D4RL's own registration did.
"""

from __future__ import annotations

import gymnasium

from .mazes import MAZES, get_maze

#: Namespace of every id registered here.
NAMESPACE = "diar_sim"

#: Import path of the env class, as gymnasium's ``entry_point`` wants it.
ENTRY_POINT = "diar_sim.envs:Maze2dEvalEnv"


def env_id(maze: str) -> str:
    """The gymnasium id of a maze: ``"umaze"`` -> ``"diar_sim/maze2d-umaze-v1"``."""
    return f"{NAMESPACE}/{get_maze(maze).d4rl_env_id}"


def register_envs() -> list[str]:
    """Registers every maze's id (idempotent: a registered id is left as it is). Returns the ids."""
    ids = []
    for name, spec in MAZES.items():
        eid = env_id(name)
        if eid not in gymnasium.registry:
            gymnasium.register(id=eid, entry_point=ENTRY_POINT, max_episode_steps=spec.horizon,
                               kwargs={"maze": name})
        ids.append(eid)
    return ids
