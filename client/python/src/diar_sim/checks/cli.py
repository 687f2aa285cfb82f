"""Command line of the checks (``python -m diar_sim.checks CHECK ...``; see :mod:`diar_sim.checks`)."""

from __future__ import annotations

import argparse
import json
import sys

from .demo_replay_kitchen import demo_replay_kitchen
from .hold import hold_check
from .loss_curves import loss_curves
from .margin import ALPHAS, margin_check
from .q_latent_antmaze import q_latent_antmaze
from .rank_antmaze import rank_check_antmaze
from .revaluation_kitchen import revaluation_kitchen
from .sampler import sampler_check
from .skill_replay import skill_replay
from .value_map import value_map
from .value_map_antmaze import ANTMAZE_MAZES


def main(argv=None) -> int:
    from . import __doc__ as doc

    ap = argparse.ArgumentParser(prog="python -m diar_sim.checks", description=doc.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("skill-replay")
    r.add_argument("--bundle", required=True)
    r.add_argument("--dataset", required=True,
                   help="maze2d-* (PointMaze) or antmaze-* (D4RL's ant) HDF5 file, told apart by its env_id attribute")
    r.add_argument("--segments", type=int, default=200)
    r.add_argument("--seed", type=int, default=0, help="seeds the segments' draw and the env")
    r.add_argument("--action-noise", type=float, default=0.0,
                   help="AntMaze: also replay the data's actions plus fresh N(0, σ²) noise (the generator's is 0.2)")
    v = sub.add_parser("value-map")
    v.add_argument("--bundle", required=True)
    v.add_argument("--maze", default="umaze", choices=["umaze", "medium", "large", *ANTMAZE_MAZES],
                   help="maze2d layout, or antmaze-* for an AntMaze bundle (29-dim observations)")
    v.add_argument("--out", required=True)
    v.add_argument("--resolution", type=int, default=None,
                   help="grid points per cell side (default 24 for maze2d's 1 m cells, 8 for AntMaze's 4 m)")
    lc = sub.add_parser("loss-curves")
    lc.add_argument("--run", required=True)
    lc.add_argument("--out", default=None, help="copy the PNGs here as loss_<stage>.png")
    lc.add_argument("--diar-bin", default=None, help="the Rust diar binary (default: $DIAR_BIN, PATH, target/release)")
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
    rk = sub.add_parser("rank")
    rk.add_argument("--server", required=True)
    rk.add_argument("--model", default="")
    rk.add_argument("--bundle", required=True)
    rk.add_argument("--dataset", required=True, help="an AntMaze HDF5 file (its env_id picks the maze)")
    rk.add_argument("--states", type=int, default=48)
    rk.add_argument("--samples", type=int, default=32)
    rk.add_argument("--seed", type=int, default=0)
    rk.add_argument("--min-goal-distance", type=float, default=4.0, help="metres of path (default 4)")
    rk.add_argument("--max-goal-distance", type=float, default=float("inf"), help="metres of path (default no limit)")
    rk.add_argument("--from-reset", action="store_true",
                    help="start from the evaluation env's resets (the ant at rest at D4RL's start) instead of dataset states")
    rk.add_argument("--warmup-plans", type=int, default=0,
                    help="with --from-reset: first walk this many one-sample skills (the agent's own states)")
    ql = sub.add_parser("q-latent")
    ql.add_argument("--bundle", required=True)
    ql.add_argument("--dataset", required=True, help="an AntMaze HDF5 file (its env_id picks the maze)")
    ql.add_argument("--segments", type=int, default=2000)
    ql.add_argument("--seed", type=int, default=0)
    ql.add_argument("--discount", type=float, default=0.995, help="Q/V's per-step discount: qv.gamma (default 0.995), or qv.gamma ** (1 / H) for qv.discount = per_segment")
    ql.add_argument("--awr-beta", type=float, action="append", default=[],
                    help="also report stage 2's advantage weights at this temperature (repeatable)")
    dr = sub.add_parser("demo-replay")
    dr.add_argument("--bundle", required=True)
    dr.add_argument("--dataset", required=True, help="a kitchen HDF5 file (its targets pick the eval env's tasks)")
    dr.add_argument("--demos", type=int, default=10)
    dr.add_argument("--seed", type=int, default=0, help="seeds the env's observation noise")
    rv = sub.add_parser("revaluation")
    rv.add_argument("--server", required=True)
    rv.add_argument("--model", default="")
    rv.add_argument("--env", required=True, help="kitchen-complete | kitchen-partial | kitchen-mixed")
    rv.add_argument("--episodes", type=int, default=20)
    rv.add_argument("--seed", type=int, default=0, help="episode i uses env and server seed SEED + i")
    rv.add_argument("--gamma", type=float, default=0.995, help="Q/V's per-step discount (qv.gamma)")
    rv.add_argument("--bundle", default=None, help="with --dataset: also split the test on the data's own windows")
    rv.add_argument("--dataset", default=None, help="the kitchen HDF5 file the bundle was trained on")
    mg = sub.add_parser("margin", help="Adaptive Revaluation's margin from the data's own windows (offline)")
    mg.add_argument("--bundle", required=True)
    mg.add_argument("--dataset", required=True, help="the HDF5 file the bundle was trained on")
    mg.add_argument("--windows", type=int, default=4000)
    mg.add_argument("--seed", type=int, default=0)
    mg.add_argument("--alpha", type=float, action="append", default=None,
                    help=f"interruption rate of the data's windows to calibrate for (repeatable; default {list(ALPHAS)})")
    a = ap.parse_args(argv)
    if a.cmd == "margin":
        res = margin_check(a.bundle, a.dataset, a.windows, a.seed, tuple(a.alpha or ALPHAS))
    elif a.cmd == "revaluation":
        res = revaluation_kitchen(a.server, a.model, a.env, a.episodes, a.seed, a.gamma,
                                  bundle=a.bundle, dataset=a.dataset)
    elif a.cmd == "demo-replay":
        res = demo_replay_kitchen(a.bundle, a.dataset, a.demos, a.seed)
    elif a.cmd == "q-latent":
        res = q_latent_antmaze(a.bundle, a.dataset, a.segments, a.seed, a.discount, a.awr_beta)
    elif a.cmd == "rank":
        res = rank_check_antmaze(a.server, a.model, a.bundle, a.dataset, a.states, a.samples, a.seed,
                                 a.min_goal_distance, a.max_goal_distance, a.from_reset,
                                 a.warmup_plans)
    elif a.cmd == "hold":
        res = hold_check(a.server, a.model, a.bundle, a.dataset, a.states, a.samples, a.seed, a.sampler)
    elif a.cmd == "sampler":
        res = sampler_check(a.server, a.model, a.bundle, a.dataset, a.sampler or ["ddim:10", "ddpm:5"],
                            a.segments, a.samples, a.seed)
    elif a.cmd == "skill-replay":
        res = skill_replay(a.bundle, a.dataset, a.segments, a.seed, a.action_noise)
    elif a.cmd == "loss-curves":
        res = loss_curves(a.run, a.out, a.diar_bin)
    else:
        res = value_map(a.bundle, a.maze, a.out, a.resolution)
    json.dump(res, sys.stdout, indent=2)
    print()
    return 0
