"""``skill-replay``: does the decoder policy reproduce the dataset segment its latent encodes?

maze2d datasets run in PointMaze; AntMaze datasets (``env_id`` attribute ``antmaze-*``) on D4RL's
ant (:mod:`diar_sim.checks.skill_replay_antmaze`), which adds how often the ant ends flipped."""

from __future__ import annotations

import numpy as np

from ..model_np import Bundle
from .segments import encoded_segments, read_dataset
from ..antmaze.tasks import is_antmaze_id


def replay_finals(b: Bundle, obs, act, starts, z, rollout) -> np.ndarray:
    """Final observations (3, S, obs) of H steps from each segment's start state ``obs[t]``: the
    policy with the segment's own latent, the data's actions, the policy with the next segment's
    latent. ``rollout(t, latent=None, actions=None)`` returns the final observation."""
    h, n = b.horizon, len(starts)
    finals = [[], [], []]
    for i, t in enumerate(starts):
        finals[0].append(rollout(t, latent=z[i]))
        finals[1].append(rollout(t, actions=act[t : t + h]))
        finals[2].append(rollout(t, latent=z[(i + 1) % n]))
    return np.asarray(finals, dtype=np.float64)


def replay_report(b: Bundle, maze: str, obs, starts, s_seq, z, finals) -> dict:
    """The report of both kinds: end-(x, y) errors against the data's s_{t+H}."""
    h = b.horizon
    pred, _ = b.predict_future(s_seq[:, 0], z)
    pred = b.denormalize(pred)
    target = obs[starts + h, :2]
    policy_err, data_err, shuffled_err = (np.linalg.norm(f[:, :2] - target, axis=1) for f in finals)
    moved = np.linalg.norm(target - obs[starts, :2], axis=1)
    return {
        "maze": maze,
        "segments": int(len(starts)),
        "horizon": h,
        "mean_displacement_in_data": float(moved.mean()),
        "policy_final_position_error": float(np.mean(policy_err)),
        "policy_final_position_error_median": float(np.median(policy_err)),
        "dataset_actions_replayed_error": float(np.mean(data_err)),
        "other_segment_latent_error": float(np.mean(shuffled_err)),
        "state_decoder_position_error": float(np.linalg.norm(pred[:, :2] - target, axis=1).mean()),
    }


def _pointmaze_rollout(b: Bundle, maze: str, obs, seed: int):
    from ..mazes import get_maze, make_pointmaze, set_ball_state
    from .execute import execute_skill

    env = make_pointmaze(get_maze(maze), seed=seed)

    def rollout(t, latent=None, actions=None):
        if actions is None:
            return execute_skill(env, b, obs[t], latent)[-1]
        set_ball_state(env, obs[t, :2], obs[t, 2:])
        for k in range(b.horizon):
            s = env.point_env.step(np.asarray(actions[k], dtype=np.float64))[0]
        return s

    return rollout


def skill_replay(bundle_dir: str, dataset: str, segments: int = 200, seed: int = 0, action_noise: float = 0.0) -> dict:
    b = Bundle(bundle_dir)
    maze, obs, act, starts, s_seq, z, _ = encoded_segments(b, dataset, segments, seed)
    if is_antmaze_id(maze):
        from .skill_replay_antmaze import antmaze_skill_replay

        resets = read_dataset(dataset)[3] if action_noise > 0 else None
        return antmaze_skill_replay(b, maze, obs, act, starts, s_seq, z, seed, action_noise, resets)
    if action_noise > 0:
        raise ValueError("--action-noise applies to AntMaze datasets only")
    finals = replay_finals(b, obs, act, starts, z, _pointmaze_rollout(b, maze, obs, seed))
    return replay_report(b, maze, obs, starts, s_seq, z, finals)
