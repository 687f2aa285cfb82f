"""``diar-eval``: D4RL-style maze2d-v1 evaluation of a served DIAR policy in real MuJoCo.

::

    diar-eval --server 127.0.0.1:50051 --env maze2d-umaze --episodes 100 --seeds 5 \\
        [--mode diar|no_revaluation|ldcq] [--num-samples N] [--sampler ddpm|ddim] \\
        [--sampler-steps K] [--model NAME] [--vector K] --out results.json [--plot DIR]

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

Episode ``e`` of seed ``s`` resets the env and seeds the server episode from
``numpy.random.SeedSequence([s, e])``, so a result does not depend on ``--vector`` or on the
order episodes run in. Every episode is a fresh server episode (StartEpisode ... EndEpisode).

``--vector K`` steps K envs side by side and makes one ActBatch call per step; otherwise each
step is one Act call (``--transport stream``: one StreamEpisode call per episode).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .mazes import MAZES, get_maze

ENV_IDS = {spec.d4rl_env_id.removesuffix("-v1"): name for name, spec in MAZES.items()}  # maze2d-umaze -> umaze
REASONS = ("start", "horizon", "revaluation")


def maze_of(env: str) -> str:
    """``maze2d-umaze`` / ``maze2d-umaze-v1`` / ``umaze`` -> ``umaze``."""
    e = env.removesuffix("-v1")
    if e in ENV_IDS:
        return ENV_IDS[e]
    if e in MAZES:
        return e
    raise ValueError(f"unknown env {env!r}; choose one of {sorted(ENV_IDS)}")


def episode_seeds(seed: int, episode: int) -> tuple[int, int]:
    """(env reset seed, server episode seed) for episode ``episode`` of seed ``seed``."""
    w = np.random.SeedSequence([int(seed), int(episode)]).generate_state(3, dtype=np.uint32)
    return int(w[0]), int(w[1]) | (int(w[2]) << 32)


def percentiles(xs, scale: float = 1.0) -> dict:
    """p50/p90/p99/max/mean/count of ``xs`` times ``scale``."""
    a = np.asarray(xs, dtype=np.float64) * scale
    if a.size == 0:
        return {"count": 0}
    p50, p90, p99 = np.percentile(a, [50, 90, 99])
    return {"count": int(a.size), "mean": float(a.mean()), "p50": float(p50), "p90": float(p90),
            "p99": float(p99), "max": float(a.max())}


@dataclass
class Episode:
    seed: int
    episode: int
    env_seed: int
    server_seed: int
    ret: float = 0.0
    steps: int = 0
    first_success_step: int | None = None
    replans: dict = field(default_factory=lambda: dict.fromkeys(REASONS, 0))
    positions: list = field(default_factory=list)
    replan_points: list = field(default_factory=list)
    episode_id: str = ""
    server_summary: dict | None = None

    def record(self, t: int, pos, reason: str, reward: float, keep_path: bool) -> None:
        if reason != "none":
            self.replans[reason] = self.replans.get(reason, 0) + 1
            if keep_path:
                self.replan_points.append((t, reason))
        if keep_path:
            self.positions.append((float(pos[0]), float(pos[1])))
        self.ret += reward
        if reward > 0 and self.first_success_step is None:
            self.first_success_step = t
        self.steps += 1

    def first_reach_return(self, horizon: int) -> float:
        """The reference code's credit: ``horizon - k`` for the first rewarded step k, else 0."""
        return float(horizon - self.first_success_step) if self.first_success_step is not None else 0.0

    def held_fraction(self) -> float | None:
        """Fraction of the steps from the first arrival on that earned a reward (None if never)."""
        if self.first_success_step is None:
            return None
        return self.ret / (self.steps - self.first_success_step)

    def to_json(self, maze: str) -> dict:
        from .envs import normalized_score

        return {
            "seed": self.seed, "episode": self.episode, "env_seed": self.env_seed, "server_seed": self.server_seed,
            "episode_id": self.episode_id, "return": self.ret, "normalized_score": normalized_score(maze, self.ret),
            "success": self.first_success_step is not None, "first_success_step": self.first_success_step,
            "first_reach_return": self.first_reach_return(self.steps), "held_fraction": self.held_fraction(),
            "steps": self.steps, "replans": dict(self.replans), "server_summary": self.server_summary,
        }


def _summary_dict(s) -> dict | None:
    if s is None:
        return None
    from google.protobuf.json_format import MessageToDict

    return MessageToDict(s, preserving_proto_field_name=True)


