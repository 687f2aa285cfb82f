"""Executing skills in PointMaze: π(a | s, z) closed-loop from a given state, and which of the
post-step observations earn the D4RL reward."""

from __future__ import annotations

import numpy as np

from ..mazes import REWARD_THRESHOLD, set_ball_state
from ..model_np import Bundle


def execute_skill(env, b: Bundle, s0: np.ndarray, latent: np.ndarray) -> np.ndarray:
    """Puts the ball at state ``s0`` (env units) and runs π(a | s, z) (mean) closed-loop for H
    steps; returns the H post-step observations (H, obs)."""
    set_ball_state(env, s0[:2], s0[2:])
    s = np.asarray(s0, dtype=np.float64)
    out = []
    for _ in range(b.horizon):
        a = b.env_action(b.policy(b.normalize(s), latent)[0])
        s = env.point_env.step(np.asarray(a, dtype=np.float64))[0]
        out.append(s)
    return np.array(out)


def held_flags(env, b: Bundle, s0: np.ndarray, latents: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """For each latent (K, latent), whether each of its skill's H post-step observations from
    ``s0`` lies within the reward radius of ``goal`` (the D4RL reward): (K, H) bool."""
    return np.stack([np.linalg.norm(execute_skill(env, b, s0, z)[:, :2] - goal, axis=1) <= REWARD_THRESHOLD
                     for z in latents])
