"""Command line: ``diar-sim generate | reference-score | inspect | plot-dataset``."""

from __future__ import annotations

import argparse
import json
import sys

from .antmaze.gait import GAITS as _GAITS
from .antmaze.tasks import TASKS as _ANTMAZE_TASKS
from .kitchen.tasks import TASKS as _KITCHEN_TASKS
from .kitchen.tasks import is_kitchen_id
from .mazes import MAZES

_ANTMAZE_CHOICES = [n for t in _ANTMAZE_TASKS for n in (t, t[:-3])]
_KITCHEN_CHOICES = [n for t in _KITCHEN_TASKS for n in (t, t[:-3])]


def _generate(args) -> int:
    if args.env is not None and is_kitchen_id(args.env):
        return _generate_kitchen(args)
    if args.env is not None:
        return _generate_antmaze(args)
    from .generate import generate

    res = generate(
        args.out,
        maze=args.maze,
        steps=args.steps,
        seed=args.seed,
        noise=0.5 if args.noise is None else args.noise,
        chunk_size=args.chunk_size,
        progress=not args.no_progress,
        force=args.force,
        stop_after_chunks=args.stop_after_chunks,
    )
    if not res["complete"]:
        print(f"stopped after step {res['t']} (rerun the same command to resume)")
    return 0


def _generate_antmaze(args) -> int:
    from .antmaze.generate import ACTION_NOISE, generate_antmaze

    res = generate_antmaze(
        args.out,
        env=args.env,
        num_samples=args.steps,
        seed=args.seed,
        noise=ACTION_NOISE if args.noise is None else args.noise,
        chunk_size=args.chunk_size,
        gait=_GAITS[args.gait],
        progress=not args.no_progress,
        force=args.force,
        stop_after_chunks=args.stop_after_chunks,
    )
    if not res["complete"]:
        print(f"stopped after transition {res['t']} (rerun the same command to resume)")
    return 0


def _generate_kitchen(args) -> int:
    from .kitchen.generate import ACTION_NOISE, generate_kitchen

    res = generate_kitchen(
        args.out,
        env=args.env,
        demos=args.demos,
        seed=args.seed,
        noise=ACTION_NOISE if args.noise is None else args.noise,
        progress=not args.no_progress,
        force=args.force,
        stop_after_chunks=args.stop_after_chunks,
    )
    if not res["complete"]:
        print(f"stopped after demonstration {res['demos_done']} (rerun the same command to resume)")
    else:
        print(json.dumps(res))
    return 0


def _plot_dataset(args) -> int:
    from .antmaze.plot import plot_dataset

    path = plot_dataset(args.file, args.out, episodes=args.episodes, seed=args.seed)
    print(f"wrote {path}")
    return 0


def _reference_score(args) -> int:
    if args.env and is_kitchen_id(args.env):
        from .kitchen.reference import kitchen_reference_score

        kw = {} if args.noise is None else {"noise": args.noise}
        r = kitchen_reference_score(args.env, episodes=args.episodes, seed=args.seed, **kw)
        if args.json:
            print(json.dumps(r))
        else:
            print(f"{r['env_id']} data controller ({r['controller']}, action noise {r['action_noise_std']}): "
                  f"{r['episodes']} episodes, seed {r['seed']}: normalized score {r['normalized_score']:.1f}, "
                  f"tasks {r['tasks_completed_mean']:.2f} of 4, all four {r['all_tasks_rate']:.2f}, "
                  f"steps p50 {r['steps_p50']:.0f} of {r['max_episode_steps']}; {r['steps_per_s']:.0f} steps/s")
        return 0
    if args.env:
        from .antmaze.reference import antmaze_reference_score

        kw = {} if args.noise is None else {"noise": args.noise}
        r = antmaze_reference_score(args.env, episodes=args.episodes, seed=args.seed, gait=args.gait, **kw)
        if args.json:
            print(json.dumps(r))
        else:
            print(f"{r['env_id']} data controller ({r['controller']} trot, action noise {r['action_noise_std']}): "
                  f"{r['episodes']} episodes, seed {r['seed']}: normalized score {r['normalized_score']:.1f}, "
                  f"steps to goal p50 {r['steps_to_goal_p50']} p90 {r['steps_to_goal_p90']} of "
                  f"{r['max_episode_steps']}, flipped {r['flipped_fraction']:.2f}; {r['steps_per_s']:.0f} steps/s")
        return 0
    from .envs import reference_score

    r = reference_score(args.maze, episodes=args.episodes, seed=args.seed, policy=args.policy, replan=args.replan)
    if args.json:
        print(json.dumps(r))
        return 0
    label = args.policy + (" (re-plans every episode)" if args.replan else "")
    if args.policy == "controller" and not args.replan:
        label += " (D4RL script: one plan kept over all episodes)"
    print(
        f"{r['env_id']} {label}: {r['episodes']} episodes, seed {r['seed']}: "
        f"mean return {r['mean_return']:.2f} (std {r['std_return']:.2f}), "
        f"normalized score {r['normalized_score']:.1f} "
        f"(D4RL ref min {r['ref_min_score']}, max {r['ref_max_score']}); first-reach score "
        f"{r['first_reach_score']:.1f}, success {r['success_rate']:.2f}"
        + (f", first reach at step {r['first_reach_step_median']:.0f} (median), then "
           f"{100 * r['held_fraction_mean']:.0f} % of the steps in the goal" if r["success_rate"] > 0 else "")
        + f"; {r['steps_per_s']:.0f} steps/s"
    )
    return 0


