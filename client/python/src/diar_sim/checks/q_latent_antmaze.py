"""``q-latent``: does Q use its latent? Stage 3's answer on the data themselves (AntMaze).

The rank check (:mod:`.rank_antmaze`) measures Q on the prior's candidates, out of the data. This
check asks the in-distribution question first, with no server and no simulation: on ``segments``
random H-step windows of the dataset (within one episode each), with the window's **own** latent
(the encoder's posterior mean, as the replay buffer holds it), does

* the advantage ``A = min(Q1, Q2)(s, z) - V(s)`` order the windows by the **path progress** they
  actually made (the drop in shortest-path distance to the evaluation goal over the window,
  metres; :func:`.rank_antmaze.fine_path_distances`)?
* Q tell the window's own latent from another window's? ``q_own_minus_other``: the mean of
  ``Q(s, z_own) - Q(s, z_other)`` with ``z_other`` a seeded permutation of the windows' latents,
  and its mean absolute value (how much Q moves at all when z changes);
* V itself carry the progress (``V(s_{t+H}) - V(s_t)``, Spearman): the bound a ranker built on V
  could reach;
* Q fit the z-dependent part of its own target: Spearman of A with
  ``gamma^H V(s_{t+H}) - V(s_t)`` (the target's advantage where a window earns no reward;
  ``gamma`` = ``discount`` per step);
* V resolve a metre: on a larger sample of dataset states (``STATE_SAMPLE`` per window),
  ``value_per_metre`` is minus the least-squares slope of V(s) against the path distance over
  the band, and ``value_spread_in_bin`` the median, over 0.5 m x 0.5 m bins of the torso's
  (x, y) holding at least 5 states, of V's std within the bin: how much V varies with everything
  but the position (posture, joint velocities, heading). Their ratio,
  ``value_spread_in_metres``, is that spread in metres of path: where it is as large as the
  progress that separates a good skill from a poor one, no V-based comparison of skills (Q's
  targets, a ``future_value`` ranker, revaluation) can tell them apart. ``spearman_standing_value_gain_progress``
  ranks the windows by the gain of V of the standing ant at their start and end (x, y)
  (:func:`.value_map_antmaze.standing_states`, a probe off the data's states, so only its
  ranking is reported): what a V of the position alone would say.

With ``awr_betas``, the report also says what stage 2's optional advantage weights
(``diffusion.advantage_temperature = beta``, ``diffusion.advantage = "q"``) would do to these
windows: the weights ``min(exp(beta * A), 100)`` scaled to mean 1, and per band the share of the
total weight it gets (against its share of the windows), Kish's effective sample fraction within
it, and the weighted mean progress (against the unweighted): whether the weights pick better
skills within a band, or only move the training weight between bands.

A Q whose advantage has no rank correlation with progress and whose own-vs-other gap is ~0
ignores z: ranking candidates by it is ranking by noise. Rank correlations use average ranks for ties (windows that hover at the
goal all make 0 m of progress on the path grid).
"""

from __future__ import annotations

import numpy as np

from ..model_np import Bundle
from ..model_np_planning import load_planning_networks
from .rank_antmaze import fine_path_distances
from .ranks import spearman_with_ties as spearman
from .segments import encoded_segments

#: Dataset states drawn per window for the value's resolution (``value_per_metre``, ``value_spread_in_bin``).
STATE_SAMPLE = 20
#: Side (m) of the (x, y) bins of ``value_spread_in_bin``, and the fewest states a bin needs.
BIN_SIZE, BIN_MIN_STATES = 0.5, 5

#: Bands of start distance to the goal (metres of path), the last one open.
BANDS = ((0.0, 4.0), (4.0, 12.0), (12.0, 18.0), (18.0, np.inf))


def _band_name(lo: float, hi: float) -> str:
    return f"{lo:g}-{hi:g}m" if np.isfinite(hi) else f">{lo:g}m"


def _in_band(d, lo: float, hi: float):
    """Distances in (lo, hi]; the first band (lo = 0) also holds the goal itself (0 m)."""
    return np.isfinite(d) & (d <= hi) & ((d > lo) if lo > 0 else True)


