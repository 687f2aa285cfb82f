"""D4RL maze2d-*-v1 evaluation environments on gymnasium-robotics PointMaze.

Semantics of D4RL's ``MazeEnv`` (``reset_target=False``, ``reward_type='sparse'``) with its
registered ``max_episode_steps``, expressed in the PointMaze frame of ``diar_sim.mazes``:

* fixed goal: D4RL's 'G' point (see ``MazeSpec.eval_goal_xy``), no noise;
* reset: a uniformly random free cell (goal cell included), D4RL point + U(-0.1, 0.1) per axis,
  velocity N(0, 0.1^2) per axis, all drawn from the env's ``np_random`` (seeded by
  ``reset(seed=...)`` or by the constructor's ``seed``);
* step: the action is clipped to [-1, 1], velocity clipped to [-5, 5], one 0.01 s MuJoCo step;
  reward = 1.0 iff ``||pos - goal|| <= 0.5`` on the **post-step** observation (as D4RL's env);
* never terminates; the ``TimeLimit`` of the gymnasium registration (:mod:`diar_sim.registration`,
  ``gymnasium.make("diar_sim/maze2d-umaze-v1")`` or :func:`make_eval_env`) sets ``truncated``
  at step 300 / 600 / 800, as D4RL's registration did (the bare class never truncates);
* score = sum of rewards over the whole episode, normalised with D4RL's reference scores.

Observations are float64 ``[x, y, vx, vy]``, the same frame as the generated datasets.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .controller import WaypointController
from .mazes import REWARD_THRESHOLD, MazeSpec, get_maze, make_pointmaze, set_ball_state, set_marker
from .registration import env_id


def normalized_score(maze: str, ret: float) -> float:
    """D4RL normalisation in percent: 100 * (ret - ref_min) / (ref_max - ref_min)."""
    spec = get_maze(maze)
    return 100.0 * (ret - spec.ref_min_score) / (spec.ref_max_score - spec.ref_min_score)


class Maze2dEvalEnv(gym.Env):
    """Gymnasium env with D4RL maze2d-*-v1 evaluation semantics (see module doc).

    ``seed`` seeds ``np_random`` at construction (what an unseeded ``reset()`` draws from), the
    same generator ``reset(seed=seed)`` would make; ``reset(seed=...)`` re-seeds it. Make it with
    :func:`make_eval_env` or ``gymnasium.make`` to get the episode's ``TimeLimit``.
    """

    metadata = {"render_modes": []}

    def __init__(self, maze: str = "umaze", seed: int | None = None, reward_threshold: float = REWARD_THRESHOLD):
        self.spec_ = spec = get_maze(maze)
        self.maze = spec.name
        self.horizon = spec.horizon
        self.max_episode_steps = spec.horizon
        self.reward_threshold = reward_threshold
        self.goal = spec.eval_goal_xy()
        self.ref_min_score, self.ref_max_score = spec.ref_min_score, spec.ref_max_score
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._sim = make_pointmaze(spec, seed=seed)
        set_marker(self._sim, self.goal)
        self._free = np.array(spec.free_cells, dtype=np.float64)
        # gymnasium's seeding (SeedSequence(seed) -> PCG64): the stream of np.random.default_rng(seed).
        gym.Env.reset(self, seed=seed)
        self._t = 0

    @property
    def sim(self):
        """The underlying gymnasium-robotics ``PointMazeEnv``."""
        return self._sim

    def _obs(self) -> np.ndarray:
        d = self._sim.point_env.data
        return np.concatenate([d.qpos, d.qvel]).astype(np.float64)

    def _info(self, obs) -> dict:
        dist = float(np.linalg.norm(obs[:2] - self.goal))
        return {"distance": dist, "success": dist <= self.reward_threshold, "t": self._t}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Ball at a random free cell's D4RL point (or ``options["reset_cell"]``, a (row, col)
        cell), see the module doc. Returns (obs (4,) float64, info)."""
        super().reset(seed=seed)
        rng, spec = self.np_random, self.spec_
        if options and "reset_cell" in options:
            cell = np.asarray(options["reset_cell"], dtype=np.float64)
        else:
            cell = self._free[rng.integers(len(self._free))]
        q = cell + rng.uniform(-0.1, 0.1, size=2)
        v = rng.normal(0.0, 0.1, size=2)
        set_ball_state(self._sim, spec.d4rl_to_xy(q), spec.d4rl_vel_to_xy(v))
        self._t = 0
        obs = self._obs()
        return obs, self._info(obs)

    def step(self, action):
        """One 0.01 s step with ``action`` (2,) in [-1, 1]. Never terminates nor truncates (the
        registration's ``TimeLimit`` does). Returns (obs, reward 0/1, False, False, info)."""
        obs = self._sim.point_env.step(np.asarray(action, dtype=np.float64))[0].astype(np.float64)
        self._t += 1
        info = self._info(obs)
        reward = 1.0 if info["success"] else 0.0
        return obs, reward, False, False, info

    def close(self) -> None:
        """Frees the PointMaze simulator (its MuJoCo renderer, if one was opened)."""
        self._sim.close()

    def get_normalized_score(self, ret: float) -> float:
        """D4RL's ``get_normalized_score`` (a fraction, not percent)."""
        return (ret - self.ref_min_score) / (self.ref_max_score - self.ref_min_score)


