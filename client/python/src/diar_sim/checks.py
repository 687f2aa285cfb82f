"""Sanity checks that a trained bundle learned something, run in real MuJoCo.

    python -m diar_sim.checks skill-replay --bundle DIR --dataset FILE.hdf5 [--segments 200]
    python -m diar_sim.checks value-map --bundle DIR --maze umaze --out v.png
    python -m diar_sim.checks loss-curves --run RUN_DIR --out DIR
    python -m diar_sim.checks sampler --server HOST:PORT --model NAME --bundle DIR --dataset FILE.hdf5 \
        [--sampler ddim:10 --sampler ddpm:5] [--segments 48] [--samples 64]
    python -m diar_sim.checks hold --server HOST:PORT --model NAME --bundle DIR --dataset FILE.hdf5 \
        [--states 32] [--samples 100] [--sampler ddpm:5]

* ``skill-replay``: encodes held-out dataset segments with the bundle's encoder (numpy
  re-implementation, :mod:`diar_sim.model_np`), puts the ball at each segment's start state and
  executes π(a | s, z) (mean) closed-loop for H steps in PointMaze; reports the mean final-position
  error against the dataset's s_{t+H}, the state decoder's prediction error, and two baselines:
  the dataset's own actions replayed open-loop (the simulator's reproducibility) and the policy
  with a latent of another segment (how much the latent matters).
* ``sampler``: compares the served samplers (``KIND:STEPS``; for ``ddpm`` STEPS are the extra
  steps at t = 1) on held-out dataset states. For each segment it asks the server for a plan with
  every candidate latent (``Plan``, same seed for every sampler) and reports how far the samples
  lie from the segment's own encoder latent against other segments' latents, their spread against
  the encoder's, the chosen latent's Q, and what happens when the chosen skill is executed in
  PointMaze for H steps: the distance to the state decoder's prediction ŝ_{t+H} (does the plan do
  what it promised?), the distance moved, and the progress toward the evaluation goal in maze
  cells (shortest path, 4-neighbour moves).
* ``hold``: why the ball does not stay at the goal once it arrives. Two sets of start states
  inside the goal radius: dataset states (moving, as the waypoint controller passes through) and
  states at rest. For each it asks the server for a plan with every candidate latent (no
  revaluation), executes *every* candidate's skill in PointMaze for H steps, and reports the
  fraction of the H post-step observations inside the radius (the D4RL reward) for the Q-chosen
  skill, for the best candidate in hindsight (an oracle over the same proposals), and over all
  candidates; how Q ranks the candidates that hold (Spearman per state); and how often
  revaluation would fire (V(s) > V(ŝ_{t+H}) of the chosen plan); and how far the candidates
  spread (per-dimension std of the latents) against the encoder's latents of the data's own
  segments from inside the radius (all of them, and the 16 whose start state is nearest to each
  moving start: the data's spread at one state), which also give the data's rate. A low oracle says the prior rarely proposes staying; a
  high oracle with a low choice says Q cannot tell.
* ``value-map``: V(x, y, vx = vy = 0) on a grid over the maze, drawn as a heat-map PNG with the
  walls and the evaluation goal; reports whether V rises toward the goal.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from .mazes import REWARD_THRESHOLD, get_maze, make_pointmaze, set_ball_state
from .model_np import Bundle


def _maze_from_attrs(f) -> str:
    env_id = f.attrs.get("env_id", "")
    if isinstance(env_id, bytes):
        env_id = env_id.decode()
    for name in ("umaze", "medium", "large"):
        if name in env_id:
            return name
    raise SystemExit(f"cannot tell the maze from the dataset attribute env_id={env_id!r}")


def _read_dataset(dataset: str):
    """(maze, observations (N, obs), actions (N, act)) of a D4RL-format HDF5 file."""
    import h5py

    with h5py.File(dataset, "r") as f:
        return _maze_from_attrs(f), f["observations"][:], f["actions"][:]


def _windows(b: Bundle, obs, act, starts):
    """The H-step windows starting at ``starts``: normalised states (S, H, obs) and actions
    (S, H, act)."""
    h = b.horizon
    return (np.stack([b.normalize(obs[t : t + h]) for t in starts]),
            np.stack([act[t : t + h] for t in starts]).astype(np.float64))


def _encoded_segments(b: Bundle, dataset: str, segments: int, seed: int):
    """``segments`` random H-step windows of the dataset, encoded: (maze, observations, actions,
    window starts, normalised window states (S, H, obs), encoder mean and std (S, latent))."""
    h = b.horizon
    maze, obs, act = _read_dataset(dataset)
    rng = np.random.default_rng(seed)
    starts = rng.integers(0, len(obs) - h - 1, size=segments)
    s_seq, a_seq = _windows(b, obs, act, starts)
    z, z_std = b.encode(s_seq, a_seq)
    return maze, obs, act, starts, s_seq, z, z_std


def skill_replay(bundle_dir: str, dataset: str, segments: int = 200, seed: int = 0) -> dict:
    b = Bundle(bundle_dir)
    h = b.horizon
    maze, obs, act, starts, s_seq, z, _ = _encoded_segments(b, dataset, segments, seed)
    pred, _ = b.predict_future(s_seq[:, 0], z)
    pred = b.denormalize(pred)
    target = obs[starts + h, :2]
    env = make_pointmaze(get_maze(maze), seed=seed)

    def rollout(t, latent=None, actions=None):
        if actions is None:
            return _execute_skill(env, b, obs[t], latent)[-1, :2]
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


def _execute_skill(env, b: Bundle, s0: np.ndarray, latent: np.ndarray) -> np.ndarray:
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


def _sampler_options(spec: str) -> dict:
    """Plan options for a ``KIND:STEPS`` sampler spec, without revaluation."""
    kind, steps = _parse_sampler(spec)
    return {"mode": "no_revaluation", "sampler": kind, "sampler_steps" if kind == "ddim" else "extra_steps": steps}


def _held_flags(env, b: Bundle, s0: np.ndarray, latents: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """For each latent (K, latent), whether each of its skill's H post-step observations from
    ``s0`` lies within the reward radius of ``goal`` (the D4RL reward): (K, H) bool."""
    return np.stack([np.linalg.norm(_execute_skill(env, b, s0, z)[:, :2] - goal, axis=1) <= REWARD_THRESHOLD
                     for z in latents])


def _parse_sampler(text: str) -> tuple[str, int]:
    kind, _, steps = text.partition(":")
    if kind not in ("ddim", "ddpm") or not steps.isdigit():
        raise SystemExit(f"--sampler {text!r}: expected ddim:STEPS or ddpm:EXTRA_STEPS")
    return kind, int(steps)


def sampler_check(server: str, model: str, bundle_dir: str, dataset: str, samplers: list[str],
                  segments: int = 48, samples: int = 64, seed: int = 0) -> dict:
    """See the module doc (``sampler``). Returns one row of statistics per sampler."""
    from .client import DiarClient

    b = Bundle(bundle_dir)
    h = b.horizon
    maze, obs, _, starts, _, z_enc, z_std = _encoded_segments(b, dataset, segments, seed)
    maze_spec = get_maze(maze)
    env = make_pointmaze(maze_spec, seed=seed)
    geo = _goal_path_distances(maze_spec)

    def cells_to_goal(xy):
        return geo[_cell_of(maze_spec.grid, xy[0], xy[1])]

    rows = {}
    with DiarClient(server) as c:
        c.wait_for_serving(timeout=120)
        for spec in samplers:
            opts = _sampler_options(spec)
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
                end = _execute_skill(env, b, obs[t], np.array(r.best.latent, dtype=np.float64))[-1, :2]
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


def hold_check(server: str, model: str, bundle_dir: str, dataset: str, states: int = 32, samples: int = 100,
               seed: int = 0, sampler: str | None = None) -> dict:
    """See the module doc (``hold``). Returns the data's rates and one row per start-state set.
    ``sampler`` is ``KIND:STEPS`` as in the sampler check; None keeps the bundle's default."""
    from .client import DiarClient

    opts = {"mode": "no_revaluation"} if sampler is None else _sampler_options(sampler)
    b = Bundle(bundle_dir)
    h = b.horizon
    maze, obs, act = _read_dataset(dataset)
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
    z_data, _ = b.encode(*_windows(b, obs, act, enc))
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
        z_nn, _ = b.encode(*_windows(b, obs, act, nn))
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
                flags = _held_flags(env, b, s0, z, goal)  # (K, H), candidates best first
                held = flags.mean(axis=1)
                spread.append(z.std(axis=0).mean())
                distinct.append(len(np.unique(flags.sum(axis=1))))
                chosen.append(held[0])
                oracle.append(held.max())
                every.append(held.mean())
                end_chosen.append(flags[0, -1])
                end_any.append(flags[:, -1].any())
                if distinct[-1] > 1:
                    rank_corr.append(_spearman_with_ties(q, held))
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


