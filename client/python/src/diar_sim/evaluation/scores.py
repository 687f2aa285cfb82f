"""Scores of an evaluation from its per-episode records: per-seed rows, the overall block,
latency percentiles, and the merge of shards."""

from __future__ import annotations

import numpy as np

from .episodes import REASONS
from .tasks import eval_task

def percentiles(xs, scale: float = 1.0) -> dict:
    """p50/p90/p99/max/mean/count of ``xs`` times ``scale``."""
    a = np.asarray(xs, dtype=np.float64) * scale
    if a.size == 0:
        return {"count": 0}
    p50, p90, p99 = np.percentile(a, [50, 90, 99])
    return {"count": int(a.size), "mean": float(a.mean()), "p50": float(p50), "p90": float(p90),
            "p99": float(p99), "max": float(a.max())}


def summarize(task, episodes: list[dict]) -> tuple[list[dict], dict]:
    """Per-seed rows and the overall block of a result from its per-episode records (the
    ``episodes`` list of a result, or its compacted form: ``seed``, ``return``,
    ``first_success_step``, ``steps`` and ``replans`` are all it reads). ``task``: an
    :class:`~.tasks.EvalTask` or its name (a result's ``"maze"`` field).

    Kitchen: the score is 25 x tasks completed and the first-reach score the same number (the
    reference code's loop sums the rewards); the overall block adds ``tasks_completed_mean``,
    ``all_tasks_rate`` and, when the records name their subtasks (``tasks``), ``per_task_rate``
    (the fraction of episodes that completed each target); ``steps_to_goal`` there counts the steps to the first completed task.

    AntMaze (an env that terminates at the goal): the score is 100 x the success rate; the
    first-reach score is computed by the same rule and is the same number (see
    :data:`~.tasks.ANTMAZE_FIRST_REACH`); the held fraction is None; the overall block adds
    ``steps_to_goal`` (percentiles of the steps taken by the episodes that reached the goal)."""
    task = eval_task(task)
    normalized_score = task.normalized_score
    horizon_credit = task.first_reach_credit
    per_seed = []
    for seed in sorted({e["seed"] for e in episodes}):
        eps = [e for e in episodes if e["seed"] == seed]
        rets = np.array([e["return"] for e in eps])
        per_seed.append({
            "seed": seed,
            "episodes": len(eps),
            "normalized_score": normalized_score(float(rets.mean())),
            "first_reach_score": normalized_score(float(np.mean([horizon_credit(e) for e in eps]))),
            "return_mean": float(rets.mean()),
            "return_std": float(rets.std()),
            "success_rate": float(np.mean([e["first_success_step"] is not None for e in eps])),
            "replans_per_episode": {r: float(np.mean([e["replans"].get(r, 0) for e in eps])) for r in REASONS},
        })
    rets = np.array([e["return"] for e in episodes])
    seed_scores = np.array([s["normalized_score"] for s in per_seed])
    reach_scores = np.array([s["first_reach_score"] for s in per_seed])
    reached = [e for e in episodes if e["first_success_step"] is not None]
    held = [e["return"] / (e["steps"] - e["first_success_step"]) for e in reached]
    held_applies = bool(reached) and not task.terminates_at_goal  # AntMaze's episode ends on arrival
    overall = {
        "normalized_score_mean": float(seed_scores.mean()),
        "normalized_score_std_over_seeds": float(seed_scores.std()),
        "normalized_score_std_over_episodes": float(np.std([normalized_score(r) for r in rets])),
        "first_reach_score_mean": float(reach_scores.mean()),
        "first_reach_score_std_over_seeds": float(reach_scores.std()),
        "first_reach_step_median": float(np.median([e["first_success_step"] for e in reached])) if reached else None,
        "held_fraction_mean": float(np.mean(held)) if held_applies else None,
        "return_mean": float(rets.mean()),
        "return_std": float(rets.std()),
        "success_rate": len(reached) / len(episodes),
        "replans_per_episode": {r: float(np.mean([e["replans"].get(r, 0) for e in episodes])) for r in REASONS},
        "episodes": len(episodes),
        "steps": int(sum(e["steps"] for e in episodes)),
    }
    if task.is_kitchen:
        n_targets = task.ref_max_score
        overall["tasks_completed_mean"] = float(rets.mean())
        overall["all_tasks_rate"] = float(np.mean(rets >= n_targets))
        if all("tasks" in e for e in episodes):
            targets = task.info()["targets"]
            overall["per_task_rate"] = {g: float(np.mean([g in e["tasks"] for e in episodes])) for g in targets}
    if task.terminates_at_goal:
        overall["steps_to_goal"] = percentiles([e["first_success_step"] + 1 for e in reached])
        # the same numbers by construction (steps - k = 1 = the return of a reached episode): checked, not assumed
        overall["first_reach_is_d4rl_score"] = bool(np.allclose(reach_scores, seed_scores))
    return per_seed, overall


def merge_results(parts: list[dict]) -> dict:
    """One result from shards of the same evaluation (``--first-seed`` / ``--first-episode``
    splits): same env, model manifest and resolved options, no episode twice, and the same number
    of episodes for every seed. Scores are recomputed from the joined episodes; latencies, which
    cannot be joined from percentiles, are dropped; wall time is the shards' sum."""
    if not parts:
        raise ValueError("nothing to merge")
    first = parts[0]
    for key, get in (("env", lambda r: r["env"]), ("model manifest", lambda r: r["model"]["manifest_sha256"]),
                     ("options", lambda r: r["config"].get("resolved_options")),
                     ("episode length", lambda r: r["config"]["max_steps"])):
        if any(get(r) != get(first) for r in parts[1:]):
            raise ValueError(f"shards differ in {key}")
    episodes = [e for r in parts for e in r["episodes"]]
    keys = [(e["seed"], e["episode"]) for e in episodes]
    if len(set(keys)) != len(keys):
        raise ValueError("an episode appears in more than one shard")
    episodes.sort(key=lambda e: (e["seed"], e["episode"]))
    per_seed, overall = summarize(first["maze"], episodes)
    counts = {s["episodes"] for s in per_seed}
    if len(counts) != 1:
        raise ValueError(f"seeds have different episode counts: { {s['seed']: s['episodes'] for s in per_seed} }")
    config = dict(first["config"], episodes=counts.pop(), first_episode=min(e["episode"] for e in episodes),
                  seeds=[s["seed"] for s in per_seed])
    wall = sum(r["timing"]["wall_s"] for r in parts)
    return dict(first, config=config, overall=overall, per_seed=per_seed, episodes=episodes, latency_ms=None,
                timing={"wall_s": wall, "env_steps_per_s": overall["steps"] / wall if wall > 0 else None},
                merged_from=[{"seeds": r["config"]["seeds"], "first_episode": r["config"].get("first_episode", 0),
                              "episodes": r["config"]["episodes"]} for r in parts])
