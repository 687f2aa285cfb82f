"""diar_sim: D4RL-style maze2d datasets and evaluation envs on MuJoCo PointMaze (gymnasium-robotics)."""

__version__ = "0.1.0"

from .mazes import MAZES, get_maze  # noqa: E402,F401
