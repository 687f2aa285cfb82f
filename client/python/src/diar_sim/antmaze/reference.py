"""The data's own controller scored in the AntMaze evaluation env: the expert reference of a
dataset (``diar-sim reference-score --env antmaze-*``).

D4RL's waypoint planner (:class:`~diar_sim.antmaze.navigate.Navigator`, on the evaluation map)
steers the trot (``gait``: ``markov`` or ``clock``, :data:`diar_sim.antmaze.gait.GAITS`) with
the data's action noise, in the registered evaluation env: D4RL's start, the evaluation goal
drawn per reset, termination within 0.5 m, 700 / 1000 steps. Episode ``e`` resets with the seed
``SeedSequence([seed, e])``'s first word (as ``diar-eval`` seeds its envs); the waypoint and action
noise come from ``default_rng([seed, 2])``. This is what an agent that imitated the data
perfectly would score; it bounds what the data can teach under the time limit.
"""

from __future__ import annotations

import time

import numpy as np

from .gait import GAITS, make_gait, noisy_action
from .generate import ACTION_NOISE
from .maps import get_map
from .navigate import Navigator
from .tasks import get_task, make_antmaze_env


def antmaze_reference_score(task: str, episodes: int = 100, seed: int = 0, gait: str = "markov",
                            noise: float = ACTION_NOISE) -> dict:
    """See the module doc. Returns the score (100 x success rate), steps to the goal (reached
    episodes) and the flipped fraction."""
    t = get_task(task)
    env = make_antmaze_env(t.d4rl_env_id, seed=seed)
    nav, ctrl = Navigator(get_map(t.eval_map)), make_gait(GAITS[gait])
    rng = np.random.default_rng([seed, 2])
    steps, flipped, success = [], 0, []
    started = time.perf_counter()
    total = 0
    for e in range(episodes):
        obs, info = env.reset(seed=int(np.random.SeedSequence([seed, e]).generate_state(1)[0]))
        goal = np.asarray(info["goal"])
        ctrl.reset()
        flip, done = False, False
        while not done:
            a = noisy_action(ctrl.act(obs, nav.waypoint(obs[:2], goal, rng)), rng, noise)
            obs, _, term, trunc, info = env.step(a)
            total += 1
            flip |= info["upright"] < 0
            done = term or trunc
        success.append(bool(term))
        if term:
            steps.append(info["t"])
        flipped += flip
    elapsed = time.perf_counter() - started
    return {
        "env_id": t.d4rl_env_id,
        "controller": gait,
        "action_noise_std": noise,
        "episodes": episodes,
        "seed": seed,
        "max_episode_steps": int(env.spec.max_episode_steps),
        "normalized_score": 100.0 * float(np.mean(success)),
        "steps_to_goal_p50": float(np.median(steps)) if steps else None,
        "steps_to_goal_p90": float(np.percentile(steps, 90)) if steps else None,
        "flipped_fraction": flipped / episodes,
        "steps_per_s": total / elapsed if elapsed > 0 else float("nan"),
    }
