"""``skill-replay``: does the decoder policy reproduce the dataset segment its latent encodes?"""

from __future__ import annotations

import numpy as np

from ..mazes import get_maze, make_pointmaze, set_ball_state
from ..model_np import Bundle
from .execute import execute_skill
from .segments import encoded_segments


def skill_replay(bundle_dir: str, dataset: str, segments: int = 200, seed: int = 0) -> dict:
    b = Bundle(bundle_dir)
    h = b.horizon
    maze, obs, act, starts, s_seq, z, _ = encoded_segments(b, dataset, segments, seed)
    pred, _ = b.predict_future(s_seq[:, 0], z)
    pred = b.denormalize(pred)
    target = obs[starts + h, :2]
    env = make_pointmaze(get_maze(maze), seed=seed)

    def rollout(t, latent=None, actions=None):
        if actions is None:
            return execute_skill(env, b, obs[t], latent)[-1, :2]
        set_ball_state(env, obs[t, :2], obs[t, 2:])
        for k in range(h):
            s = env.point_env.step(np.asarray(actions[k], dtype=np.float64))[0]
        return s[:2]

    policy_err, data_err, shuffled_err = [], [], []
    for i, t in enumerate(starts):
        policy_err.append(np.linalg.norm(rollout(t, latent=z[i]) - target[i]))
        data_err.append(np.linalg.norm(rollout(t, actions=act[t : t + h]) - target[i]))
        shuffled_err.append(np.linalg.norm(rollout(t, latent=z[(i + 1) % segments]) - target[i]))
    moved = np.linalg.norm(target - obs[starts, :2], axis=1)
    return {
        "maze": maze,
        "segments": int(segments),
        "horizon": h,
        "mean_displacement_in_data": float(moved.mean()),
        "policy_final_position_error": float(np.mean(policy_err)),
        "policy_final_position_error_median": float(np.median(policy_err)),
        "dataset_actions_replayed_error": float(np.mean(data_err)),
        "other_segment_latent_error": float(np.mean(shuffled_err)),
        "state_decoder_position_error": float(np.linalg.norm(pred[:, :2] - target, axis=1).mean()),
    }
