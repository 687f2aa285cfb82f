"""D4RL AntMaze (antmaze-*-v2) in MuJoCo: maps and frame (:mod:`.maps`), the ant model
(:mod:`.ant_xml`), the evaluation env (:mod:`.env`) and the task ids (:mod:`.tasks`); the data
tools: the scripted trot controller (:mod:`.gait`), the dataset generator (:mod:`.generate`,
``diar-sim generate --env antmaze-...``) and its trajectory figure (:mod:`.plot`).

Importing :mod:`diar_sim` registers ``diar_sim/antmaze-*-v2`` with gymnasium; the env module
(and MuJoCo) is only imported when an env is made.
"""

from .maps import MAPS, MAZE_MAPS, AntMazeMap, get_map  # noqa: F401
from .tasks import TASKS, AntMazeTask, antmaze_env_id, get_task, make_antmaze_env, register_antmaze_envs  # noqa: F401
