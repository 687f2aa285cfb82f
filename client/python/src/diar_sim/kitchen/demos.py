"""One scripted kitchen demonstration: a sequence of subtask skills run back to back.

A demonstration starts at D4RL's reset state and runs the skills of :mod:`.skills` in its
sequence's order; each step the skill's end-effector command becomes an action
(:func:`.control.action_for`), Gaussian action noise is added and the result, clipped to
[-1, 1], is applied and stored. The env never terminates or removes tasks here (the data record
the whole demonstration); rewards are labelled later against a dataset's four targets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import control as kc
from . import model as km
from . import skills as ks
from .env import KitchenEnv

#: Element -> its skill.
SKILLS = {
    "microwave": ks.microwave,
    "kettle": ks.kettle,
    "light switch": ks.light_switch,
    "slide cabinet": ks.slide_cabinet,
    "bottom burner": ks.bottom_burner,
    "top burner": ks.top_burner,
}
#: Steps a skill may take before the demonstration moves on (a stuck skill is abandoned).
SKILL_STEP_LIMIT = 150


@dataclass
class Demo:
    """The rows of one demonstration (T steps): ``observations`` (T, 60) pre-step,
    ``actions`` (T, 9) as applied, ``next_observations`` (T, 60) post-step, and the elements the
    demonstration completed (sim state within the threshold at its end, in sequence order)."""

    sequence: tuple[str, ...]
    observations: np.ndarray
    actions: np.ndarray
    next_observations: np.ndarray
    completed: list[str]
    skill_steps: list[int]
    skill_reached: list[bool]  # each skill's element within the threshold when the skill ended
    rewards: np.ndarray  # (T,) the env's rewards (the data's are relabelled later)

    def __len__(self) -> int:
        return len(self.actions)


def style_for(rng: np.random.Generator) -> ks.Style:
    """A demonstration's variation: waypoint jitter 0.5-1.5 cm, speed x0.8-1.2."""
    return ks.Style(rng, jitter=float(rng.uniform(0.005, 0.015)), speed=float(rng.uniform(0.8, 1.2)))


def run_demo(sequence, rng: np.random.Generator, action_noise: float = 0.05, env: KitchenEnv | None = None,
             max_steps: int | None = None) -> Demo:
    """Runs one demonstration of ``sequence`` (element names) with ``rng`` (its style, the
    observation noise and the action noise all come from it). With ``max_steps``, or an ``env``
    that terminates (the evaluation env: all its tasks done), the demonstration stops there;
    ``Demo.rewards`` holds the env's rewards."""
    env = env or KitchenEnv(tasks=km.ELEMENTS, remove_task_when_completed=False, terminate_on_tasks_completed=False)
    obs, _ = env.reset(seed=int(rng.integers(2**31)))
    style = style_for(rng)
    scene = ks.Scene(env.model, env.data, style)
    rows_o, rows_a, rows_n, rewards, steps, reached = [], [], [], [], [], []
    over = False
    for element in sequence:
        n = 0
        for pos, rot, grip, speed in SKILLS[element](scene):
            a = kc.action_for(env.model, env.data, obs[: km.N_ROBOT], pos, rot, grip, style.gains(speed))
            a = np.clip(a + rng.normal(0.0, action_noise, size=km.ACT_DIM), -1.0, 1.0)
            nxt, r, terminated, *_ = env.step(a)
            rows_o.append(obs)
            rows_a.append(a)
            rows_n.append(nxt)
            rewards.append(r)
            obs = nxt
            n += 1
            over = terminated or (max_steps is not None and len(rows_a) >= max_steps)
            if n >= SKILL_STEP_LIMIT or over:
                break
        steps.append(n)
        reached.append(km.element_distance(env.data.qpos, element) < km.BONUS_THRESH)
        if over:
            break
    done = [e for e in sequence if km.element_distance(env.data.qpos, e) < km.BONUS_THRESH]
    return Demo(tuple(sequence), np.asarray(rows_o), np.asarray(rows_a), np.asarray(rows_n), done, steps, reached,
                np.asarray(rewards))
