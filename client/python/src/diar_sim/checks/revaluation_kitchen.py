"""``revaluation`` on kitchen: why Adaptive Revaluation's test fails as often as it does.

Episodes run through the server in mode ``no_revaluation`` (every latent runs its H steps), so
the trajectory does not depend on the test, while each answer still reports V(s_now)
(``v_current``) and the executing plan's V(ŝ_{t+H}) (``v_future``). At step h of a plan made at
s_t the test is ``gap = V(s_{t+h}) - V(ŝ_{t+H}) > margin``. The gap splits into two parts, both
measured on the same episodes:

* **progress**: V(s_{t+h}) - V(s_{t+H}), with s_{t+H} the state the plan really reached (the next
  plan's ``v_current``). A V that rises along a skill makes it negative;
* **prediction**: V(s_{t+H}) - V(ŝ_{t+H}), V of the reached state against V of the state
  decoder's prediction of it. Positive means the prediction looks worse to V than the real end.

It also reports how well V orders the agent's own states: the rank correlation of V(s_t) with
the realised discounted sum of the data's reward (the number of targets satisfied at each step,
as the datasets label it; an episode that ends with all four done is continued at 4 per step).

With ``bundle`` and ``dataset`` it repeats the split on the data's own H-step windows (numpy,
:mod:`diar_sim.model_np`): ŝ_{t+H} is the state decoder's mean for the window's own encoder
latent, s_{t+H} the window's real end, so the prediction's error is measured where the decoder
was trained, without the planner's choice of latent."""

from __future__ import annotations

import numpy as np

from ..kitchen import model as km
from ..kitchen.env import KitchenEnv
from ..kitchen.tasks import get_task
from .ranks import spearman_with_ties
from .segments import dataset_windows, read_episodes, window_starts

PERCENTILES = [5, 25, 50, 75, 95]


def percentiles(x) -> dict:
    """The 5th, 25th, 50th, 75th and 95th percentiles of ``x``, keyed by their rank as a string."""
    return dict(zip(map(str, PERCENTILES), np.percentile(x, PERCENTILES).tolist()))


def data_windows(bundle: str, dataset: str, windows: int = 2000, seed: int = 0) -> dict:
    """V's view of the state decoder on ``windows`` random dataset windows within one
    demonstration each: V(s_{t+H}) − V(s_t) (progress) and V(s_{t+H}) − V(ŝ_{t+H}) (prediction)."""
    from ..model_np import Bundle

    b = Bundle(bundle)
    h = b.horizon
    obs, act, ends = read_episodes(dataset)
    starts = window_starts(len(obs), h, windows, np.random.default_rng(seed), ends)
    s_seq, a_seq = dataset_windows(b, obs, act, starts)
    z, _ = b.encode(s_seq, a_seq)
    s0, s1 = b.normalize(obs[starts]), b.normalize(obs[starts + h])
    v0, v1, vp = b.value(s0), b.value(s1), b.value(b.predict_future(s0, z)[0])
    return {"windows": int(len(starts)), "progress_percentiles": percentiles(v1 - v0),
            "prediction_percentiles": percentiles(v1 - vp), "test_fails": float(np.mean(v0 > vp))}


def trace_episode(c, model: str, env: KitchenEnv, seed: int, steps: int = km.MAX_EPISODE_STEPS,
                  mode: str = "no_revaluation") -> dict:
    """One episode (env and server seeded with ``seed``) in ``mode``: per step the plan step,
    V(s_now), V(ŝ_{t+H}), the number of targets satisfied at s_now, and the server's re-plan reason."""
    s, _ = env.reset(seed=seed)
    ep = c.start_episode(model=model, seed=seed, options={"mode": mode})
    rows = []
    done = False
    try:
        for _ in range(steps):
            r = c.act(ep.episode_id, s)
            satisfied = len(km.completed(s, env.tasks))
            rows.append((r.plan_step, r.v_current, r.v_future, satisfied, r.replan_reason, r.resamples))
            s, _, done, _, _ = env.step(np.asarray(r.action))
            if done:
                break
    finally:
        c.end_episode(ep.episode_id)
    plan_step, v_now, v_fut, sat, reason, resamples = (np.array(x) for x in zip(*rows))
    return {"plan_step": plan_step, "v_now": v_now, "v_future": v_fut, "satisfied": sat, "reason": reason,
            "resamples": resamples, "terminated": bool(done), "completed": len(env.completed)}


