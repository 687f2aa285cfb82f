"""diar_sim: D4RL-style maze2d datasets and evaluation envs on MuJoCo PointMaze (gymnasium-robotics).

Importing the package registers the evaluation envs with gymnasium
(``gymnasium.make("diar_sim/maze2d-umaze-v1")``, see :mod:`diar_sim.registration`), the
D4RL AntMaze ones (``gymnasium.make("diar_sim/antmaze-umaze-v2")``, see :mod:`diar_sim.antmaze`) and
the kitchen ones (``gymnasium.make("diar_sim/kitchen-complete-v0")``, see :mod:`diar_sim.kitchen`).
"""

__version__ = "0.1.0"

from .mazes import MAZES, get_maze  # noqa: E402,F401
from .registration import env_id, register_envs  # noqa: E402,F401
from .antmaze.tasks import antmaze_env_id, register_antmaze_envs  # noqa: E402,F401
from .kitchen.tasks import kitchen_env_id, register_kitchen_envs  # noqa: E402,F401

register_envs()
register_antmaze_envs()
register_kitchen_envs()