def _inspect(args) -> int:
    import h5py
    import numpy as np

    with h5py.File(args.file, "r") as f:
        def show(name, obj):
            if isinstance(obj, h5py.Dataset):
                print(f"  {name:14s} {str(obj.shape):14s} {obj.dtype}")

        f.visititems(show)
        for k, v in f.attrs.items():
            print(f"  @{k} = {v.tolist() if hasattr(v, 'tolist') else v}")
        o = f["observations"][:]
        print(f"  obs min {np.round(o.min(0), 3)} max {np.round(o.max(0), 3)}; "
              f"timeouts {int(f['timeouts'][:].sum())}, terminals {int(f['terminals'][:].sum())}, "
              f"reward sum {float(f['rewards'][:].sum()):.0f}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="diar-sim", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)

    g = sub.add_parser("generate", help="generate (or resume) a D4RL-style maze2d, antmaze or kitchen dataset")
    which = g.add_mutually_exclusive_group(required=True)
    which.add_argument("--maze", choices=sorted(MAZES), help="a maze2d dataset (maze2d-<maze>-v1)")
    which.add_argument("--env", choices=_ANTMAZE_CHOICES + _KITCHEN_CHOICES, metavar="ENV_ID",
                       help="an antmaze dataset: " + ", ".join(_ANTMAZE_CHOICES[::2]) + " (the -v2 suffix is optional), "
                            "or a kitchen one (scripted demonstrations): " + ", ".join(_KITCHEN_CHOICES[::2]))
    g.add_argument("--demos", type=int, default=None,
                   help="kitchen only: number of demonstrations (default: complete 19, partial / mixed 600)")
    g.add_argument("--steps", "--num-samples", dest="steps", type=int, default=None,
                   help="number of transitions (default: D4RL's size; maze2d 1M / 2M / 4M, antmaze 1M)")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--out", required=True, help="output .hdf5 file")
    g.add_argument("--noise", type=float, default=None,
                   help="action noise std (D4RL --noisy: maze2d 0.5, antmaze 0.2; kitchen's scripted demos 0.05)")
    g.add_argument("--chunk-size", type=int, default=100_000,
                   help="steps per resumable chunk (part of the run's identity: keep it when resuming)")
    g.add_argument("--gait", choices=list(_GAITS), default="markov",
                   help="antmaze only: the data's controller, the Markov trot (default: the phase read from the "
                        "body, see diar_sim.antmaze.gait.MarkovTrot) or the clocked trot of the first datasets")
    g.add_argument("--force", action="store_true", help="discard any partial or finished output and start over")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    g.add_argument("--stop-after-chunks", type=int, default=None, help=argparse.SUPPRESS)
    g.set_defaults(func=_generate)

    r = sub.add_parser("reference-score", help="score D4RL's reference controller (maze2d) or the data's "
                                              "controller (antmaze, kitchen) in the evaluation env")
    rw = r.add_mutually_exclusive_group(required=True)
    rw.add_argument("--maze", choices=sorted(MAZES))
    rw.add_argument("--env", choices=_ANTMAZE_CHOICES + _KITCHEN_CHOICES, metavar="ENV_ID",
                    help="an antmaze task: its data's trot and D4RL's waypoint planner (diar_sim.antmaze.reference); "
                         "a kitchen task: the scripted demonstrator doing its four targets (diar_sim.kitchen.reference)")
    r.add_argument("--gait", choices=list(_GAITS), default="markov", help="antmaze only: the trot")
    r.add_argument("--noise", type=float, default=None,
                   help="antmaze / kitchen: action noise std (default antmaze 0.2, kitchen 0.05)")
    r.add_argument("--episodes", type=int, default=100)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--policy", choices=["controller", "random"], default="controller")
    r.add_argument("--replan", action="store_true",
                   help="re-plan at every reset (D4RL's script did not; see README)")
    r.add_argument("--json", action="store_true", help="print the result as JSON")
    r.set_defaults(func=_reference_score)

    i = sub.add_parser("inspect", help="summarise a generated file")
    i.add_argument("file")
    i.set_defaults(func=_inspect)

    pd = sub.add_parser("plot-dataset", help="top-down trajectory figure of a generated antmaze file (PNG)")
    pd.add_argument("file")
    pd.add_argument("--out", required=True, help="output .png")
    pd.add_argument("--episodes", type=int, default=40, help="how many episodes to draw (seeded choice)")
    pd.add_argument("--seed", type=int, default=0)
    pd.set_defaults(func=_plot_dataset)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
