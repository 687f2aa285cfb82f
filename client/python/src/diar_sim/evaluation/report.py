"""The text report ``diar-eval`` prints from a result."""

from __future__ import annotations

def format_report(res: dict) -> str:
    o, lat = res["overall"], res.get("latency_ms") or {}
    m = res["model"]
    cfg = res["config"]
    opts = cfg.get("resolved_options") or {}
    lines = [
        f"{res['env']}: model {m['name']} v{m['version']}"
        + (" [RANDOM WEIGHTS]" if m["random_weights"] else "")
        + f", mode {opts.get('mode', '?')}, {opts.get('num_samples', '?')} samples, "
        f"{opts.get('sampler', '?')}/{opts.get('sampler_steps', '?')}, {cfg['transport']}"
        + (f" x{cfg['concurrent']} at once" if cfg.get("concurrent", 1) > 1 else "")
        + ("" if cfg["full_length"] else f"  (SHORTENED to {cfg['max_steps']} steps: not a D4RL score)"),
        "",
        f"{'seed':>4} {'episodes':>8} {'score':>7} {'return mean ± std':>20} {'success':>8} "
        f"{'replans/ep start/horizon/reval':>31}",
    ]
    for s in res["per_seed"]:
        r = s["replans_per_episode"]
        lines.append(
            f"{s['seed']:>4} {s['episodes']:>8} {s['normalized_score']:>7.1f} "
            f"{s['return_mean']:>10.1f} ± {s['return_std']:<7.1f} {s['success_rate']:>8.2f} "
            f"{r['start']:>12.1f} / {r['horizon']:.1f} / {r['revaluation']:.1f}"
        )
    r = o["replans_per_episode"]
    if res.get("kitchen"):
        lines += ["", *_kitchen_scores(res)]
    elif res.get("antmaze"):
        lines += ["", *_antmaze_scores(res)]
    else:
        lines += _maze2d_scores(res)
    lines.append(
        f"replans per episode: start {r['start']:.2f}, horizon {r['horizon']:.2f}, revaluation {r['revaluation']:.2f}")
    _latency_lines(lines, res, lat)
    return "\n".join(lines)


def _kitchen_scores(res: dict) -> list[str]:
    """Kitchen's score lines: 25 x tasks completed; the first-reach score is the same number."""
    o = res["overall"]
    per_task = o.get("per_task_rate")
    lines = [
        f"D4RL normalized score = 25 x tasks completed: {o['normalized_score_mean']:.1f} ± "
        f"{o['normalized_score_std_over_seeds']:.1f} (mean ± std over {len(res['per_seed'])} seeds; "
        f"std over episodes {o['normalized_score_std_over_episodes']:.1f})",
        f"tasks completed per episode {o['tasks_completed_mean']:.2f} of {len(res['kitchen']['targets'])} "
        f"({', '.join(res['kitchen']['targets'])}); all four in {o['all_tasks_rate']:.3f} of {o['episodes']} episodes",
        "first-reach score (reference code's kitchen loop: rewards summed, x 25): the same number as the D4RL score",
    ]
    if per_task:
        lines.insert(2, "episodes completing each target: " + ", ".join(f"{t} {r:.2f}" for t, r in per_task.items()))
    return lines


def _antmaze_scores(res: dict) -> list[str]:
    """AntMaze's score lines: 100 x success rate, the first-reach score being the same number."""
    o = res["overall"]
    st = o.get("steps_to_goal") or {}
    same = o.get("first_reach_is_d4rl_score")
    return [
        f"D4RL normalized score = 100 x success rate: {o['normalized_score_mean']:.1f} ± "
        f"{o['normalized_score_std_over_seeds']:.1f} (mean ± std over {len(res['per_seed'])} seeds; "
        f"std over episodes {o['normalized_score_std_over_episodes']:.1f})",
        f"success rate (goal within {res['antmaze']['goal_radius']} m, episode terminated there): "
        f"{o['success_rate']:.3f} over {o['episodes']} episodes",
        "first-reach score (reference code's AntMaze loop: the reward at termination, 0/1): "
        + ("the same number as the D4RL score, not a second score" if same else
           f"{o['first_reach_score_mean']:.1f} ± {o['first_reach_score_std_over_seeds']:.1f} (DIFFERS: episodes "
           "did not end at the goal?)"),
        (f"steps to goal (reached episodes, n={st['count']}): p50 {st['p50']:.0f}  p90 {st['p90']:.0f}  "
         f"p99 {st['p99']:.0f}  max {st['max']:.0f} of {res['config']['max_steps']}") if st.get("count")
        else f"steps to goal: no episode reached the goal in {res['config']['max_steps']} steps",
    ]


def _maze2d_scores(res: dict) -> list[str]:
    o = res["overall"]
    return [
        "",
        f"D4RL normalized score: {o['normalized_score_mean']:.1f} ± {o['normalized_score_std_over_seeds']:.1f} "
        f"(mean ± std over {len(res['per_seed'])} seeds; std over episodes {o['normalized_score_std_over_episodes']:.1f})",
        f"raw return: {o['return_mean']:.2f} ± {o['return_std']:.2f} over {o['episodes']} episodes "
        f"(D4RL min {res['d4rl']['ref_min_score']}, max {res['d4rl']['ref_max_score']})",
        f"first-reach score (reference code's protocol: T - k from the first reward on): "
        f"{o['first_reach_score_mean']:.1f} ± {o['first_reach_score_std_over_seeds']:.1f}",
        f"success rate (goal reached at least once): {o['success_rate']:.3f}"
        + (f"; first reach at step {o['first_reach_step_median']:.0f} (median), then {100 * o['held_fraction_mean']:.0f} % "
           "of the steps in the goal" if o["first_reach_step_median"] is not None else ""),
    ]


def _latency_lines(lines: list[str], res: dict, lat: dict) -> None:
    for key, label in (("all", "all calls"), ("replan_calls", "re-planning calls"), ("plain_calls", "other calls")):
        p = lat.get(key, {})
        if p.get("count"):
            lines.append(f"latency ({label}, client ms, n={p['count']}): p50 {p['p50']:.3f}  p90 {p['p90']:.3f}  "
                         f"p99 {p['p99']:.3f}  max {p['max']:.3f}")
    for key, label in (("server_time_per_step", "per step"), ("server_time_replan_step", "re-planning steps"),
                       ("server_time_plain_step", "other steps")):
        p = lat.get(key, {})
        if p.get("count"):
            lines.append(f"server time, {label} (ms, n={p['count']}): p50 {p['p50']:.3f}  p99 {p['p99']:.3f}  "
                         f"max {p['max']:.3f}")
    t = res["timing"]
    lines.append(f"wall {t['wall_s']:.1f} s, {t['env_steps_per_s']:.0f} env steps/s"
                 + (f" ({lat['unit']})" if lat else f" (merged from {len(res.get('merged_from', []))} shards)"))
