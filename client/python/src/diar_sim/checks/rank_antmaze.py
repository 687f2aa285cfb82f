"""``rank``: which ranker picks the skill that gets the ant furthest, measured in MuJoCo.

For ``states`` dataset states (drawn uniformly, seeded, from windows that do not span an
episode's end and start between ``min_goal_distance`` and ``max_goal_distance`` m of path from
the goal; a band far from the goal picks the rarely visited states near the evaluation start) it asks the
server for a plan with every candidate latent (``Plan``, mode ``no_revaluation``, ``samples``
candidates, with their min(Q1, Q2)), sets the exact dataset state in MuJoCo
(``set_state(obs[:15], obs[15:])``) and executes *every* candidate's skill π(a | s, z) (mean,
numpy re-implementation) closed-loop for H steps. The ground truth of a candidate is its
**progress**: the drop in shortest-path distance to the evaluation goal (metres, over free
space at 0.5 m resolution, 4-neighbour moves) from the start to the torso's end position. Each
ranker's choice is then scored by the progress of the skill it picks:

* ``q``: argmax of min(Q1, Q2) (the paper's ranker);
* ``future_value``: argmax of V(f(s, z)), V of the state decoder's predicted end state;
* ``true_end_value``: argmax of V of the *real* end state (an oracle for V alone);
* ``first_sample``: the first candidate, i.e. one prior sample (n = 1);
* ``oracle``: the best progress among the candidates.

It reports the mean progress of each choice, the per-state Spearman correlation of each score
with progress, and the flips. A ranker below ``first_sample`` ranks worse than no ranking.
"""

from __future__ import annotations

import numpy as np

from ..model_np import Bundle
from .ranks import spearman
from .segments import read_dataset, window_starts

#: Free-space resolution of the path distances (grid points per 4 m cell side).
PATH_RESOLUTION = 8


def fine_path_distances(amap, goal_xy):
    """``dist(xy)``: the shortest-path distance (m) from (..., 2) points to ``goal_xy`` over the
    map's free space at ``CELL_SIZE / PATH_RESOLUTION`` resolution (inf in walls)."""
    from ..antmaze.maps import CELL_SIZE
    from .maze_paths import cell_distances

    r = PATH_RESOLUTION
    fine = np.kron(amap.grid, np.ones((r, r), dtype=np.int8))
    step = CELL_SIZE / r
    x0, _, y0, _ = amap.extent()

    def index(xy):
        xy = np.asarray(xy, dtype=np.float64)
        row = np.clip(((xy[..., 1] - y0) / step).astype(int), 0, fine.shape[0] - 1)
        col = np.clip(((xy[..., 0] - x0) / step).astype(int), 0, fine.shape[1] - 1)
        return row, col

    g = index(goal_xy)
    d = cell_distances(fine, (int(g[0]), int(g[1]))) * step
    return lambda xy: d[index(xy)]


def _walk_first_samples(server, model, b: Bundle, env, starts, plans: int, seed: int) -> np.ndarray:
    """The states (S, 29) reached from each start after ``plans`` skills of one served prior sample
    each, executed closed-loop for H steps (seeded per start and plan)."""
    from ..client import DiarClient
    from .skill_replay_antmaze import antmaze_rollout

    out = []
    with DiarClient(server) as c:
        c.wait_for_serving(timeout=120)
        for i, s in enumerate(starts):
            s = np.asarray(s, dtype=np.float64)
            for k in range(plans):
                r = c.plan(s, model=model, num_samples=1, seed=(seed * 100_003 + i) * 1_009 + k,
                           options={"mode": "no_revaluation"}, timeout=600)
                s = antmaze_rollout(b, env, s[None])(0, latent=np.asarray(r.best.latent, dtype=np.float64))
            out.append(s)
    return np.array(out)


