"""D4RL's kitchen model and constants (fact sheet ``antmaze_kitchen.md`` §2.1-2.3).

The MuJoCo scene is Gymnasium-Robotics' copy of D4RL's ``franka_kitchen_jntpos_act_ab.xml``
(``kitchen_env_model.xml``, with the kettle XML fix that newer MuJoCo needs), loaded from the
installed ``gymnasium_robotics`` package: 30 qpos (7 arm joints, 2 fingers, 21 object DoF with
the kettle's free joint last), 29 qvel, 9 position actuators, 0.002 s per MuJoCo step.

Everything here is a constant of D4RL's kitchen: the reset state, the seven task elements with
their qpos indices and goal values, the completion threshold, the stepping (40 x 0.002 s =
0.08 s, 12.5 Hz), the x2 velocity scaling, the velocity and position bounds of the robot's
joints and the per-DoF observation-noise amplitudes of ``franka_config.xml``.
"""

from __future__ import annotations

import os
from functools import lru_cache

import mujoco
import numpy as np

#: MuJoCo steps per env step and their length: one env step is 0.08 s (12.5 Hz).
FRAME_SKIP = 40
TIMESTEP = 0.002
DT = FRAME_SKIP * TIMESTEP
#: The action (9,) in [-1, 1] is scaled by this into joint velocities (rad/s; m/s for fingers).
ACT_AMP = 2.0
#: D4RL's ``robot_noise_ratio``: observation noise = ratio x amplitude x U(-1, 1), per DoF.
NOISE_RATIO = 0.1
#: A task is complete when ||obs[element] - goal[element]|| < this (D4RL's ``BONUS_THRESH``).
BONUS_THRESH = 0.3
#: Episode length (D4RL's ``max_episode_steps``).
MAX_EPISODE_STEPS = 280
#: Observation layout: robot qpos (9), object qpos (21), the task goal vector (30).
N_ROBOT, N_OBJECT, N_STATE = 9, 21, 30
OBS_DIM = 2 * N_STATE
ACT_DIM = 9

#: Element -> indices into the 30-d state (= sim qpos), D4RL's ``OBS_ELEMENT_INDICES``.
ELEMENT_INDICES: dict[str, tuple[int, ...]] = {
    "bottom burner": (11, 12),
    "top burner": (15, 16),
    "light switch": (17, 18),
    "slide cabinet": (19,),
    "hinge cabinet": (20, 21),
    "microwave": (22,),
    "kettle": (23, 24, 25, 26, 27, 28, 29),
}
#: Element -> its goal values, D4RL's ``OBS_ELEMENT_GOALS``.
ELEMENT_GOALS: dict[str, tuple[float, ...]] = {
    "bottom burner": (-0.88, -0.01),
    "top burner": (-0.92, -0.01),
    "light switch": (-0.69, -0.05),
    "slide cabinet": (0.37,),
    "hinge cabinet": (0.0, 1.45),
    "microwave": (-0.75,),
    "kettle": (-0.23, 0.75, 1.62, 0.99, 0.0, 0.0, -0.06),
}
ELEMENTS = tuple(ELEMENT_INDICES)

#: D4RL's reset state (``init_qpos``); qvel starts at zero. Nothing is randomised at reset.
INIT_QPOS = np.array([
    1.48388023e-01, -1.76848573e00, 1.84390296e00, -2.47685760e00, 2.60252026e-01, 7.12533105e-01,
    1.59515394e00, 4.79267505e-02, 3.71350919e-02, -2.66279850e-04, -5.18043486e-05, 3.12877220e-05,
    -4.51199853e-05, -3.90842156e-06, -4.22629655e-05, 6.28065475e-05, 4.04984708e-05, 4.62730939e-04,
    -2.26906415e-04, -4.65501369e-04, -6.44129196e-03, -1.77048263e-03, 1.08009684e-03, -2.69397440e-01,
    3.50383255e-01, 1.61944683e00, 1.00618764e00, 4.06395120e-03, -6.62095997e-03, -2.68278933e-04,
])

#: ``franka_config.xml``: robot joint position bounds (9, 2) and velocity bounds (rad/s, m/s).
ROBOT_POS_BOUND = np.array([[-2.9, 2.9], [-1.8, 1.8], [-2.9, 2.9], [-3.1, 0.0], [-2.9, 2.9],
                            [0.0, 3.8], [-2.9, 2.9], [0.0, 0.04], [0.0, 0.04]])
ROBOT_VEL_BOUND = 10.0
#: ``franka_config.xml``'s ``pos_noise_amp`` of the 30 state DoF (robot 0.1; desk slides, buttons,
#: blocks per DoF). x NOISE_RATIO: robot +-0.01, objects at most +-0.01.
POS_NOISE_AMP = np.array([0.1] * 9 + [0.005] * 2 + [0.0005] * 6 + [0.005] * 3 + [0.1] * 3 + [0.005] * 3
                         + [0.1] * 3 + [0.005])


def model_path() -> str:
    """The kitchen scene XML inside the installed ``gymnasium_robotics`` package."""
    import gymnasium_robotics

    return os.path.join(os.path.dirname(gymnasium_robotics.__file__),
                        "envs", "assets", "kitchen_franka", "kitchen_assets", "kitchen_env_model.xml")


@lru_cache(maxsize=1)
def _compiled() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(model_path())


def load_model() -> mujoco.MjModel:
    """A fresh copy of the compiled kitchen model (the XML is compiled once per process, ~1 s)."""
    import copy

    return copy.copy(_compiled())


def goal_vector(tasks) -> np.ndarray:
    """The 30-d task goal vector of obs[30:60]: each task element's goal values at its indices,
    zero elsewhere (D4RL's ``_get_task_goal``)."""
    g = np.zeros(N_STATE)
    for t in tasks:
        g[list(ELEMENT_INDICES[t])] = ELEMENT_GOALS[t]
    return g


def element_distance(state, element: str) -> float:
    """||state[element] - goal[element]|| over the element's DoF (state: the 30-d noisy obs
    prefix or a qpos)."""
    idx = list(ELEMENT_INDICES[element])
    return float(np.linalg.norm(np.asarray(state)[idx] - np.asarray(ELEMENT_GOALS[element])))


def completed(state, tasks) -> list[str]:
    """The tasks of ``tasks`` whose element is within :data:`BONUS_THRESH` of its goal in
    ``state`` (in ``tasks``' order)."""
    return [t for t in tasks if element_distance(state, t) < BONUS_THRESH]
