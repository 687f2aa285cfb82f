#!/usr/bin/env python3
"""Markdown rows for docs/results.md from `diar-eval --out` JSON files.

    .venv/bin/python scripts/results_table.py eval/*.json
    .venv/bin/python scripts/results_table.py --compact docs/results eval/*.json   # also keep copies
    .venv/bin/python scripts/results_table.py --merge docs/results/x.json shard*.json   # join shards

One row per file: model, mode, n, sampler, guidance / revaluation margin when set, seeds × episodes, the D4RL score (mean ± std over
seeds), the first-reach score (the reference code's protocol, see `diar_sim.evaluate`), success,
median first-reach step, held fraction, re-plans per episode and wall time. Every column is
recomputed from the per-episode records by ``diar_sim.evaluate.summarize``, the function diar-eval
reports with, so files written before diar-eval reported the first-reach score get it too.

``--compact DIR`` also writes each file to DIR without the per-episode server summaries and
latency samples (about 80 bytes per episode), which is what docs/results/ holds: enough to
recompute every column of the table.

``--merge OUT`` joins the given files, shards of one evaluation (``diar-eval --first-seed`` /
``--first-episode``), into OUT in the compact form (``diar_sim.evaluate.merge_results`` checks
that they are shards of the same thing) and prints its row.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from diar_sim.evaluate import merge_results, summarize  # the scores exactly as diar-eval computes them


def row(path: Path) -> str:
    r = json.loads(path.read_text())
    per_seed, o = summarize(r["maze"], r["episodes"])
    opts = r["config"].get("resolved_options") or r["config"].get("requested_options") or {}
    sampler = opts.get("sampler", "?")
    sampler += f"-{opts.get('sampler_steps')}" if sampler == "ddim" else f" T+{opts.get('extra_steps', 0)}"
    extra = [f"guidance {opts['guidance_weight']}" for _ in [0] if opts.get("guidance_weight")]
    extra += [f"margin {opts['revaluation_margin']}" for _ in [0] if opts.get("revaluation_margin")]
    rp = o["replans_per_episode"]
    nan = float("nan")
    return (
        f"| {r['model']['name']} | {opts.get('mode', '?')} | {opts.get('num_samples', '?')} | {sampler} | "
        f"{', '.join(extra) or '—'} | "
        f"{len(per_seed)} × {o['episodes'] // len(per_seed)} | "
        f"{o['normalized_score_mean']:.1f} ± {o['normalized_score_std_over_seeds']:.1f} | "
        f"{o['first_reach_score_mean']:.1f} ± {o['first_reach_score_std_over_seeds']:.1f} | {o['success_rate']:.2f} | "
        f"{nan if o['first_reach_step_median'] is None else o['first_reach_step_median']:.0f} | "
        f"{nan if o['held_fraction_mean'] is None else o['held_fraction_mean']:.2f} | "
        f"{rp['horizon']:.1f}, {rp['revaluation']:.1f} | {r['timing']['wall_s']:.0f} s |"
    )


EPISODE_KEYS = ("seed", "episode", "return", "first_success_step", "steps", "replans", "tasks")


def write_compact(r: dict, out: Path) -> None:
    keys = ("env", "maze", "model", "config", "d4rl", "overall", "per_seed", "timing", "versions", "merged_from")
    keep = {k: r[k] for k in keys if k in r}
    keep["episodes"] = [{k: e[k] for k in EPISODE_KEYS if k in e} for e in r["episodes"]]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(keep, separators=(",", ":")) + "\n")


def main(argv: list[str]) -> int:
    out_dir = merged = None
    if argv[:1] == ["--compact"] and len(argv) >= 2:
        out_dir, argv = Path(argv[1]), argv[2:]
    elif argv[:1] == ["--merge"] and len(argv) >= 2:
        merged, argv = Path(argv[1]), argv[2:]
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv else 2
    if out_dir is not None:
        for p in argv:
            write_compact(json.loads(Path(p).read_text()), out_dir / Path(p).name)
    if merged is not None:
        try:
            write_compact(merge_results([json.loads(Path(p).read_text()) for p in argv]), merged)
        except ValueError as e:
            print(f"results_table.py: cannot merge: {e}", file=sys.stderr)
            return 1
        argv = [str(merged)]
    print("| model | mode | n | sampler | options | seeds × episodes | D4RL score | first-reach score | success | "
          "first reach (median step) | held | re-plans / episode (horizon, revaluation) | wall |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for p in argv:
        print(row(Path(p)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
