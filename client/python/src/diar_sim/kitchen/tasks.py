"""The D4RL kitchen-*-v0 tasks and their gymnasium registration.

``diar_sim/kitchen-complete-v0``, ``-partial-v0``, ``-mixed-v0``: each wraps
:class:`diar_sim.kitchen.env.KitchenEnv` with its four target elements in D4RL's 280-step
``TimeLimit``. complete and partial share the targets microwave, kettle, light switch and slide
cabinet (D4RL's ``KitchenMicrowaveKettleLightSliderV0``); mixed's are microwave, kettle, bottom
burner and light switch (``KitchenMicrowaveKettleBottomBurnerLightV0``). The tasks differ in
their data (:mod:`.generate`).
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium

from .model import MAX_EPISODE_STEPS

NAMESPACE = "diar_sim"
ENTRY_POINT = "diar_sim.kitchen.env:KitchenEnv"
#: Reference scores: the normalised score is 100 x return / 4 = 25 x tasks completed.
REF_MIN_SCORE, REF_MAX_SCORE = 0.0, 4.0

MKLS = ("microwave", "kettle", "light switch", "slide cabinet")
MKBL = ("microwave", "kettle", "bottom burner", "light switch")


@dataclass(frozen=True)
class KitchenTask:
    d4rl_env_id: str
    targets: tuple[str, ...]
    data: str  # "complete": only target-set demonstrations; "pool": every sequence, relabelled

    @property
    def name(self) -> str:
        return self.d4rl_env_id.removesuffix("-v0")


TASKS: dict[str, KitchenTask] = {
    t.d4rl_env_id: t
    for t in (
        KitchenTask("kitchen-complete-v0", MKLS, "complete"),
        KitchenTask("kitchen-partial-v0", MKLS, "pool"),
        KitchenTask("kitchen-mixed-v0", MKBL, "pool"),
    )
}


def is_kitchen_id(name: str) -> bool:
    return str(name).split("/")[-1].startswith("kitchen-")


def get_task(name: str) -> KitchenTask:
    """``"kitchen-mixed"``, ``"kitchen-mixed-v0"`` or ``"diar_sim/kitchen-mixed-v0"``."""
    key = str(name).split("/")[-1]
    key = key if key.endswith("-v0") else f"{key}-v0"
    try:
        return TASKS[key]
    except KeyError:
        raise ValueError(f"unknown kitchen task {name!r}; choose one of {sorted(TASKS)}") from None


def kitchen_env_id(task: str) -> str:
    return f"{NAMESPACE}/{get_task(task).d4rl_env_id}"


def register_kitchen_envs() -> list[str]:
    """Registers every task's id (idempotent). Returns the ids."""
    ids = []
    for name, task in TASKS.items():
        eid = kitchen_env_id(name)
        if eid not in gymnasium.registry:
            gymnasium.register(id=eid, entry_point=ENTRY_POINT, max_episode_steps=MAX_EPISODE_STEPS,
                               kwargs={"tasks": task.targets})
        ids.append(eid)
    return ids


def make_kitchen_env(task: str, seed: int | None = 0, **kwargs) -> gymnasium.Env:
    return gymnasium.make(kitchen_env_id(task), seed=seed, **kwargs)