def return_to_go(sat: np.ndarray, terminated: bool, gamma: float, n_targets: int) -> np.ndarray:
    """G_t = sum_k gamma^k sat_{t+k} over the episode's steps, continued at ``n_targets`` per step
    after an episode that terminated (all targets done); a truncated episode adds nothing."""
    g = np.zeros(len(sat))
    tail = n_targets / (1.0 - gamma) if terminated else 0.0
    for t in range(len(sat) - 1, -1, -1):
        tail = sat[t] + gamma * tail
        g[t] = tail
    return g


def revaluation_kitchen(server: str, model: str, env_name: str, episodes: int = 20, seed: int = 0,
                        gamma: float = 0.995, margins=(0.0, 10.0, 20.0, 50.0, 100.0),
                        steps: int = km.MAX_EPISODE_STEPS, bundle: str | None = None,
                        dataset: str | None = None) -> dict:
    """See the module doc. ``gamma`` is the bundle's per-step discount (qv.gamma); ``steps``
    shortens the episodes (tests)."""
    from ..client import DiarClient

    task = get_task(env_name)
    with DiarClient(server) as c:
        c.wait_for_serving(timeout=120)
        info = c.get_model(model)
        horizon = int(info.horizon)
        eps = [trace_episode(c, model, KitchenEnv(tasks=task.targets), seed + i, steps) for i in range(episodes)]

    gap, progress, prediction, at_h = [], [], [], []
    v_all, g_all = [], []
    for e in eps:
        ps, vn, vf = e["plan_step"], e["v_now"], e["v_future"]
        starts = np.flatnonzero(ps == 0)
        for i, t0 in enumerate(starts):
            # The plan's real end: the next plan's first step (a plan cut by the episode's end has none).
            if i + 1 >= len(starts):
                break
            t1 = starts[i + 1]
            for t in range(t0, t1):
                gap.append(vn[t] - vf[t])
                progress.append(vn[t] - vn[t1])
                prediction.append(vn[t1] - vf[t])
                at_h.append(ps[t])
        v_all.append(vn)
        g_all.append(return_to_go(e["satisfied"], e["terminated"], gamma, len(task.targets)))
    gap, progress, prediction, at_h = map(np.asarray, (gap, progress, prediction, at_h))
    v_all, g_all = np.concatenate(v_all), np.concatenate(g_all)
    by_h = {int(h): {"fires": float(np.mean(gap[at_h == h] > 0)), "gap_median": float(np.median(gap[at_h == h]))}
            for h in np.unique(at_h)}
    out = {
        "env": task.d4rl_env_id, "model": model, "episodes": episodes, "seed": seed, "horizon": horizon,
        "steps": int(len(gap)),
        "tasks_completed_mean": float(np.mean([e["completed"] for e in eps])),
        "v_scale": {"median": float(np.median(v_all)), "iqr": float(np.subtract(*np.percentile(v_all, [75, 25])))},
        "fires_at_margin": {str(m): float(np.mean(gap > m)) for m in margins},
        "gap_percentiles": percentiles(gap),
        "progress_percentiles": percentiles(progress),
        "prediction_percentiles": percentiles(prediction),
        "prediction_below_reached": float(np.mean(prediction > 0)),
        "by_plan_step": by_h,
        # None when the realised reward-to-go is constant (no target ever satisfied).
        "v_vs_return_to_go_spearman": spearman_with_ties(v_all, g_all) if np.ptp(g_all) > 0 else None,
    }
    if bundle and dataset:
        out["data_windows"] = data_windows(bundle, dataset, seed=seed)
    return out