def _value_resolution(d, v, bins, lo: float, hi: float) -> dict:
    """V per metre of path and V's spread within (x, y) bins, over the states of a band."""
    m = _in_band(d, lo, hi)
    if m.sum() < 3 or np.ptp(d[m]) == 0:
        return {"value_states": int(m.sum())}
    d, v = d[m], v[m]
    per_metre = -float(np.polyfit(d, v, 1)[0])
    _, inverse, counts = np.unique(bins[m], axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    spreads = [float(v[inverse == k].std()) for k in np.flatnonzero(counts >= BIN_MIN_STATES)]
    spread = float(np.median(spreads)) if spreads else None  # None, not NaN: reports compare equal
    return {"value_states": int(m.sum()), "value_bins": len(spreads), "value_per_metre": per_metre,
            "value_spread_in_bin": spread,
            "value_spread_in_metres": spread / per_metre if spread is not None and per_metre > 0 else None}


#: Cap on one window's AWR weight before the weights are scaled to mean 1 (``diffusion.advantage_max_weight``'s default).
AWR_MAX_WEIGHT = 100.0


def awr_bands(advantage, progress, d0, betas) -> list:
    """Per beta and band of start distance ``d0``: weight share, effective sample fraction and
    weighted progress of the AWR weights ``min(exp(beta * A), AWR_MAX_WEIGHT)`` (mean 1) over the
    windows with a finite progress."""
    ok = np.isfinite(progress)
    a, p, d = np.asarray(advantage, float)[ok], np.asarray(progress, float)[ok], np.asarray(d0, float)[ok]
    out = []
    for beta in betas:
        w = np.exp(np.minimum(beta * a, np.log(AWR_MAX_WEIGHT)))
        w = w / w.mean()
        bands = {}
        for lo, hi in BANDS:
            m = _in_band(d, lo, hi)
            if not m.any():
                bands[_band_name(lo, hi)] = {"windows": 0}
                continue
            wm = w[m]
            bands[_band_name(lo, hi)] = {
                "windows": int(m.sum()),
                "window_share": float(m.mean()),
                "weight_share": float(wm.sum() / w.sum()),
                "effective_sample_fraction": float(wm.sum() ** 2 / (wm ** 2).sum() / m.sum()),
                "progress_m": float(p[m].mean()),
                "weighted_progress_m": float((wm * p[m]).sum() / wm.sum()),
            }
        out.append({"beta": float(beta), "effective_sample_fraction": float(len(w) / (w ** 2).sum()), "bands": bands})
    return out


def q_latent_antmaze(bundle_dir: str, dataset: str, segments: int = 2000, seed: int = 0,
                     discount: float = 0.995, awr_betas=()) -> dict:
    """See the module doc. ``dataset``: an AntMaze HDF5 file (its ``env_id`` picks the maze);
    ``discount``: Q/V's per-step discount (``qv.gamma``); ``awr_betas``: temperatures of stage 2's
    advantage weights to report on (none by default)."""
    from ..antmaze.env import AntMazeEnv
    from .value_map_antmaze import antmaze_map, goal_region, standing_states

    b = Bundle(bundle_dir)
    q, _ = load_planning_networks(bundle_dir)
    maze, obs, _, starts, _, z, _ = encoded_segments(b, dataset, segments, seed)
    h = b.horizon
    amap = antmaze_map(maze)
    dist = fine_path_distances(amap, goal_region(amap)[2])
    d0, d1 = dist(obs[starts, :2]), dist(obs[starts + h, :2])
    progress = d0 - d1
    s0, s1 = b.normalize(obs[starts]), b.normalize(obs[starts + h])
    q_own = q.min_q(s0, z)
    q_other = q.min_q(s0, z[np.random.default_rng(seed + 1).permutation(len(z))])
    v0, v1 = b.value(s0), b.value(s1)
    advantage, value_gain, gap = q_own - v0, v1 - v0, q_own - q_other
    env = AntMazeEnv(amap)
    stand0 = b.value(b.normalize(standing_states(env, obs[starts, :2])))
    stand1 = b.value(b.normalize(standing_states(env, obs[starts + h, :2])))
    target_advantage = discount**h * v1 - v0
    rows = np.random.default_rng(seed + 2).integers(0, len(obs), STATE_SAMPLE * len(starts))
    d_rows = dist(obs[rows, :2])
    v_rows = b.value(b.normalize(obs[rows]))
    bins = np.floor(obs[rows, :2] / BIN_SIZE).astype(np.int64)
    ok = np.isfinite(progress)
    bands = {}
    for lo, hi in BANDS:
        m = ok & _in_band(d0, lo, hi)
        n = int(m.sum())
        row = {"windows": n}
        if n >= 3:
            row.update({
                "progress_m": float(progress[m].mean()),
                "spearman_advantage_progress": spearman(advantage[m], progress[m]),
                "spearman_value_gain_progress": spearman(value_gain[m], progress[m]),
                "q_own_minus_other": float(gap[m].mean()),
                "q_own_minus_other_abs": float(np.abs(gap[m]).mean()),
                "advantage_std": float(advantage[m].std()),
                "q_std": float(q_own[m].std()),
                "spearman_advantage_value_target": spearman(advantage[m], target_advantage[m]),
                "spearman_standing_value_gain_progress": spearman(stand1[m] - stand0[m], progress[m]),
            })
            row.update(_value_resolution(d_rows, v_rows, bins, lo, hi))
        bands[_band_name(lo, hi)] = row
    report = {
        "maze": maze,
        "model": b.manifest["name"],
        "segments": int(ok.sum()),
        "horizon": h,
        "spearman_advantage_progress": spearman(advantage[ok], progress[ok]),
        "spearman_value_gain_progress": spearman(value_gain[ok], progress[ok]),
        "q_own_minus_other_abs": float(np.abs(gap[ok]).mean()),
        "bands": bands,
    }
    if len(awr_betas):
        report["awr"] = awr_bands(advantage, progress, d0, awr_betas)
    return report
