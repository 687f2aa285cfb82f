#!/usr/bin/env python3
"""Markdown rows for docs/results.md from `diar-eval --out` JSON files.

    .venv/bin/python scripts/results_table.py eval/*.json
    .venv/bin/python scripts/results_table.py --compact docs/results eval/*.json   # also keep copies
    .venv/bin/python scripts/results_table.py --merge docs/results/x.json shard*.json   # join shards

One row per file: model, mode, n, sampler, guidance / revaluation margin when set, seeds × episodes, the D4RL score (mean ± std over
seeds), the first-reach score (the reference code's protocol, see `diar_sim.evaluate`), success,
median first-reach step, held fraction, re-plans per episode and wall time. Files written before
diar-eval reported the first-reach score are rescored from their per-episode records
(`first_success_step`), with the same rule.

``--compact DIR`` also writes each file to DIR without the per-episode server summaries and
latency samples (about 80 bytes per episode), which is what docs/results/ holds: enough to
recompute every column of the table.

``--merge OUT`` joins the given files, shards of one evaluation (``diar-eval --first-seed`` /
``--first-episode``), into OUT in the compact form (``diar_sim.evaluate.merge_results`` checks
that they are shards of the same thing) and prints its row.
"""
from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

from diar_sim.envs import normalized_score as norm  # D4RL's normalisation, as diar-eval applies it
from diar_sim.evaluate import merge_results
from diar_sim.mazes import get_maze


def pstd(xs: list[float]) -> float:
    return statistics.pstdev(xs) if len(xs) > 1 else 0.0


def row(path: Path) -> str:
    r = json.loads(path.read_text())
    maze, eps = r["maze"], r["episodes"]
    horizon = get_maze(maze).horizon
    seeds = sorted({e["seed"] for e in eps})
    d4rl = [norm(maze, statistics.mean(e["return"] for e in eps if e["seed"] == s)) for s in seeds]
    reach = []
    for s in seeds:
        credit = [horizon - e["first_success_step"] if e["first_success_step"] is not None else 0.0
                  for e in eps if e["seed"] == s]
        reach.append(norm(maze, statistics.mean(credit)))
    arrived = [e for e in eps if e["first_success_step"] is not None]
    held = [e["return"] / (e["steps"] - e["first_success_step"]) for e in arrived]
    opts = r["config"].get("resolved_options") or r["config"].get("requested_options") or {}
    sampler = opts.get("sampler", "?")
    sampler += f"-{opts.get('sampler_steps')}" if sampler == "ddim" else f" T+{opts.get('extra_steps', 0)}"
    extra = [f"guidance {opts['guidance_weight']}" for _ in [0] if opts.get("guidance_weight")]
    extra += [f"margin {opts['revaluation_margin']}" for _ in [0] if opts.get("revaluation_margin")]
    rp = r["overall"]["replans_per_episode"]
    per_seed = len(eps) // len(seeds)
    return (
        f"| {r['model']['name']} | {opts.get('mode', '?')} | {opts.get('num_samples', '?')} | {sampler} | "
        f"{', '.join(extra) or '—'} | "
        f"{len(seeds)} × {per_seed} | {statistics.mean(d4rl):.1f} ± {pstd(d4rl):.1f} | "
        f"{statistics.mean(reach):.1f} ± {pstd(reach):.1f} | {len(arrived) / len(eps):.2f} | "
        f"{statistics.median(e['first_success_step'] for e in arrived) if arrived else float('nan'):.0f} | "
        f"{statistics.mean(held) if held else float('nan'):.2f} | "
        f"{rp['horizon']:.1f}, {rp['revaluation']:.1f} | {r['timing']['wall_s']:.0f} s |"
    )


EPISODE_KEYS = ("seed", "episode", "return", "first_success_step", "steps", "replans")


def write_compact(r: dict, out: Path) -> None:
    keys = ("env", "maze", "model", "config", "d4rl", "overall", "per_seed", "timing", "versions", "merged_from")
    keep = {k: r[k] for k in keys if k in r}
    keep["episodes"] = [{k: e[k] for k in EPISODE_KEYS} for e in r["episodes"]]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(keep, separators=(",", ":")) + "\n")


def main(argv: list[str]) -> int:
    out_dir = merged = None
    if argv[:1] == ["--compact"] and len(argv) >= 2:
        out_dir, argv = Path(argv[1]), argv[2:]
    elif argv[:1] == ["--merge"] and len(argv) >= 2:
        merged, argv = Path(argv[1]), argv[2:]
    if not argv:
        print(__doc__)
        return 2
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