def _average_ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 0..n-1 with tied values sharing their mean rank."""
    order = np.argsort(x, kind="stable")
    ranks = np.empty(len(x))
    ranks[order] = np.arange(len(x))
    _, inv = np.unique(x, return_inverse=True)
    return (np.bincount(inv, ranks) / np.bincount(inv))[inv]


def _spearman_with_ties(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation with average ranks for ties (many skills hold for 0 steps)."""
    return float(np.corrcoef(_average_ranks(np.asarray(a)), _average_ranks(np.asarray(b)))[0, 1])


def _cell_distances(grid: np.ndarray, goal_cell: tuple[int, int]) -> np.ndarray:
    """Shortest-path distance (4-neighbour moves) from every free cell to ``goal_cell``."""
    from collections import deque

    dist = np.full(grid.shape, np.inf)
    dist[goal_cell] = 0
    q = deque([goal_cell])
    while q:
        r, c = q.popleft()
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            rr, cc = r + dr, c + dc
            if 0 <= rr < grid.shape[0] and 0 <= cc < grid.shape[1] and grid[rr, cc] == 0 and dist[rr, cc] == np.inf:
                dist[rr, cc] = dist[r, c] + 1
                q.append((rr, cc))
    return dist


def _cell_of(grid: np.ndarray, x, y) -> tuple:
    """The (row, column) of the grid cell holding world point(s) (x, y), clipped to the grid."""
    hgt, wid = grid.shape
    row = np.clip((hgt / 2 - np.asarray(y)).astype(int), 0, hgt - 1)
    col = np.clip((np.asarray(x) + wid / 2).astype(int), 0, wid - 1)
    return row, col