def make_eval_env(maze: str, seed: int | None = 0) -> gym.Env:
    """``gymnasium.make`` of the maze's registered id (``TimeLimit`` of D4RL's horizon included),
    its ``np_random`` seeded with ``seed``. The :class:`Maze2dEvalEnv` is ``env.unwrapped``."""
    return gym.make(env_id(maze), seed=seed)


def reference_score(maze: str, episodes: int = 100, seed: int = 0, policy: str = "controller",
                    replan: bool = False) -> dict:
    """D4RL's reference-score protocol (``scripts/reference_scores/maze2d_controller.py`` for the
    controller, ``generate_ref_min_score.py`` for ``policy='random'``): ``episodes`` full-length
    episodes, return = summed reward.

    D4RL's script keeps ONE controller for all episodes and the controller re-plans only when the
    target cell changes, which never happens with the fixed goal: from episode 2 on it drives
    straight at the goal with its old waypoint index. ``replan=False`` reproduces that (it is how
    D4RL's ref_max_score was measured); ``replan=True`` plans afresh at every reset.

    Beside D4RL's score the result gives the reference code's first-reach score (``horizon - k``
    from the first rewarded step k, normalised the same way), the success rate, the median first
    rewarded step and the mean held fraction (rewarded steps over the steps from the first reward
    on), computed by ``diar-eval``'s own episode record and summary.
    """
    from .evaluation.episodes import Episode
    from .evaluation.scores import summarize

    spec: MazeSpec = get_maze(maze)
    env = make_eval_env(maze, seed=seed)
    rng = np.random.default_rng([seed, 1])
    ctrl = WaypointController(spec, rng)
    records = []
    t0 = time.perf_counter()
    for i in range(episodes):
        obs, _ = env.reset()
        if replan:
            ctrl.target_cell = None
        ep, truncated = Episode(seed=seed, episode=i, env_seed=seed, server_seed=0), False
        while not truncated:
            if policy == "controller":
                a, _ = ctrl.get_action(obs[:2], obs[2:], env.unwrapped.goal)
            elif policy == "random":
                a = rng.uniform(-1.0, 1.0, size=2)
            else:
                raise ValueError(f"unknown policy {policy!r}")
            obs, r, terminated, truncated, _ = env.step(a)
            assert not terminated
            ep.record(ep.steps, obs[:2], "none", float(r), keep_path=False)
        records.append(ep.to_json(spec.name))
    elapsed = time.perf_counter() - t0
    returns = [e["return"] for e in records]
    mean = float(np.mean(returns))
    _, overall = summarize(spec.name, records)
    return {
        "maze": spec.name,
        "env_id": spec.d4rl_env_id,
        "policy": policy,
        "replan": replan,
        "episodes": episodes,
        "seed": seed,
        "mean_return": mean,
        "std_return": float(np.std(returns)),
        "normalized_score": normalized_score(maze, mean),
        "first_reach_score": overall["first_reach_score_mean"],
        "success_rate": overall["success_rate"],
        "first_reach_step_median": overall["first_reach_step_median"],
        "held_fraction_mean": overall["held_fraction_mean"],
        "first_success_steps": [e["first_success_step"] for e in records],
        "ref_min_score": spec.ref_min_score,
        "ref_max_score": spec.ref_max_score,
        "returns": returns,
        "steps_per_s": episodes * spec.horizon / elapsed,
    }
