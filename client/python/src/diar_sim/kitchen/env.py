"""D4RL kitchen-*-v0 evaluation environments, in MuJoCo directly (:mod:`.model`'s scene).

Semantics of D4RL's ``KitchenBase`` (fact sheet ``antmaze_kitchen.md`` §2.1-2.3):

* action (9,) in [-1, 1]: clipped, x2 into joint velocities (7 arm joints in rad/s, 2 fingers in
  m/s), clipped to +-10, integrated over one env step (0.08 s) from the **last observed (noisy)**
  robot joint positions, clipped to the joints' position bounds and sent as the targets of the
  position actuators for 40 MuJoCo steps of 0.002 s;
* observation (60,) = robot qpos (9) + object qpos (21), each with uniform noise
  ``0.1 x amp x U(-1, 1)`` (robot +-0.01, objects at most +-0.01), then the task goal vector (30);
* reset: D4RL's fixed ``init_qpos``, zero velocities (nothing random but the noise);
* a task is complete when the **noisy** observation of its element is within 0.3 (L2 over the
  element's DoF) of its goal; the reward is the number of tasks completed this step, a completed
  task is removed (each pays once), and the episode terminates when none remain;
* 280 steps (the registration's ``TimeLimit``); score = 25 x tasks completed (D4RL's
  normalised return, ref min 0, max 4).

``info``: ``completed`` (the episode's completed tasks, in order), ``remaining`` (tasks still
to do), ``step_completions`` (this step's), ``t`` (env steps).

Differences from D4RL: the scene is Gymnasium-Robotics' port of D4RL's XML (its kettle fix) on
MuJoCo 3.11 rather than dm_control on MuJoCo 2.x, so contact details differ slightly; the noise
comes from the env's seeded ``np_random`` (D4RL's from its own seeded RNG as well); ``info``
holds our fields, not D4RL's.
"""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from . import model as km


class KitchenEnv(gym.Env):
    """One D4RL kitchen task set (``tasks``: the four elements to complete, any order)."""

    metadata = {"render_modes": []}

    def __init__(self, tasks=("microwave", "kettle", "light switch", "slide cabinet"),
                 remove_task_when_completed: bool = True, terminate_on_tasks_completed: bool = True,
                 seed: int | None = None):
        for t in tasks:
            if t not in km.ELEMENT_INDICES:
                raise ValueError(f"unknown kitchen task {t!r}; choose from {list(km.ELEMENTS)}")
        self.tasks = tuple(tasks)
        self.remove_task_when_completed = remove_task_when_completed
        self.terminate_on_tasks_completed = terminate_on_tasks_completed
        self.model = km.load_model()
        self.data = mujoco.MjData(self.model)
        self.goal = km.goal_vector(self.tasks)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(km.OBS_DIM,), dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(km.ACT_DIM,), dtype=np.float64)
        self._last_robot_qpos = km.INIT_QPOS[: km.N_ROBOT].copy()
        self.remaining: list[str] = list(self.tasks)
        self.completed: list[str] = []
        self.t = 0
        if seed is not None:
            self.reset(seed=seed)

    # -- observation --
    def _noisy_state(self) -> np.ndarray:
        """The 30-d noisy state: sim qpos + 0.1 x amp x U(-1, 1) per DoF."""
        noise = km.NOISE_RATIO * km.POS_NOISE_AMP * self.np_random.uniform(-1.0, 1.0, size=km.N_STATE)
        return self.data.qpos[: km.N_STATE] + noise

    def _observe(self) -> np.ndarray:
        state = self._noisy_state()
        self._last_robot_qpos = state[: km.N_ROBOT].copy()
        return np.concatenate([state, self.goal])

    def _info(self, step_completions=()) -> dict:
        return {"completed": list(self.completed), "remaining": list(self.remaining),
                "step_completions": list(step_completions), "t": self.t}

    # -- gymnasium API --
    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = km.INIT_QPOS
        self.data.qvel[:] = 0.0
        self.data.ctrl[:] = km.INIT_QPOS[: km.N_ROBOT]
        mujoco.mj_forward(self.model, self.data)
        self.remaining = list(self.tasks)
        self.completed = []
        self.t = 0
        obs = self._observe()
        return obs, self._info()

    def apply_action(self, action) -> None:
        """D4RL's ``Robot_VelAct`` for one env step (no observation, no reward)."""
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(km.ACT_DIM), -1.0, 1.0)
        vel = np.clip(a * km.ACT_AMP, -km.ROBOT_VEL_BOUND, km.ROBOT_VEL_BOUND)
        target = np.clip(self._last_robot_qpos + vel * km.DT, km.ROBOT_POS_BOUND[:, 0], km.ROBOT_POS_BOUND[:, 1])
        self.data.ctrl[: km.N_ROBOT] = target
        mujoco.mj_step(self.model, self.data, nstep=km.FRAME_SKIP)

    def step(self, action):
        if not np.all(np.isfinite(np.asarray(action, dtype=np.float64))):
            raise ValueError("kitchen action must be finite")
        self.apply_action(action)
        self.t += 1
        obs = self._observe()
        done_now = km.completed(obs, self.remaining)
        for t in done_now:
            if t not in self.completed:
                self.completed.append(t)
        if self.remove_task_when_completed:
            self.remaining = [t for t in self.remaining if t not in done_now]
        reward = float(len(done_now))
        terminated = bool(self.terminate_on_tasks_completed and not self.remaining)
        return obs, reward, terminated, False, self._info(done_now)
