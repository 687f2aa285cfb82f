"""``skill-replay`` on AntMaze datasets (29-dim observations, 8-dim actions, D4RL's ant).

D4RL's AntMaze observation is the whole MuJoCo state, ``qpos[:15] ++ qvel[:14]``, so
:meth:`~diar_sim.antmaze.env.AntMazeEnv.set_state` puts the ant exactly at a dataset state. The
env is built on the map the data was collected on: the generation map of the file's ``env_id``
task (:attr:`diar_sim.antmaze.tasks.AntMazeTask.generation_map`). Steps are the env's (actions
clipped to [-1, 1], torques 30 a, 5 x 0.02 s), as the generator's. Besides the errors of
:func:`diar_sim.checks.skill_replay.replay_report` it reports, per rollout kind, the fraction
that end flipped (``info["upright"]`` < 0 after the last step), and the median of the replayed
data's error: the file stores states and actions in float32 while the generator stepped in
float64, and contacts amplify that rounding in a few windows (mostly ~1e-6 m, a few 1e-2 m over 20
steps), so the median is the simulator check and the mean includes those windows."""

from __future__ import annotations

import numpy as np

from ..model_np import Bundle
from .skill_replay import replay_finals, replay_report


def antmaze_rollout(b: Bundle, env, obs):
    """``rollout(t, latent=None, actions=None)``: from ``obs[t]``, H steps of π(a | s, z) (mean)
    closed-loop with ``latent``, or the given actions (as many steps as there are); returns the
    final observation (29,)."""

    def rollout(t, latent=None, actions=None):
        s = np.asarray(obs[t], dtype=np.float64)
        env.set_state(s[:15], s[15:])
        for k in range(b.horizon if actions is None else len(actions)):
            a = b.env_action(b.policy(b.normalize(s), latent)[0]) if actions is None else actions[k]
            s = env.step(np.asarray(a, dtype=np.float64))[0]
        return s

    return rollout


def noise_floor_by_horizon(rollout, obs, act, resets, horizons, sigma: float, segments: int, seed: int) -> dict:
    """Per window length h: ``segments`` random h-step windows of the data within one episode, each
    replayed from its exact start state with its own actions plus fresh N(0, σ²) noise; the mean
    movement of the data's windows (xy, m), the mean and median distance of the replay's end from
    the data's end, and their ratio (how much of a window's movement its noise draw alone
    scatters)."""
    from .segments import window_starts

    out = {}
    for h in horizons:
        rng = np.random.default_rng([seed, 2, h])
        starts = window_starts(len(obs), h, segments, rng, resets)
        err, moved = [], []
        for t in starts:
            s = rollout(t, actions=np.asarray(act[t : t + h], dtype=np.float64) + rng.normal(0.0, sigma, (h, act.shape[1])))
            err.append(np.linalg.norm(s[:2] - obs[t + h, :2]))
            moved.append(np.linalg.norm(obs[t + h, :2] - obs[t, :2]))
        out[str(h)] = {"displacement_m": float(np.mean(moved)), "noise_scatter_m": float(np.mean(err)),
                       "noise_scatter_median_m": float(np.median(err)),
                       "scatter_per_displacement": float(np.mean(err) / max(np.mean(moved), 1e-9))}
    return out


def antmaze_skill_replay(b: Bundle, maze: str, obs, act, starts, s_seq, z, seed: int,
                        action_noise: float = 0.0, resets=None) -> dict:
    """The skill-replay report of an AntMaze dataset of task ``maze`` (a D4RL id).

    With ``action_noise`` = σ > 0 it also replays each window's own actions plus fresh
    N(0, σ²) noise per step and dimension (then clipped, as every env step is), and reports the
    final position's error from the data's: ``noisy_actions_replayed_error`` (mean, median). With σ
    the generator's action noise (0.2) this is the error of a policy that knows the data's actions
    up to their noise draw, i.e. the floor of ``policy_final_position_error`` that the noise alone
    sets. Given the data's ``resets`` too, ``noise_floor_by_horizon`` repeats that for windows of
    H / 2, H and 2H steps (:func:`noise_floor_by_horizon`), for the choice of H."""
    from ..antmaze.env import AntMazeEnv, torso_upright
    from ..antmaze.maps import MAPS
    from ..antmaze.tasks import get_task

    task = get_task(maze)
    env = AntMazeEnv(MAPS[task.generation_map], seed=seed)
    finals = replay_finals(b, obs, act, starts, z, antmaze_rollout(b, env, obs))
    flipped = [float(np.mean([torso_upright(s[:15]) < 0 for s in f])) for f in finals]
    data_err = np.linalg.norm(finals[1][:, :2] - obs[starts + b.horizon, :2], axis=1)
    noisy = {}
    if action_noise > 0:
        rng = np.random.default_rng([seed, 1])
        rollout = antmaze_rollout(b, env, obs)
        ends = np.array([rollout(t, actions=np.asarray(act[t : t + b.horizon], dtype=np.float64)
                                 + rng.normal(0.0, action_noise, (b.horizon, act.shape[1])))
                         for t in starts])
        err = np.linalg.norm(ends[:, :2] - obs[starts + b.horizon, :2], axis=1)
        noisy = {"action_noise": float(action_noise), "noisy_actions_replayed_error": float(err.mean()),
                 "noisy_actions_replayed_error_median": float(np.median(err))}
        if resets is not None:
            hs = sorted({max(1, b.horizon // 2), b.horizon, 2 * b.horizon})
            noisy["noise_floor_by_horizon"] = noise_floor_by_horizon(rollout, obs, act, resets, hs, action_noise, len(starts), seed)
    return {
        **replay_report(b, maze, obs, starts, s_seq, z, finals),
        **noisy,
        "map": task.generation_map,
        "dataset_actions_replayed_error_median": float(np.median(data_err)),
        "policy_flipped_fraction": flipped[0],
        "dataset_actions_replayed_flipped_fraction": flipped[1],
        "other_segment_latent_flipped_fraction": flipped[2],
    }
