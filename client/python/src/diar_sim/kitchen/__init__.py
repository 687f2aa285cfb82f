"""D4RL kitchen (kitchen-*-v0) in MuJoCo: the scene and constants (:mod:`.model`), the
evaluation env (:mod:`.env`) and the task ids (:mod:`.tasks`); the data tools: the task-space
controller (:mod:`.control`), the scripted subtask skills (:mod:`.skills`), one demonstration
(:mod:`.demos`) and the dataset generator (:mod:`.generate`, ``diar-sim generate --env
kitchen-...``).

D4RL's data are replays of human teleoperation logs that cannot be fetched here; ours are
scripted demonstrations composed the D4RL way (see :mod:`.generate`).

Importing :mod:`diar_sim` registers ``diar_sim/kitchen-*-v0``; MuJoCo's scene is only loaded
when an env is made.
"""

from .tasks import TASKS, KitchenTask, get_task, is_kitchen_id, kitchen_env_id, make_kitchen_env, register_kitchen_envs  # noqa: F401
