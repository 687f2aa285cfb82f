"""``hold``: why the ball does not stay at the goal once it arrives (see :mod:`diar_sim.checks`)."""

from __future__ import annotations

import numpy as np

from ..mazes import REWARD_THRESHOLD, get_maze, make_pointmaze
from ..model_np import Bundle
from .execute import held_flags
from .ranks import spearman_with_ties
from .sampler import sampler_options
from .segments import dataset_windows, read_dataset


def hold_check(server: str, model: str, bundle_dir: str, dataset: str, states: int = 32, samples: int = 100,
               seed: int = 0, sampler: str | None = None) -> dict:
    """See the module doc (``hold``). Returns the data's rates and one row per start-state set.
    ``sampler`` is ``KIND:STEPS`` as in the sampler check; None keeps the bundle's default."""
    from ..client import DiarClient

    opts = {"mode": "no_revaluation"} if sampler is None else sampler_options(sampler)
    b = Bundle(bundle_dir)
    h = b.horizon
    maze, obs, act, _ = read_dataset(dataset)
    spec = get_maze(maze)
    goal = spec.eval_goal_xy()
    inside = np.linalg.norm(obs[:, :2] - goal, axis=1) <= REWARD_THRESHOLD
    starts = np.flatnonzero(inside[: len(obs) - h])
    if len(starts) == 0:
        raise SystemExit(f"no state of {dataset} lies within {REWARD_THRESHOLD} of the goal")
    # Post-step observations t+1..t+H, as the reward is computed.
    data_windows = inside[starts[:, None] + np.arange(1, h + 1)]
    rng = np.random.default_rng(seed)
    # The spread of the encoder's latents over the data's own segments from inside the radius.
    enc = rng.choice(starts, size=min(256, len(starts)), replace=False)
    z_data, _ = b.encode(*dataset_windows(b, obs, act, enc))
    moving_at = rng.choice(starts, size=min(states, len(starts)), replace=False)
    moving = obs[moving_at].astype(np.float64)
    # The data's own spread at (nearly) the same state: the encoder's latents of the 16 segments
    # whose start is nearest to each moving start state (normalised units; other windows only).
    starts_n = b.normalize(obs[starts])
    near_std = []
    for t in moving_at:
        d = np.linalg.norm(starts_n - b.normalize(obs[t]), axis=1)
        d[np.abs(starts - t) < h] = np.inf
        nn = starts[np.argsort(d)[:16]]
        z_nn, _ = b.encode(*dataset_windows(b, obs, act, nn))
        near_std.append(z_nn.std(axis=0).mean())
    radius = REWARD_THRESHOLD * np.sqrt(rng.uniform(0, 1, states))
    angle = rng.uniform(0, 2 * np.pi, states)
    at_rest = np.zeros((states, obs.shape[1]))
    at_rest[:, 0] = goal[0] + radius * np.cos(angle)
    at_rest[:, 1] = goal[1] + radius * np.sin(angle)
    env = make_pointmaze(spec, seed=seed)

    rows = {}
    with DiarClient(server) as c:
        c.wait_for_serving(timeout=120)
        for name, set_states in (("moving", moving), ("at_rest", at_rest)):
            chosen, oracle, every, end_chosen, end_any, rank_corr, fires, pred_err = [], [], [], [], [], [], [], []
            spread, distinct = [], []
            for i, s0 in enumerate(set_states):
                r = c.plan(s0, model=model, num_samples=samples, top_k=samples, seed=seed * 100_003 + i,
                           options=opts, timeout=600)
                z = np.array([list(cand.latent) for cand in r.candidates], dtype=np.float64)
                q = np.array([cand.q for cand in r.candidates])
                flags = held_flags(env, b, s0, z, goal)  # (K, H), candidates best first
                held = flags.mean(axis=1)
                spread.append(z.std(axis=0).mean())
                distinct.append(len(np.unique(flags.sum(axis=1))))
                chosen.append(held[0])
                oracle.append(held.max())
                every.append(held.mean())
                end_chosen.append(flags[0, -1])
                end_any.append(flags[:, -1].any())
                if distinct[-1] > 1:
                    rank_corr.append(spearman_with_ties(q, held))
                v_now = float(b.value(b.normalize(s0)))
                fires.append(r.HasField("v_future") and v_now > r.v_future)
                pred, _ = b.predict_future(b.normalize(s0), z[0])
                pred_err.append(np.linalg.norm(b.denormalize(pred)[:2] - np.array(r.predicted_future_state[:2])))
            rows[name] = {
                "states": len(set_states),
                "held_fraction_chosen": float(np.mean(chosen)),
                "held_fraction_oracle": float(np.mean(oracle)),
                "held_fraction_all_candidates": float(np.mean(every)),
                "ends_inside_chosen": float(np.mean(end_chosen)),
                "ends_inside_any_candidate": float(np.mean(end_any)),
                "spearman_q_vs_held": float(np.mean(rank_corr)) if rank_corr else None,
                "states_with_varied_candidates": len(rank_corr),
                "distinct_held_counts_per_state": float(np.mean(distinct)),
                "candidate_latent_std": float(np.mean(spread)),
                "revaluation_fires": float(np.mean(fires)),
                "numpy_vs_served_prediction_error": float(np.max(pred_err)),
            }
    return {
        "maze": maze,
        "model": model,
        "sampler": sampler or "bundle default",
        "samples_per_state": int(samples),
        "goal": [float(goal[0]), float(goal[1])],
        "data_states_inside": int(len(starts)),
        "data_held_fraction": float(data_windows.mean()),
        "data_ends_inside": float(data_windows[:, -1].mean()),
        "data_latent_std_inside": float(z_data.std(axis=0).mean()),
        "data_latent_std_near_state": float(np.mean(near_std)),
        "sets": rows,
    }
