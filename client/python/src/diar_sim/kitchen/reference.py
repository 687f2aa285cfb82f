"""The data's own controller scored in the evaluation env: the scripted demonstrator doing the
task's four targets (in D4RL's folder order) under D4RL's protocol (280 steps, each task paying
once, termination when all four are done). What an imitation of the data could score."""

from __future__ import annotations

import time

import numpy as np

from .demos import run_demo
from .env import KitchenEnv
from .generate import ACTION_NOISE
from .model import MAX_EPISODE_STEPS
from .tasks import get_task


def kitchen_reference_score(env: str, episodes: int = 50, seed: int = 0, noise: float = ACTION_NOISE) -> dict:
    task = get_task(env)
    rets, steps = [], []
    t0 = time.perf_counter()
    for e in range(episodes):
        rng = np.random.default_rng([seed, e, 7])
        d = run_demo(task.targets, rng, action_noise=noise, env=KitchenEnv(tasks=task.targets),
                     max_steps=MAX_EPISODE_STEPS)
        rets.append(float(d.rewards.sum()))
        steps.append(len(d))
    rets = np.array(rets)
    wall = time.perf_counter() - t0
    return {"env_id": task.d4rl_env_id, "controller": "scripted (diar_sim.kitchen.skills)", "targets": list(task.targets),
            "action_noise_std": noise, "episodes": episodes, "seed": seed,
            "normalized_score": float(25.0 * rets.mean()), "tasks_completed_mean": float(rets.mean()),
            "all_tasks_rate": float(np.mean(rets >= len(task.targets))),
            "steps_p50": float(np.median(steps)), "max_episode_steps": MAX_EPISODE_STEPS,
            "steps_per_s": float(sum(steps) / wall) if wall > 0 else None}