def _goal_path_distances(spec) -> np.ndarray:
    """Shortest-path distance in cells from every free cell to the evaluation goal's cell."""
    goal = spec.eval_goal_xy()
    return _cell_distances(spec.grid, tuple(int(i) for i in _cell_of(spec.grid, goal[0], goal[1])))


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra = np.argsort(np.argsort(a)).astype(float)
    rb = np.argsort(np.argsort(b + 1e-9 * np.arange(len(b)))).astype(float)
    return float(np.corrcoef(ra, rb)[0, 1])


def value_map(bundle_dir: str, maze: str, out: str, resolution: int = 24) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    b = Bundle(bundle_dir)
    spec = get_maze(maze)
    grid = spec.grid
    hgt, wid = grid.shape
    xs = np.linspace(-wid / 2, wid / 2, wid * resolution)
    ys = np.linspace(-hgt / 2, hgt / 2, hgt * resolution)
    xx, yy = np.meshgrid(xs, ys)
    states = np.stack([xx, yy, np.zeros_like(xx), np.zeros_like(xx)], axis=-1).reshape(-1, 4)
    v = b.value(b.normalize(states)).reshape(xx.shape)
    row, col = _cell_of(grid, xx, yy)
    free = grid[row, col] == 0
    goal = spec.eval_goal_xy()
    vm = np.where(free, v, np.nan)
    # Does V rise toward the goal? Rank correlation, over free cells, of the cell's mean V with
    # minus its shortest-path distance (in cells) to the goal cell.
    geo = _goal_path_distances(spec)
    cells = [(r, c) for r in range(hgt) for c in range(wid) if grid[r, c] == 0 and np.isfinite(geo[r, c])]
    cell_v = [np.nanmean(np.where((row == r) & (col == c), vm, np.nan)) for r, c in cells]
    corr = _spearman(np.array(cell_v), -np.array([geo[r, c] for r, c in cells]))
    fig, ax = plt.subplots(figsize=(wid * 0.9, hgt * 0.9))
    im = ax.imshow(vm, origin="lower", extent=(xs[0], xs[-1], ys[0], ys[-1]), cmap="viridis")
    for r in range(hgt):
        for c in range(wid):
            if grid[r, c]:
                ax.add_patch(plt.Rectangle((c - wid / 2, hgt / 2 - r - 1), 1, 1, color="0.25"))
    ax.plot(goal[0], goal[1], "r*", markersize=16, label="goal")
    ax.set_title(f"V(x, y, v=0) — {b.manifest['name']} ({maze})")
    fig.colorbar(im, ax=ax, shrink=0.8)
    ax.legend(loc="upper right")
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return {
        "maze": maze,
        "out": out,
        "v_min": float(np.nanmin(vm)),
        "v_max": float(np.nanmax(vm)),
        "v_at_goal": float(b.value(b.normalize(np.array([goal[0], goal[1], 0.0, 0.0])))),
        "spearman_v_vs_negative_path_distance": corr,
        "cells": len(cells),
    }


