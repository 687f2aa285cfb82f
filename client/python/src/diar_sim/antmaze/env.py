"""D4RL antmaze-*-v2 evaluation environments on D4RL's ant, in MuJoCo directly.

Semantics of D4RL's ``AntMazeEnv`` as registered for v2 (fact sheet ``antmaze_kitchen.md``
§1.1-1.6: ``eval=True``, ``reward_type='sparse'``, ``non_zero_reset=False``, ``v2_resets=True``,
wrapped in ``NormalizedBoxEnv``), in D4RL's frame (:mod:`diar_sim.antmaze.maps`, metres):

* action (8,) in [-1, 1], D4RL's actuator order (:data:`ant_xml.ACTUATOR_JOINTS`): clipped to
  [-1, 1] and scaled to torques ``30 a`` (``NormalizedBoxEnv``), held for 5 MuJoCo steps of
  0.02 s, so one env step is 0.1 s;
* observation (29,) float64 = qpos[0:15] + qvel[0:14]: torso x, y, z; torso quaternion (w, x, y,
  z); joint angles hip_1, ankle_1, hip_2, ankle_2, hip_3, ankle_3, hip_4, ankle_4; torso linear
  velocity; torso angular velocity; the 8 joint velocities;
* reset: qpos = qpos0 + U(-0.1, 0.1) on all 15 entries (so xy = (0, 0) +- 0.1), qvel = 0.1 N(0, 1);
  then the evaluation goal is drawn again (v2 resets): the G cell's centre + U(0, 1) + U(0, 0.5)
  per axis, clamped at >= 0 (umaze x in [0, 1.5], y in [8, 9.5]; medium x, y in [20, 21.5];
  large x in [32, 33.5], y in [24, 25.5]);
* reward 1.0 iff ``||xy - goal|| <= 0.5`` on the post-step state, and then ``terminated=True``;
  otherwise 0. A flipped ant does not terminate (D4RL discards the ant's "unhealthy" done);
* the ``TimeLimit`` of the registration (700 steps umaze, 1000 medium / large) truncates;
* score = D4RL's normalised return with ref_min 0 and ref_max 1: x100 it is the success rate.

``info``: ``goal`` (2,), ``success`` (bool), ``distance`` (m), ``t`` (env steps), ``upright``
(the z component of the torso's z axis: 1 standing, < 0 flipped).

Differences from D4RL (besides the model's, listed in :mod:`diar_sim.antmaze.ant_xml`): every
random draw (reset noise *and* goal noise) comes from the env's ``np_random``, seeded by
``reset(seed=...)`` or the constructor's ``seed``; D4RL draws the goal noise from the global
``np.random``, so its goals are not reproducible from the env's seed. The order of the draws
(qpos, qvel, the goal cell, goal x/y U(0,1), then goal x/y U(0,0.5)) is ours. Timeouts are
gymnasium's ``truncated`` (old gym's single ``done`` also ended D4RL's episodes at the limit).
``info`` holds our fields, not D4RL's.
"""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from .ant_xml import CTRL_LIMIT, DT, FRAME_SKIP, ant_maze_xml
from .maps import AntMazeMap, get_map

#: Sparse reward / success radius in metres.
GOAL_RADIUS = 0.5
#: D4RL reference scores of every antmaze-*-v2 task.
REF_MIN_SCORE, REF_MAX_SCORE = 0.0, 1.0
#: Reset noise: qpos + U(-RESET_POS_NOISE, RESET_POS_NOISE), qvel + RESET_VEL_STD N(0, 1).
RESET_POS_NOISE = 0.1
RESET_VEL_STD = 0.1
#: Goal noise per axis: U(0, GOAL_NOISE_1) + U(0, GOAL_NOISE_2), metres.
GOAL_NOISE_1, GOAL_NOISE_2 = 1.0, 0.5


def normalized_score(ret: float) -> float:
    """D4RL normalisation in percent: 100 (ret - 0) / (1 - 0) (per episode, ret is 0 or 1)."""
    return 100.0 * (ret - REF_MIN_SCORE) / (REF_MAX_SCORE - REF_MIN_SCORE)


def success_score(returns) -> float:
    """Score of an evaluation in percent: the mean normalised return of its episodes, which with
    termination at the goal is 100 x the success rate."""
    r = np.asarray(returns, dtype=np.float64)
    if r.size == 0:
        raise ValueError("no episodes")
    return normalized_score(float(r.mean()))


def sample_goal(maze: AntMazeMap, rng: np.random.Generator) -> np.ndarray:
    """D4RL's goal formula: a G cell's centre (uniform over the map's G cells, or over its open
    cells if none) + U(0, 1) + U(0, 0.5) per axis, clamped at >= 0. Returns (2,) metres."""
    cells = maze.goal_cells or maze.open_cells
    xy = maze.cell_center(cells[rng.integers(len(cells))])
    xy = xy + rng.uniform(0.0, GOAL_NOISE_1, size=2)
    xy = xy + rng.uniform(0.0, GOAL_NOISE_2, size=2)
    return np.maximum(xy, 0.0)


