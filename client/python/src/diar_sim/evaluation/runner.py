"""``Evaluator``: runs a ``diar-eval`` evaluation against a server and builds its result.

Everything env-specific (gym id, step limit, termination at the goal, score normalisation, goal,
plot) comes from the run's :class:`~.tasks.EvalTask`: maze2d or AntMaze."""

from __future__ import annotations

import platform
import sys
import time
from pathlib import Path

import gymnasium
import numpy as np

from ..options import reason_name
from .episodes import Episode, episode_seeds
from .scores import percentiles, summarize
from .tasks import eval_task

def _summary_dict(s) -> dict | None:
    if s is None:
        return None
    from google.protobuf.json_format import MessageToDict

    return MessageToDict(s, preserving_proto_field_name=True)


class Evaluator:
    """One ``diar-eval`` run: ``Evaluator(args).run()`` returns the result dict (``args`` from
    :func:`diar_sim.evaluate.build_parser`)."""

    def __init__(self, args):
        from ..client import DiarClient, make_options

        self.args = args
        self.task = eval_task(args.env)
        self.maze = self.task.name
        self.horizon = self.task.horizon if args.max_steps is None else min(args.max_steps, self.task.horizon)
        self.client = DiarClient(args.server, deadline=args.deadline, retries=args.retries, token=args.token)
        self.options = make_options(
            mode=args.mode, num_samples=args.num_samples, sampler=args.sampler,
            sampler_steps=args.sampler_steps, **dict(args.option or []),
        )
        self.plot_keys = set()
        if args.plot and self.task.is_kitchen:
            raise SystemExit("--plot draws top-down maze trajectories; kitchen has none")
        if args.plot:
            for s in range(args.first_seed, args.first_seed + args.seeds):
                for e in range(min(args.plot_episodes, args.episodes)):
                    self.plot_keys.add((s, args.first_episode + e))
        self.latencies: list[float] = []  # client-observed seconds per call
        self.replan_latencies: list[float] = []  # calls where a step re-planned
        self.plain_latencies: list[float] = []
        self.server_us: list[int] = []  # server time per episode step (arrival to answer), µs
        self.server_replan_us: list[int] = []  # steps that re-planned
        self.server_plain_us: list[int] = []  # steps that executed their plan
        self.resolved_options = None

    def log(self, msg: str) -> None:
        if not self.args.quiet:
            print(msg, file=sys.stderr, flush=True)

    def _server_time(self, r) -> None:
        """Records one step's server time (list appends: safe from the --concurrent threads)."""
        self.server_us.append(r.server_time_us)
        (self.server_replan_us if r.replanned else self.server_plain_us).append(r.server_time_us)

    # -- running --
    def _run_single(self, env, seed: int, episode: int) -> Episode:
        from ..agent import DiarAgent

        env_seed, server_seed = episode_seeds(seed, episode)
        ep = Episode(seed, episode, env_seed, server_seed)
        keep = (seed, episode) in self.plot_keys
        agent = DiarAgent(self.client, model=self.args.model, options=self.options, mode=self.args.transport)
        obs, info = env.reset(seed=env_seed)
        ep.goal = self.task.episode_goal(info)
        agent.reset(seed=server_seed)
        try:
            for t in range(self.horizon):
                action = agent.act(obs)
                r = agent.last
                pos = obs[:2]
                obs, reward, terminated, truncated, info = env.step(action)
                ep.record(t, pos, reason_name(r.replan_reason), reward, keep)
                ep.note_completions(info)
                lat = agent.latencies[-1]
                self.latencies.append(lat)
                (self.replan_latencies if r.replanned else self.plain_latencies).append(lat)
                self._server_time(r)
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
        from ..agent import VectorDiarAgent

        k = len(episodes)
        eps = [Episode(seed, e, *episode_seeds(seed, e)) for e in episodes]
        keep = [(seed, e) in self.plot_keys for e in episodes]
        agent = VectorDiarAgent(self.client, k, model=self.args.model, options=self.options)
        obs = []
        for i in range(k):
            o, info = envs[i].reset(seed=eps[i].env_seed)
            eps[i].goal = self.task.episode_goal(info)
            obs.append(o)
        obs = np.stack(obs)
        agent.reset(seeds=[ep.server_seed for ep in eps])
        try:
            obs = step_vector(agent, envs[:k], obs, eps, keep, self.horizon, self._vector_call)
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

    def _vector_call(self, rs, lat: float) -> None:
        """Bookkeeping of one ActBatch call (its responses, client seconds)."""
        self.latencies.append(lat)
        (self.replan_latencies if any(r.replanned for r in rs) else self.plain_latencies).append(lat)
        for r in rs:
            self._server_time(r)

    def _run_concurrent(self, envs, seed: int, episodes: list[int]) -> list[Episode]:
        """``episodes`` of ``seed``, ``len(envs)`` at once: each thread steps its own env through
        single-env episodes back to back (one Act or stream call per step); returned in episode
        order."""
        import queue
        from concurrent.futures import ThreadPoolExecutor

        free: queue.SimpleQueue = queue.SimpleQueue()
        for env in envs:
            free.put(env)

        def one(e: int) -> Episode:
            env = free.get()
            try:
                return self._run_single(env, seed, e)
            finally:
                free.put(env)

        with ThreadPoolExecutor(max_workers=len(envs), thread_name_prefix="diar-eval") as pool:
            return list(pool.map(one, episodes))

    def run(self) -> dict:
        a = self.args
        self.client.wait_for_serving(timeout=a.wait)
        info = self.client.get_model(a.model)
        t = self.task
        if info.obs_dim != t.obs_dim or info.act_dim != t.act_dim:
            raise SystemExit(f"model {info.name} has obs_dim {info.obs_dim}, act_dim {info.act_dim}; "
                             f"{t.family} needs {t.obs_dim} and {t.act_dim}"
                             + (f" ({t.env_id}: D4RL's 29-dim ant observation, 8 torques): serve an AntMaze bundle"
                                if t.is_antmaze else "")
                             + (f" ({t.env_id}: D4RL's 60-dim kitchen observation, 9 joint velocities): serve a kitchen bundle"
                                if t.is_kitchen else ""))
        random_note = " (RANDOM WEIGHTS: a placeholder, not a trained policy)" if info.random_weights else ""
        self.log(f"{t.env_id} via {a.server}: model {info.name} v{info.version}{random_note}, "
                 f"{a.episodes} episodes x {a.seeds} seeds, {self.horizon} steps each, "
                 f"{'ActBatch x' + str(a.vector) if a.vector > 1 else a.transport}"
                 + (f", {a.concurrent} at once" if a.concurrent > 1 else ""))
        # Every reset is seeded (episode_seeds), so the envs need no construction seed.
        envs = [gymnasium.make(t.gym_id) for _ in range(max(1, a.vector, a.concurrent))]
        try:
            episodes, wall = self._run_seeds(envs)
        finally:
            for env in envs:
                env.close()
        if self.resolved_options is None:  # stream mode: the model's defaults under what was asked
            from ..proto import policy_pb2 as pb

            opts = pb.EpisodeOptions()
            opts.CopyFrom(info.defaults)
            opts.MergeFrom(self.options)
            self.resolved_options = _summary_dict(opts)
        results = self.results(info, episodes, wall)
        if a.plot:
            results["plots"] = self.plot(episodes, info)
        return results

    def _run_seeds(self, envs) -> tuple[list[Episode], float]:
        """Every episode of every seed on ``envs`` (one env, or K for ActBatch); returns the
        episodes and the wall time in seconds."""
        a, k = self.args, len(envs)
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
            elif a.concurrent > 1:
                seed_eps += self._run_concurrent(envs, seed, list(range(a.first_episode, a.first_episode + a.episodes)))
            else:
                for e in range(a.first_episode, a.first_episode + a.episodes):
                    seed_eps.append(self._run_single(envs[0], seed, e))
            episodes += seed_eps
            rets = [ep.ret for ep in seed_eps]
            self.log(f"  seed {seed}: score {self.task.normalized_score(float(np.mean(rets))):.1f}, "
                     f"return {np.mean(rets):.1f} ± {np.std(rets):.1f}, "
                     f"success {np.mean([ep.first_success_step is not None for ep in seed_eps]):.2f} "
                     f"({time.perf_counter() - ts:.1f} s)")
        return episodes, time.perf_counter() - t0

    # -- reporting --
    def results(self, info, episodes: list[Episode], wall: float) -> dict:
        a = self.args
        t = self.task
        records = [e.to_json(t) for e in episodes]
        per_seed, overall = summarize(t, records)
        res = {
            "env": t.env_id,
            "maze": self.maze,
            "server": a.server,
            "model": {"name": info.name, "version": info.version, "random_weights": info.random_weights,
                      "dataset": info.dataset, "manifest_sha256": info.manifest_sha256, "horizon": info.horizon},
            "config": {
                "episodes": a.episodes, "first_episode": a.first_episode,
                "seeds": list(range(a.first_seed, a.first_seed + a.seeds)),
                "max_steps": self.horizon, "full_length": self.horizon == t.horizon,
                "vector": a.vector, "transport": "act_batch" if a.vector > 1 else a.transport,
                "concurrent": a.concurrent,
                "requested_options": _summary_dict(self.options), "resolved_options": self.resolved_options,
                "seeding": "numpy SeedSequence([seed, episode]) -> (env reset seed, server episode seed)",
            },
            "d4rl": {"ref_min_score": t.ref_min_score, "ref_max_score": t.ref_max_score},
            "overall": overall,
            "per_seed": per_seed,
            "latency_ms": {
                "unit": "client-observed milliseconds per " + ("ActBatch call" if a.vector > 1 else "step call"),
                "all": percentiles(self.latencies, 1e3),
                "replan_calls": percentiles(self.replan_latencies, 1e3),
                "plain_calls": percentiles(self.plain_latencies, 1e3),
                "server_time_per_step": percentiles(self.server_us, 1e-3),
                "server_time_replan_step": percentiles(self.server_replan_us, 1e-3),
                "server_time_plain_step": percentiles(self.server_plain_us, 1e-3),
            },
            "timing": {"wall_s": wall, "env_steps_per_s": overall["steps"] / wall if wall > 0 else None},
            "episodes": records,
            "versions": _versions(),
        }
        if t.is_antmaze:  # maze2d's result keeps exactly its keys
            res["antmaze"] = t.info()
        if t.is_kitchen:
            res["kitchen"] = t.info()
        return res

    def plot(self, episodes: list[Episode], info) -> list[str]:
        t = self.task
        out = []
        for e in episodes:
            if (e.seed, e.episode) not in self.plot_keys:
                continue
            if t.is_antmaze:
                outcome = (f"goal reached at step {e.first_success_step + 1}" if e.first_success_step is not None
                           else f"goal not reached in {e.steps} steps")
                outcome += f" (score {t.normalized_score(e.ret):.0f})"
            else:
                outcome = f"return {e.ret:.0f} (score {t.normalized_score(e.ret):.1f})"
            title = (f"{t.env_id} | {info.name} v{info.version} | seed {e.seed} ep {e.episode}\n"
                     f"{outcome}, re-plans: horizon {e.replans['horizon']}, revaluation {e.replans['revaluation']}")
            p = Path(self.args.plot) / f"{self.maze}_seed{e.seed}_ep{e.episode:03d}.png"
            out.append(str(t.plot(e.positions, e.replan_points, t.plot_goal(e.goal), p, title)))
        return out