class Evaluator:
    def __init__(self, args):
        from .client import DiarClient, make_options

        self.args = args
        self.maze = maze_of(args.env)
        self.spec = get_maze(self.maze)
        self.horizon = self.spec.horizon if args.max_steps is None else min(args.max_steps, self.spec.horizon)
        self.client = DiarClient(args.server, deadline=args.deadline, retries=args.retries, token=args.token)
        self.options = make_options(
            mode=args.mode, num_samples=args.num_samples, sampler=args.sampler,
            sampler_steps=args.sampler_steps, **dict(args.option or []),
        )
        self.plot_keys = set()
        if args.plot:
            for s in range(args.first_seed, args.first_seed + args.seeds):
                for e in range(min(args.plot_episodes, args.episodes)):
                    self.plot_keys.add((s, args.first_episode + e))
        self.latencies: list[float] = []  # client-observed seconds per call
        self.replan_latencies: list[float] = []  # calls where a step re-planned
        self.plain_latencies: list[float] = []
        self.server_us: list[int] = []
        self.resolved_options = None

    def log(self, msg: str) -> None:
        if not self.args.quiet:
            print(msg, file=sys.stderr, flush=True)

    # -- running --
    def _run_single(self, env, seed: int, episode: int) -> Episode:
        from .agent import DiarAgent

        env_seed, server_seed = episode_seeds(seed, episode)
        ep = Episode(seed, episode, env_seed, server_seed)
        keep = (seed, episode) in self.plot_keys
        agent = DiarAgent(self.client, model=self.args.model, options=self.options, mode=self.args.transport)
        obs, _ = env.reset(seed=env_seed)
        agent.reset(seed=server_seed)
        try:
            for t in range(self.horizon):
                action = agent.act(obs)
                r = agent.last
                pos = obs[:2]
                obs, reward, terminated, truncated, _ = env.step(action)
                ep.record(t, pos, _REASON[r.replan_reason], reward, keep)
                lat = agent.latencies[-1]
                self.latencies.append(lat)
                (self.replan_latencies if r.replanned else self.plain_latencies).append(lat)
                self.server_us.append(r.server_time_us)
                if terminated:
                    break
            if keep:
                ep.positions.append((float(obs[0]), float(obs[1])))
            ep.episode_id = agent.episode_id or ""
            if self.resolved_options is None and agent.session.started and agent.session.started[0] is not None:
                self.resolved_options = _summary_dict(agent.session.started[0].options)
            ep.server_summary = _summary_dict(agent.end())
        except BaseException:
            if agent.session is not None and agent.session.active:
                agent.session._abandon()
            raise
        return ep

    def _run_vector(self, envs, seed: int, episodes: list[int]) -> list[Episode]:
        from .agent import VectorDiarAgent

        k = len(episodes)
        eps = [Episode(seed, e, *episode_seeds(seed, e)) for e in episodes]
        keep = [(seed, e) in self.plot_keys for e in episodes]
        agent = VectorDiarAgent(self.client, k, model=self.args.model, options=self.options)
        obs = np.stack([envs[i].reset(seed=eps[i].env_seed)[0] for i in range(k)])
        agent.reset(seeds=[ep.server_seed for ep in eps])
        try:
            for t in range(self.horizon):
                actions = agent.act(obs)
                rs = agent.last
                lat = agent.latencies[-1]
                self.latencies.append(lat)
                (self.replan_latencies if any(r.replanned for r in rs) else self.plain_latencies).append(lat)
                nxt = np.empty_like(obs)
                for i in range(k):
                    o, reward, _, _, _ = envs[i].step(actions[i])
                    eps[i].record(t, obs[i, :2], _REASON[rs[i].replan_reason], reward, keep[i])
                    self.server_us.append(rs[i].server_time_us)
                    nxt[i] = o
                obs = nxt
            for i in range(k):
                if keep[i]:
                    eps[i].positions.append((float(obs[i, 0]), float(obs[i, 1])))
                eps[i].episode_id = agent.session.episode_ids[i]
            if self.resolved_options is None and agent.session.started:
                self.resolved_options = _summary_dict(agent.session.started[0].options)
            summaries = agent.end() or [None] * k
            for ep, s in zip(eps, summaries):
                ep.server_summary = _summary_dict(s)
        except BaseException:
            if agent.session is not None and agent.session.active:
                agent.session._abandon()
            raise
        return eps

    def run(self) -> dict:
        from .envs import make_eval_env, normalized_score

        a = self.args
        self.client.wait_for_serving(timeout=a.wait)
        info = self.client.get_model(a.model)
        if info.obs_dim != 4 or info.act_dim != 2:
            raise SystemExit(f"model {info.name} has obs_dim {info.obs_dim}, act_dim {info.act_dim}; "
                             "maze2d needs 4 and 2")
        random_note = " (RANDOM WEIGHTS: a placeholder, not a trained policy)" if info.random_weights else ""
        self.log(f"{self.spec.d4rl_env_id} via {a.server}: model {info.name} v{info.version}{random_note}, "
                 f"{a.episodes} episodes x {a.seeds} seeds, {self.horizon} steps each, "
                 f"{'ActBatch x' + str(a.vector) if a.vector > 1 else a.transport}")
        k = max(1, a.vector)
        envs = [make_eval_env(self.maze, seed=0) for _ in range(k)]
        episodes: list[Episode] = []
        t0 = time.perf_counter()
        for seed in range(a.first_seed, a.first_seed + a.seeds):
            ts = time.perf_counter()
            seed_eps: list[Episode] = []
            if a.vector > 1:
                end = a.first_episode + a.episodes
                for start in range(a.first_episode, end, k):
                    chunk = list(range(start, min(start + k, end)))
                    seed_eps += self._run_vector(envs, seed, chunk)
            else:
                for e in range(a.first_episode, a.first_episode + a.episodes):
                    seed_eps.append(self._run_single(envs[0], seed, e))
            episodes += seed_eps
            rets = [ep.ret for ep in seed_eps]
            self.log(f"  seed {seed}: score {normalized_score(self.maze, float(np.mean(rets))):.1f}, "
                     f"return {np.mean(rets):.1f} ± {np.std(rets):.1f}, "
                     f"success {np.mean([ep.first_success_step is not None for ep in seed_eps]):.2f} "
                     f"({time.perf_counter() - ts:.1f} s)")
        wall = time.perf_counter() - t0
        if self.resolved_options is None:  # stream mode: the model's defaults under what was asked
            from .proto import policy_pb2 as pb

            opts = pb.EpisodeOptions()
            opts.CopyFrom(info.defaults)
            opts.MergeFrom(self.options)
            self.resolved_options = _summary_dict(opts)
        results = self.results(info, episodes, wall)
        if a.plot:
            results["plots"] = self.plot(episodes, info)
        return results

    # -- reporting --
    def results(self, info, episodes: list[Episode], wall: float) -> dict:
        a = self.args
        records = [e.to_json(self.maze) for e in episodes]
        per_seed, overall = summarize(self.maze, records)
        return {
            "env": self.spec.d4rl_env_id,
            "maze": self.maze,
            "server": a.server,
            "model": {"name": info.name, "version": info.version, "random_weights": info.random_weights,
                      "dataset": info.dataset, "manifest_sha256": info.manifest_sha256, "horizon": info.horizon},
            "config": {
                "episodes": a.episodes, "first_episode": a.first_episode,
                "seeds": list(range(a.first_seed, a.first_seed + a.seeds)),
                "max_steps": self.horizon, "full_length": self.horizon == self.spec.horizon,
                "vector": a.vector, "transport": "act_batch" if a.vector > 1 else a.transport,
                "requested_options": _summary_dict(self.options), "resolved_options": self.resolved_options,
                "seeding": "numpy SeedSequence([seed, episode]) -> (env reset seed, server episode seed)",
            },
            "d4rl": {"ref_min_score": self.spec.ref_min_score, "ref_max_score": self.spec.ref_max_score},
            "overall": overall,
            "per_seed": per_seed,
            "latency_ms": {
                "unit": "client-observed milliseconds per " + ("ActBatch call" if a.vector > 1 else "step call"),
                "all": percentiles(self.latencies, 1e3),
                "replan_calls": percentiles(self.replan_latencies, 1e3),
                "plain_calls": percentiles(self.plain_latencies, 1e3),
                "server_time_per_step": percentiles(self.server_us, 1e-3),
            },
            "timing": {"wall_s": wall, "env_steps_per_s": overall["steps"] / wall if wall > 0 else None},
            "episodes": records,
            "versions": _versions(),
        }

    def plot(self, episodes: list[Episode], info) -> list[str]:
        from .envs import normalized_score
        from .plotting import plot_episode

        out = []
        goal = self.spec.eval_goal_xy()
        for e in episodes:
            if (e.seed, e.episode) not in self.plot_keys:
                continue
            title = (f"{self.spec.d4rl_env_id} | {info.name} v{info.version} | seed {e.seed} ep {e.episode}\n"
                     f"return {e.ret:.0f} (score {normalized_score(self.maze, e.ret):.1f}), "
                     f"re-plans: horizon {e.replans['horizon']}, revaluation {e.replans['revaluation']}")
            p = Path(self.args.plot) / f"{self.maze}_seed{e.seed}_ep{e.episode:03d}.png"
            out.append(str(plot_episode(self.spec, e.positions, e.replan_points, goal, p, title)))
        return out


