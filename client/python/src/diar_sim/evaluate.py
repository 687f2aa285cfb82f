"""``diar-eval``: D4RL-style maze2d-v1, antmaze-v2 and kitchen-v0 evaluation of a served DIAR policy in real MuJoCo.

::

    diar-eval --server 127.0.0.1:50051 --env maze2d-umaze --episodes 100 --seeds 5 \\
        [--mode diar|no_revaluation|ldcq] [--num-samples N] [--sampler ddpm|ddim] \\
        [--sampler-steps K] [--model NAME] [--vector K] --out results.json [--plot DIR]
    diar-eval --server 127.0.0.1:50051 --env antmaze-umaze-diverse --model antmaze-umaze-diverse ...

Protocol (D4RL's, as ``diar_sim.envs`` implements it): ``--episodes`` full-length episodes
(300 / 600 / 800 steps; ``--max-steps`` shortens them, for tests only) per seed, for seeds
``--first-seed`` .. ``--first-seed + --seeds - 1``; ``--first-episode E`` runs episodes E ..
E + --episodes - 1 of each seed instead of 0 .. --episodes - 1, so one evaluation can be split
into shards that ``scripts/results_table.py --merge`` joins. An episode's return is the summed sparse
reward; its score is D4RL's normalisation ``100 (R - min) / (max - min)``. A seed's score is
that of its mean return; the overall score is the mean over seeds ± the standard deviation over
seeds (ddof 0). "Success" means the ball was within 0.5 of the goal at least once.

A second score is reported beside it, never instead of it: the **first-reach score**, the protocol
of the public reference code (LDCQ's and the third-party DIAR port's evaluation loops). An
episode that first earns a reward at step k (0-based) of T is credited ``T - k``, as if the ball
stayed in the goal from then on; an episode that never reaches it is credited 0. The credit is
normalised like a return. It is an upper bound on the D4RL score of the same episodes, and the
two differ exactly by the steps spent outside the goal after the first arrival ("held" is the
fraction of those steps spent inside it).

**AntMaze** (``--env antmaze-{umaze,umaze-diverse,medium-play,medium-diverse,large-play,
large-diverse}[-v2]``, the envs of :mod:`diar_sim.antmaze`, D4RL's v2 evaluation semantics): the
ant starts at the origin (D4RL's reset noise), the evaluation goal is drawn at every reset from
the env's seeded RNG (D4RL's formula; D4RL used the global ``np.random``), the episode
**terminates** when the torso is within 0.5 m of it, else ends at 700 (umaze) / 1000 steps. The
return is 0 or 1 and D4RL's reference scores are 0 / 1, so the score is 100 x the success rate
(per seed, then mean ± std over seeds, as for maze2d). The reference code's AntMaze loop (LDCQ's
``eval/plan_skills_diffusion.py``) credits an episode with its reward at termination, i.e. its
success; our first-reach rule gives the same (``steps - k`` = 1 for an episode that ends on
arrival), so for AntMaze the first-reach score *is* the D4RL score, reported as such and not as a
second number, and the held fraction does not apply (None). The result adds ``steps_to_goal``
percentiles, each episode's ``goal``, and an ``antmaze`` block. The model must have obs_dim 29 and
act_dim 8 (``--model``: an AntMaze bundle); a model whose dims do not match the env is refused.
With ``--vector K`` an env that terminates is not stepped again and its slot leaves the ActBatch
(its server episode does not act again; it is ended with the others); the other slots go on.

**Kitchen** (``--env kitchen-{complete,partial,mixed}[-v0]``, the envs of :mod:`diar_sim.kitchen`,
D4RL's semantics): the Franka starts at D4RL's fixed reset, four target subtasks count in any
order, each paying 1 once when its element comes within 0.3 of its goal in the noisy
observation, the episode **terminates** when all four are done, else ends at 280 steps. D4RL's
reference scores are 0 / 4, so the score is 25 x the tasks completed. The reference code's
kitchen loop (LDCQ's ``eval/plan_skills_diffusion_franka.py``) reports the summed rewards x 25,
the same number, so the first-reach score is the D4RL score here as well. The result adds
``tasks_completed_mean``, ``all_tasks_rate`` and a ``kitchen`` block; the model must have
obs_dim 60 and act_dim 9; ``--plot`` (top-down maze figures) is refused.

Episode ``e`` of seed ``s`` resets the env and seeds the server episode from
``numpy.random.SeedSequence([s, e])``, so a result does not depend on ``--vector`` or on the
order episodes run in. Every episode is a fresh server episode (StartEpisode ... EndEpisode).

``--vector K`` steps K envs side by side and makes one ActBatch call per step; otherwise each
step is one Act call (``--transport stream``: one StreamEpisode call per episode).
``--concurrent K`` (without ``--vector``) runs K such episodes at once, each in its own thread
with its own env, the way K simulators share one server; results do not change, only timing.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

# The pieces, re-exported (scripts/results_table.py and the tests import them from here).
from .evaluation.episodes import ENV_IDS, REASONS, Episode, episode_seeds, maze_of  # noqa: F401
from .evaluation.report import format_report
from .evaluation.scores import merge_results, percentiles, summarize  # noqa: F401
from .evaluation.tasks import EvalTask, eval_task  # noqa: F401
from .mazes import get_maze  # noqa: F401

def _option(s: str):
    from .proto import policy_pb2 as pb

    key, sep, val = s.partition("=")
    fd = pb.EpisodeOptions.DESCRIPTOR.fields_by_name.get(key)
    if not sep or fd is None:
        raise argparse.ArgumentTypeError(
            f"expected KEY=VALUE with KEY one of {sorted(pb.EpisodeOptions.DESCRIPTOR.fields_by_name)}")
    if fd.type == fd.TYPE_BOOL:
        return key, val.lower() in ("1", "true", "yes", "on")
    if fd.type == fd.TYPE_STRING:
        return key, val
    if fd.type in (fd.TYPE_DOUBLE, fd.TYPE_FLOAT):
        return key, float(val)
    return key, int(val)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="diar-eval", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--server", required=True, help="host:port of diar-server")
    p.add_argument("--env", required=True,
                   help="maze2d-umaze | maze2d-medium | maze2d-large (-v1 optional) | antmaze-umaze | "
                        "antmaze-umaze-diverse | antmaze-medium-diverse | antmaze-large-diverse | "
                        "antmaze-medium-play | antmaze-large-play (-v2 optional) | kitchen-complete | "
                        "kitchen-partial | kitchen-mixed (-v0 optional)")
    p.add_argument("--episodes", type=int, default=100, help="episodes per seed (default 100)")
    p.add_argument("--seeds", type=int, default=5, help="number of seeds (default 5)")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--first-episode", type=int, default=0,
                   help="run episodes first-episode .. first-episode + episodes - 1 of each seed (a shard)")
    p.add_argument("--model", default="", help="model name (default: the server's default model)")
    p.add_argument("--mode", choices=["diar", "no_revaluation", "ldcq"], default=None,
                   help="planner mode (default: the model's)")
    p.add_argument("--num-samples", type=int, default=None)
    p.add_argument("--sampler", choices=["ddpm", "ddim"], default=None)
    p.add_argument("--sampler-steps", type=int, default=None)
    p.add_argument("--option", action="append", type=_option, metavar="KEY=VALUE",
                   help="any other EpisodeOptions field (e.g. guidance_weight=1.5); repeatable")
    p.add_argument("--vector", type=int, default=1, help="K envs side by side, one ActBatch per step")
    p.add_argument("--transport", choices=["unary", "stream"], default="unary",
                   help="without --vector: one Act per step, or one StreamEpisode per episode")
    p.add_argument("--concurrent", type=int, default=1,
                   help="without --vector: K episodes at once, one thread and env each (default 1)")
    p.add_argument("--max-steps", type=int, default=None,
                   help="cut episodes short (tests only: the score is then not D4RL's)")
    p.add_argument("--out", required=True, help="results JSON")
    p.add_argument("--plot", metavar="DIR", default=None, help="write trajectory PNGs here (needs matplotlib)")
    p.add_argument("--plot-episodes", type=int, default=3, help="episodes plotted per seed (default 3)")
    p.add_argument("--deadline", type=float, default=30.0, help="per-call deadline, seconds")
    p.add_argument("--retries", type=int, default=3)
    p.add_argument("--token", default=None, help="bearer token (or env DIAR_AUTH_TOKEN)")
    p.add_argument("--wait", type=float, default=60.0, help="seconds to wait for the server to be SERVING")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    return p


def main(argv=None) -> int:
    import os

    args = build_parser().parse_args(argv)
    if args.episodes < 1 or args.seeds < 1 or args.vector < 1 or args.concurrent < 1:
        raise SystemExit("--episodes, --seeds, --vector and --concurrent must be >= 1")
    if args.vector > 1 and args.concurrent > 1:
        raise SystemExit("--concurrent K runs K single-env episodes at once; it does not combine with --vector")
    if args.first_seed < 0 or args.first_episode < 0:
        raise SystemExit("--first-seed and --first-episode must be >= 0")
    if args.vector > 1 and args.transport != "unary":
        raise SystemExit("--vector K uses ActBatch; --transport applies without --vector only")
    if args.max_steps is not None and args.max_steps < 1:
        raise SystemExit("--max-steps must be >= 1")
    if args.token is None:
        args.token = os.environ.get("DIAR_AUTH_TOKEN")
    try:
        eval_task(args.env)
    except ValueError as e:
        raise SystemExit(str(e)) from None
    from .client import DiarError
    from .evaluation.runner import Evaluator

    ev = Evaluator(args)
    try:
        res = ev.run()
    except DiarError as e:
        print(f"diar-eval: {e}", file=sys.stderr)
        return 2
    finally:
        ev.client.close()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_text(json.dumps(res, indent=1) + "\n")
    tmp.replace(out)
    print(format_report(res))
    print(f"wrote {out}" + (f" and {len(res['plots'])} plots in {args.plot}" if res.get("plots") else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
