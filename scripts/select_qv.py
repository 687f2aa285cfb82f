#!/usr/bin/env python3
"""Pick one of several stage-3 runs by their held-out TD error, an offline number.

    python3 scripts/select_qv.py runs/km-v20k runs/km-v20k-q1 runs/km-v20k-q2

Every RUN is a `diar train` run directory whose stage 3 finished (`RUN/summary.json` has a `qv`
block). They should share stages 1 and 2 (the same skill model and denoiser) and differ only in
stage 3's seed or settings; the script checks that the skill and denoiser weights are the same
files, byte for byte, and refuses otherwise.

It prints, per run, the Q/V seed, the held-out |TD| at the last step (`final_val_td`: the mean
|Q − target| on the held-out segments, in return units), the training |TD| (smoothed) and V's
mean, sorted by the held-out error, and names the run with the lowest. The evaluation env is
never consulted: an offline-RL bundle must not be chosen by its online returns. Kitchen's stage 3
spreads widely over seeds on the same stages 1 and 2 (docs/results_kitchen.md, sixth round), and
this is the rule its shipped bundles were chosen by.
"""
from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

SHARED = ("skill.safetensors", "denoiser.safetensors")


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _number(block: dict, key: str) -> float:
    v = block.get(key)
    return float("nan") if v is None else float(v)


def rows(runs: list[Path]) -> list[dict]:
    out = []
    for run in runs:
        summary = json.loads((run / "summary.json").read_text())
        qv = summary.get("qv")
        if not qv or qv.get("final_val_td") is None:
            raise SystemExit(f"{run}: no finished stage 3 with a held-out TD error in summary.json")
        cfg = json.loads((run / "train_config.json").read_text())
        manifest = run / "bundle" / "manifest.json"
        dataset = json.loads(manifest.read_text())["dataset"]["name"] if manifest.exists() else None
        out.append({
            "dataset": dataset,
            "run": str(run),
            "seed": cfg.get("seed"),
            "val_td": float(qv["final_val_td"]),
            "train_td": _number(qv, "final_td_abs_ema"),
            "v_mean": _number(qv, "final_v_mean_ema"),
            "shared": tuple(_sha(run / "weights" / f) for f in SHARED),
        })
    first = out[0]
    for r in out[1:]:
        if r["dataset"] != first["dataset"]:
            raise SystemExit(f"{r['run']}: trained on {r['dataset']}, {first['run']} on {first['dataset']}; "
                             "TD errors under different rewards are not comparable")
        if r["shared"] != first["shared"]:
            raise SystemExit(f"{r['run']}: its skill or denoiser differs from {first['run']}'s; "
                             "the held-out TD errors of different stages 1 and 2 are not comparable")
    return sorted(out, key=lambda r: r["val_td"])


def main(argv: list[str]) -> int:
    if len(argv) < 2 or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    table = rows([Path(a) for a in argv])
    print("| run | Q/V seed | held-out TD | training TD | V mean |")
    print("|---|---|---|---|---|")
    for r in table:
        print(f"| {r['run']} | {r['seed']} | {r['val_td']:.2f} | {r['train_td']:.2f} | {r['v_mean']:.1f} |")
    print(f"pick: {table[0]['run']} (lowest held-out TD, {table[0]['val_td']:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