def loss_curves(run_dir: str, out_dir: str) -> dict:
    """One PNG per stage from ``RUN_DIR/metrics/<stage>.jsonl`` (training and validation losses)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from pathlib import Path

    keys = {"vae": ["loss", "action_nll", "kl", "state_nll", "prior", "val_loss"],
            "diffusion": ["loss", "val_loss"], "qv": ["loss_q", "loss_v", "td_abs"]}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = {}
    for stage, ks in keys.items():
        path = Path(run_dir) / "metrics" / f"{stage}.jsonl"
        if not path.exists():
            continue
        rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        fig, ax = plt.subplots(figsize=(7, 4))
        for k in ks:
            pts = [(r["step"], r[k]) for r in rows if k in r]
            if pts:
                ax.plot(*zip(*pts), label=k, marker="o" if k.startswith("val") else None, markersize=3)
        ax.set_xlabel("step")
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_title(f"{stage} losses")
        ax.legend()
        fig.savefig(out / f"loss_{stage}.png", dpi=110, bbox_inches="tight")
        plt.close(fig)
        written[stage] = str(out / f"loss_{stage}.png")
    return written


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m diar_sim.checks", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("skill-replay")
    r.add_argument("--bundle", required=True)
    r.add_argument("--dataset", required=True)
    r.add_argument("--segments", type=int, default=200)
    r.add_argument("--seed", type=int, default=0)
    v = sub.add_parser("value-map")
    v.add_argument("--bundle", required=True)
    v.add_argument("--maze", default="umaze", choices=["umaze", "medium", "large"])
    v.add_argument("--out", required=True)
    lc = sub.add_parser("loss-curves")
    lc.add_argument("--run", required=True)
    lc.add_argument("--out", required=True)
    sc = sub.add_parser("sampler")
    sc.add_argument("--server", required=True)
    sc.add_argument("--model", default="")
    sc.add_argument("--bundle", required=True)
    sc.add_argument("--dataset", required=True)
    sc.add_argument("--sampler", action="append", help="KIND:STEPS, repeatable (default ddim:10 and ddpm:5)")
    sc.add_argument("--segments", type=int, default=48)
    sc.add_argument("--samples", type=int, default=64)
    sc.add_argument("--seed", type=int, default=0)
    hc = sub.add_parser("hold")
    hc.add_argument("--server", required=True)
    hc.add_argument("--model", default="")
    hc.add_argument("--bundle", required=True)
    hc.add_argument("--dataset", required=True)
    hc.add_argument("--states", type=int, default=32)
    hc.add_argument("--samples", type=int, default=100)
    hc.add_argument("--seed", type=int, default=0)
    hc.add_argument("--sampler", default=None, help="KIND:STEPS (default: the bundle's sampler)")
    a = ap.parse_args(argv)
    if a.cmd == "hold":
        res = hold_check(a.server, a.model, a.bundle, a.dataset, a.states, a.samples, a.seed, a.sampler)
    elif a.cmd == "sampler":
        res = sampler_check(a.server, a.model, a.bundle, a.dataset, a.sampler or ["ddim:10", "ddpm:5"],
                            a.segments, a.samples, a.seed)
    elif a.cmd == "skill-replay":
        res = skill_replay(a.bundle, a.dataset, a.segments, a.seed)
    elif a.cmd == "loss-curves":
        res = loss_curves(a.run, a.out)
    else:
        res = value_map(a.bundle, a.maze, a.out)
    json.dump(res, sys.stdout, indent=2)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