_REASON = {0: "none", 1: "start", 2: "horizon", 3: "revaluation"}


def summarize(maze: str, episodes: list[dict]) -> tuple[list[dict], dict]:
    """Per-seed rows and the overall block of a result from its per-episode records (the
    ``episodes`` list of a result, or its compacted form: ``seed``, ``return``,
    ``first_success_step``, ``steps`` and ``replans`` are all it reads)."""
    from .envs import normalized_score

    horizon_credit = lambda e: float(e["steps"] - e["first_success_step"]) if e["first_success_step"] is not None else 0.0  # noqa: E731
    per_seed = []
    for seed in sorted({e["seed"] for e in episodes}):
        eps = [e for e in episodes if e["seed"] == seed]
        rets = np.array([e["return"] for e in eps])
        per_seed.append({
            "seed": seed,
            "episodes": len(eps),
            "normalized_score": normalized_score(maze, float(rets.mean())),
            "first_reach_score": normalized_score(maze, float(np.mean([horizon_credit(e) for e in eps]))),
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
    overall = {
        "normalized_score_mean": float(seed_scores.mean()),
        "normalized_score_std_over_seeds": float(seed_scores.std()),
        "normalized_score_std_over_episodes": float(np.std([normalized_score(maze, r) for r in rets])),
        "first_reach_score_mean": float(reach_scores.mean()),
        "first_reach_score_std_over_seeds": float(reach_scores.std()),
        "first_reach_step_median": float(np.median([e["first_success_step"] for e in reached])) if reached else None,
        "held_fraction_mean": float(np.mean(held)) if reached else None,
        "return_mean": float(rets.mean()),
        "return_std": float(rets.std()),
        "success_rate": len(reached) / len(episodes),
        "replans_per_episode": {r: float(np.mean([e["replans"].get(r, 0) for e in episodes])) for r in REASONS},
        "episodes": len(episodes),
        "steps": int(sum(e["steps"] for e in episodes)),
    }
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


def _versions() -> dict:
    import importlib.metadata as md

    v = {"python": platform.python_version()}
    for pkg in ("diar-sim", "grpcio", "protobuf", "mujoco", "gymnasium", "gymnasium-robotics", "numpy"):
        try:
            v[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    return v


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
    lines += [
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
        f"replans per episode: start {r['start']:.2f}, horizon {r['horizon']:.2f}, revaluation {r['revaluation']:.2f}",
    ]
    for key, label in (("all", "all calls"), ("replan_calls", "re-planning calls"), ("plain_calls", "other calls")):
        p = lat.get(key, {})
        if p.get("count"):
            lines.append(f"latency ({label}, client ms, n={p['count']}): p50 {p['p50']:.3f}  p90 {p['p90']:.3f}  "
                         f"p99 {p['p99']:.3f}  max {p['max']:.3f}")
    p = lat.get("server_time_per_step", {})
    if p.get("count"):
        lines.append(f"server time per step (ms): p50 {p['p50']:.3f}  p99 {p['p99']:.3f}  max {p['max']:.3f}")
    t = res["timing"]
    lines.append(f"wall {t['wall_s']:.1f} s, {t['env_steps_per_s']:.0f} env steps/s"
                 + (f" ({lat['unit']})" if lat else f" (merged from {len(res.get('merged_from', []))} shards)"))
    return "\n".join(lines)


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
    p.add_argument("--env", required=True, help="maze2d-umaze | maze2d-medium | maze2d-large (-v1 optional)")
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
    if args.episodes < 1 or args.seeds < 1 or args.vector < 1:
        raise SystemExit("--episodes, --seeds and --vector must be >= 1")
    if args.first_seed < 0 or args.first_episode < 0:
        raise SystemExit("--first-seed and --first-episode must be >= 0")
    if args.vector > 1 and args.transport != "unary":
        raise SystemExit("--vector K uses ActBatch; --transport applies without --vector only")
    if args.max_steps is not None and args.max_steps < 1:
        raise SystemExit("--max-steps must be >= 1")
    if args.token is None:
        args.token = os.environ.get("DIAR_AUTH_TOKEN")
    try:
        maze_of(args.env)
    except ValueError as e:
        raise SystemExit(str(e)) from None
    from .client import DiarError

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
