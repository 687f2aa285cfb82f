"""``sampler``: the served samplers compared on held-out dataset states (see :mod:`diar_sim.checks`)."""

from __future__ import annotations

import numpy as np

from ..mazes import get_maze, make_pointmaze
from ..model_np import Bundle
from .execute import execute_skill
from .maze_paths import cell_of, goal_path_distances
from .segments import encoded_segments


def sampler_options(spec: str) -> dict:
    """Plan options for a ``KIND:STEPS`` sampler spec, without revaluation."""
    kind, steps = parse_sampler(spec)
    return {"mode": "no_revaluation", "sampler": kind, "sampler_steps" if kind == "ddim" else "extra_steps": steps}


def parse_sampler(text: str) -> tuple[str, int]:
    kind, _, steps = text.partition(":")
    if kind not in ("ddim", "ddpm") or not steps.isdigit():
        raise SystemExit(f"--sampler {text!r}: expected ddim:STEPS or ddpm:EXTRA_STEPS")
    return kind, int(steps)


def sampler_check(server: str, model: str, bundle_dir: str, dataset: str, samplers: list[str],
                  segments: int = 48, samples: int = 64, seed: int = 0) -> dict:
    """See the module doc (``sampler``). Returns one row of statistics per sampler."""
    from ..client import DiarClient

    b = Bundle(bundle_dir)
    h = b.horizon
    maze, obs, _, starts, _, z_enc, z_std = encoded_segments(b, dataset, segments, seed)
    maze_spec = get_maze(maze)
    env = make_pointmaze(maze_spec, seed=seed)
    geo = goal_path_distances(maze_spec)

    def cells_to_goal(xy):
        return geo[cell_of(maze_spec.grid, xy[0], xy[1])]

    rows = {}
    with DiarClient(server) as c:
        c.wait_for_serving(timeout=120)
        for spec in samplers:
            opts = sampler_options(spec)
            own, other, q_best, q_mean, follow, moved, norms, progress = [], [], [], [], [], [], [], []
            pooled = []
            for i, t in enumerate(starts):
                r = c.plan(obs[t], model=model, num_samples=samples, seed=seed * 100_003 + i, options=opts,
                           timeout=600)
                z = np.array([list(cand.latent) for cand in r.candidates], dtype=np.float64)
                pooled.append(z)
                d = np.linalg.norm(z[:, None, :] - z_enc[None, :, :], axis=-1)  # (samples, segments)
                own.append(d[:, i].mean())
                other.append(np.delete(d, i, axis=1).mean())
                norms.append(np.linalg.norm(z, axis=1).mean())
                qs = np.array([cand.q for cand in r.candidates])
                q_best.append(r.best.q)
                q_mean.append(qs.mean())
                end = execute_skill(env, b, obs[t], np.array(r.best.latent, dtype=np.float64))[-1, :2]
                follow.append(np.linalg.norm(end - np.array(r.predicted_future_state[:2])))
                moved.append(np.linalg.norm(end - obs[t, :2]))
                before, after = cells_to_goal(obs[t, :2]), cells_to_goal(end)
                if np.isfinite(before) and np.isfinite(after):
                    progress.append(before - after)
            pooled = np.concatenate(pooled)
            rows[spec] = {
                "mean_dist_to_own_encoder_latent": float(np.mean(own)),
                "mean_dist_to_other_encoder_latents": float(np.mean(other)),
                "sample_norm_mean": float(np.mean(norms)),
                "marginal_std_over_encoder": float(np.mean(pooled.std(axis=0) / z_enc.std(axis=0))),
                "q_best_mean": float(np.mean(q_best)),
                "q_mean": float(np.mean(q_mean)),
                "executed_vs_predicted_error": float(np.mean(follow)),
                "executed_vs_predicted_error_median": float(np.median(follow)),
                "executed_distance_moved": float(np.mean(moved)),
                "executed_progress_to_goal_cells": float(np.mean(progress)) if progress else None,
            }
    return {
        "maze": maze,
        "model": model,
        "segments": int(segments),
        "samples_per_segment": int(samples),
        "encoder_latent_norm_mean": float(np.linalg.norm(z_enc, axis=1).mean()),
        "encoder_std_mean": float(z_std.mean()),
        "data_distance_moved": float(np.linalg.norm(obs[starts + h, :2] - obs[starts, :2], axis=1).mean()),
        "samplers": rows,
    }