def rank_check_antmaze(server: str, model: str, bundle_dir: str, dataset: str, states: int = 48,
                       samples: int = 32, seed: int = 0, min_goal_distance: float = 4.0,
                       max_goal_distance: float = np.inf, from_reset: bool = False, warmup_plans: int = 0) -> dict:
    """See the module doc. ``dataset``: an AntMaze HDF5 file (its ``env_id`` picks the maze).
    ``from_reset``: start from the evaluation env's resets (D4RL's start: the ant at rest at the
    origin with reset noise, one seeded reset per state) instead of dataset states, and then, with
    ``warmup_plans`` K, from where K skills of one prior sample each (the n = 1 planner without
    revaluation, closed loop) took the ant: the states the agent itself visits."""
    from ..antmaze.env import AntMazeEnv, torso_upright
    from ..antmaze.maps import MAPS
    from ..antmaze.tasks import get_task
    from ..client import DiarClient
    from .skill_replay_antmaze import antmaze_rollout
    from .value_map_antmaze import antmaze_map, goal_region

    b = Bundle(bundle_dir)
    h = b.horizon
    maze, obs, _, resets = read_dataset(dataset)
    task = get_task(maze)
    eval_map = antmaze_map(maze)
    _, _, goal = goal_region(eval_map)
    dist = fine_path_distances(eval_map, goal)
    env = AntMazeEnv(MAPS[task.generation_map], seed=seed)
    data_progress = None
    if from_reset:
        reset_env = AntMazeEnv(eval_map, seed=seed)
        obs = np.array([reset_env.reset(seed=seed * 100_003 + i)[0] for i in range(states)])
        starts = np.arange(states)
        if warmup_plans:
            obs = _walk_first_samples(server, model, b, env, obs, warmup_plans, seed)
    else:
        rng = np.random.default_rng(seed)
        pool = window_starts(len(obs), h, 400 * states, rng, resets)
        d0 = dist(obs[pool, :2])
        pool = pool[np.isfinite(d0) & (d0 > min_goal_distance) & (d0 <= max_goal_distance)]
        if len(pool) < states:
            raise SystemExit(f"{dataset}: only {len(pool)} usable start states")
        starts = pool[:states]
        data_progress = float(np.mean(dist(obs[starts, :2]) - dist(obs[starts + h, :2])))
    rollout = antmaze_rollout(b, env, obs)

    names = ("q", "future_value", "true_end_value", "first_sample", "oracle")
    chosen = {k: [] for k in names}
    corr = {k: [] for k in ("q", "future_value", "true_end_value")}
    mean_progress, flipped = [], []
    with DiarClient(server) as c:
        c.wait_for_serving(timeout=120)
        for i, t in enumerate(starts):
            s0 = obs[t].astype(np.float64)
            r = c.plan(s0, model=model, num_samples=samples, top_k=samples, seed=seed * 100_003 + i,
                       options={"mode": "no_revaluation"}, timeout=600)
            cands = sorted(r.candidates, key=lambda cand: cand.index)  # draw order: index 0 = first sample
            z = np.array([list(cand.latent) for cand in cands], dtype=np.float64)
            q = np.array([cand.q for cand in cands])
            s0n = b.normalize(s0)
            pred, _ = b.predict_future(np.broadcast_to(s0n, (len(z), len(s0n))), z)
            v_pred = b.value(pred)
            ends = np.array([rollout(t, latent=zk) for zk in z])
            v_end = b.value(b.normalize(ends))
            progress = dist(s0[:2]) - dist(ends[:, :2])
            progress = np.where(np.isfinite(progress), progress, np.nan)
            ok = np.nan_to_num(progress, nan=-np.inf)
            scores = {"q": q, "future_value": v_pred, "true_end_value": v_end}
            for k, sc in scores.items():
                chosen[k].append(progress[int(np.argmax(sc))])
                if np.nanstd(progress) > 0:
                    corr[k].append(spearman(sc, ok))
            chosen["first_sample"].append(progress[0])
            chosen["oracle"].append(np.nanmax(progress))
            mean_progress.append(np.nanmean(progress))
            flipped.append(np.mean([torso_upright(e[:15]) < 0 for e in ends]))
    return {
        "maze": maze,
        "model": model,
        "states": int(states),
        "samples_per_state": int(samples),
        "horizon": h,
        "min_goal_distance_m": float(min_goal_distance),
        "max_goal_distance_m": float(max_goal_distance),
        "from_reset": bool(from_reset),
        "warmup_plans": int(warmup_plans) if from_reset else 0,
        "data_progress_m": data_progress,
        "progress_m_of_choice": {k: float(np.nanmean(v)) for k, v in chosen.items()},
        "progress_m_all_candidates": float(np.mean(mean_progress)),
        "spearman_with_progress": {k: (float(np.mean(v)) if v else None) for k, v in corr.items()},
        "flipped_fraction": float(np.mean(flipped)),
    }
