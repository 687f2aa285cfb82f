"""diar_sim: D4RL-style maze2d datasets and evaluation envs on MuJoCo PointMaze (gymnasium-robotics).

Importing the package registers the evaluation envs with gymnasium
(``gymnasium.make("diar_sim/maze2d-umaze-v1")``, see :mod:`diar_sim.registration`).
"""

__version__ = "0.1.0"

from .mazes import MAZES, get_maze  # noqa: E402,F401
from .registration import env_id, register_envs  # noqa: E402,F401

register_envs()