def step_vector(agent, envs, obs: np.ndarray, eps: list[Episode], keep: list[bool], horizon: int,
                on_call=None) -> np.ndarray:
    """Steps ``len(envs)`` episodes side by side for up to ``horizon`` steps, one
    ``agent.act(obs[active], indices=active)`` (one ActBatch) per step over the slots still
    running, and records each step in ``eps[i]``. A slot whose env terminates (AntMaze: the goal
    is reached) is never stepped again, and its server episode does not act again (it is left as
    it is, for the caller to end with the others); the other slots go on. Stops when every slot
    has terminated. ``on_call(responses, seconds)`` sees each call. Returns the last
    observations (a terminated slot's: the one its env terminated with)."""
    obs = np.array(obs, copy=True)
    active = list(range(len(envs)))
    for t in range(horizon):
        if not active:
            break
        actions = agent.act(obs[active], indices=active)
        rs = agent.last
        if on_call is not None:
            on_call(rs, agent.latencies[-1])
        still = []
        for j, i in enumerate(active):
            o, reward, terminated, _, info = envs[i].step(actions[j])
            eps[i].record(t, obs[i, :2], reason_name(rs[j].replan_reason), reward, keep[i])
            eps[i].note_completions(info)
            obs[i] = o
            if not terminated:
                still.append(i)
        active = still
    return obs


def _versions() -> dict:
    """Python and package versions, for the result's provenance."""
    import importlib.metadata as md

    v = {"python": platform.python_version()}
    for pkg in ("diar-sim", "grpcio", "protobuf", "mujoco", "gymnasium", "gymnasium-robotics", "numpy"):
        try:
            v[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    return v