def torso_upright(qpos) -> float:
    """``info["upright"]`` of a state: the z component of the torso's z axis from the torso
    quaternion ``qpos[3:7]`` (an observation's too): 1 upright, 0 on its side, < 0 flipped."""
    w, x, y, z = np.asarray(qpos[3:7], dtype=np.float64) / np.linalg.norm(qpos[3:7])
    return float(1.0 - 2.0 * (x * x + y * y))


class AntMazeEnv(gym.Env):
    """Gymnasium env with D4RL antmaze-*-v2 evaluation semantics (see module doc).

    ``maze``: ``"umaze"`` / ``"medium"`` / ``"large"`` (the evaluation maps), a D4RL map name
    (``"BIG_MAZE"``), an :class:`AntMazeMap`, or ``None`` for an open arena without walls (its
    goal is (0, 0) unless ``options={"goal": ...}`` or :meth:`set_goal` sets one).

    ``reset(options=...)``: ``"goal"`` (2,) fixes the goal instead of drawing it; ``"qpos"`` (15,)
    and ``"qvel"`` (14,) replace the noisy start state.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(round(1 / DT))}

    def __init__(self, maze: str | AntMazeMap | None = "umaze", seed: int | None = None,
                 render_mode: str | None = None, width: int = 480, height: int = 480):
        self.maze = maze if isinstance(maze, AntMazeMap) or maze is None else get_map(maze)
        self.model = mujoco.MjModel.from_xml_string(ant_maze_xml(self.maze))
        self.data = mujoco.MjData(self.model)
        self.frame_skip, self.dt = FRAME_SKIP, DT
        self.init_qpos = self.model.qpos0.copy()
        self.init_qvel = np.zeros(self.model.nv)
        self._goal_site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "goal")
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(29,), dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(8,), dtype=np.float32)
        self.render_mode, self._size, self._renderer = render_mode, (height, width), None
        self.goal = np.zeros(2)
        self._t = 0
        gym.Env.reset(self, seed=seed)

    # ---- state ------------------------------------------------------------------------------
    def _obs(self) -> np.ndarray:
        return np.concatenate([self.data.qpos[:15], self.data.qvel[:14]]).astype(np.float64)

    def xy(self) -> np.ndarray:
        """Torso (x, y), metres."""
        return self.data.qpos[:2].copy()

    def upright(self) -> float:
        """z component of the torso's z axis (1 upright, 0 on its side, -1 upside down)."""
        return torso_upright(self.data.qpos)

    def set_state(self, qpos, qvel) -> None:
        """Clean MuJoCo state with ``qpos`` (15,) and ``qvel`` (14,); derived quantities recomputed."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        mujoco.mj_forward(self.model, self.data)

    def set_goal(self, goal) -> None:
        self.goal = np.asarray(goal, dtype=np.float64).reshape(2).copy()
        self.model.site_pos[self._goal_site, :2] = self.goal

    def _info(self) -> dict:
        dist = float(np.linalg.norm(self.data.qpos[:2] - self.goal))
        return {"goal": self.goal.copy(), "distance": dist, "success": dist <= GOAL_RADIUS, "t": self._t,
                "upright": self.upright()}

    # ---- gymnasium API ----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Noisy start at the origin and a fresh goal (module doc). Returns (obs (29,), info)."""
        super().reset(seed=seed)
        rng, options = self.np_random, options or {}
        qpos = self.init_qpos + rng.uniform(-RESET_POS_NOISE, RESET_POS_NOISE, size=self.model.nq)
        qvel = self.init_qvel + RESET_VEL_STD * rng.standard_normal(self.model.nv)
        if "qpos" in options:
            qpos = np.asarray(options["qpos"], dtype=np.float64)
        if "qvel" in options:
            qvel = np.asarray(options["qvel"], dtype=np.float64)
        self.set_state(qpos, qvel)
        if "goal" in options:
            self.set_goal(options["goal"])
        elif self.maze is not None:
            self.set_goal(sample_goal(self.maze, rng))
        else:
            self.set_goal(np.zeros(2))
        self._t = 0
        return self._obs(), self._info()

    def step(self, action):
        """One 0.1 s step (5 x 0.02 s) with torques 30 clip(action, -1, 1). Returns (obs,
        reward 0/1, terminated = reward > 0, False, info); the registration's TimeLimit truncates."""
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(8), -1.0, 1.0)
        self.data.ctrl[:] = np.clip(CTRL_LIMIT * a, -CTRL_LIMIT, CTRL_LIMIT)
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        self._t += 1
        info = self._info()
        reward = 1.0 if info["success"] else 0.0
        return self._obs(), reward, bool(info["success"]), False, info

    def render(self):
        """An (H, W, 3) uint8 top-down image (``render_mode="rgb_array"``), or None."""
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, *self._size)
        self._renderer.update_scene(self.data, camera="overview")
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def get_normalized_score(self, ret: float) -> float:
        """D4RL's ``get_normalized_score`` (a fraction, not percent)."""
        return (ret - REF_MIN_SCORE) / (REF_MAX_SCORE - REF_MIN_SCORE)
