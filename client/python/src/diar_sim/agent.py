"""Gymnasium-facing agents over the DIAR policy server.

``DiarAgent`` drives one env (``action = agent.act(obs)``; ``agent.reset()`` starts a new server
episode); ``VectorDiarAgent`` drives ``n`` envs with one ActBatch call per step::

    from diar_sim.client import DiarClient
    from diar_sim.agent import DiarAgent
    from diar_sim.envs import make_eval_env

    env = make_eval_env("umaze", seed=0)
    with DiarAgent(DiarClient("127.0.0.1:50051"), options={"mode": "diar"}) as agent:
        obs, _ = env.reset(seed=1)
        agent.reset(seed=1)
        done = False
        while not done:
            obs, r, term, trunc, info = env.step(agent.act(obs))
            done = term or trunc
        summary = agent.end()           # the server's EpisodeSummary

Each agent records, per step, the client-observed latency (seconds), the replan reason and the
server time, in ``agent.latencies`` / ``agent.reasons`` / ``agent.server_us`` (reset with the
episode; the vector agent records one latency per ActBatch call and a (n,) reasons row per step).

``resumable=True`` with ``fallbacks=["host-b:50051", ...]`` makes the episodes survive the loss
of a server: a step that fails with UNAVAILABLE is decided again, transparently, on the next
server from the episode's resume token (see :class:`~diar_sim.session.PolicySession`). The
next episode starts on the server the last one ended on; ``agent.failovers`` counts the moves.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from .client import DiarClient, PolicySession, make_options
from .session import batch_indices

__all__ = ["DiarAgent", "VectorDiarAgent"]


def _flat_obs(obs):
    if isinstance(obs, dict):  # gymnasium-robotics' goal-dict observations
        obs = obs["observation"]
    return obs


class _Targets:
    """An agent's servers: the primary client and the fallbacks (clients made from strings are
    the agent's). Each new session starts on the target the previous one ended on."""

    def __init__(self, client: DiarClient, fallbacks: Sequence[DiarClient | str], resumable: bool):
        if isinstance(fallbacks, str):
            fallbacks = [fallbacks]
        if fallbacks and not resumable:
            raise ValueError("fallbacks need resumable=True (only a resumable episode can move)")
        self.resumable = resumable
        self.owned = [client.with_target(f) for f in fallbacks if isinstance(f, str)]
        made = iter(self.owned)
        self.clients = [client, *(next(made) if isinstance(f, str) else f for f in fallbacks)]
        self.current = 0
        self.failovers = 0

    def session_args(self) -> dict:
        """PolicySession's client and failover keywords, starting at the current target."""
        i, cs = self.current, self.clients
        if not self.resumable:
            return {"client": cs[0]}
        return {"client": cs[i], "resumable": True, "fallbacks": cs[i + 1:] + cs[:i]}

    def replaced(self, session: PolicySession | None) -> None:
        """Records where ``session`` (done, about to be replaced) ended and its failovers."""
        if session is None:
            return
        self.failovers += session.failovers
        for k, c in enumerate(self.clients):
            if c is session.client:
                self.current = k

    def close(self) -> None:
        for c in self.owned:
            c.close()


class DiarAgent:
    """One episode at a time over ``Act`` (``mode="unary"``) or one stream per episode
    (``mode="stream"``).

    Args:
        client: a :class:`DiarClient` (or a target string).
        model: model name (``""``: the server's default).
        options: episode options (dict or ``EpisodeOptions``; unset fields take the model's
            defaults).
        mode: ``"unary"`` or ``"stream"``.
        timeout: per-step deadline in seconds (default: the client's).
        resumable: start resumable episodes (servers with ``--resume-key-file``).
        fallbacks: servers (clients or ``host:port``) to continue on when one is UNAVAILABLE
            (needs ``resumable``).
    """

    def __init__(self, client: DiarClient | str, model: str = "", options=None, mode: str = "unary",
                 timeout: float | None = None, *, resumable: bool = False,
                 fallbacks: Sequence[DiarClient | str] = ()):
        if mode not in ("unary", "stream"):
            raise ValueError("DiarAgent mode must be 'unary' or 'stream' (VectorDiarAgent uses ActBatch)")
        self._owns_client = isinstance(client, str)
        self.client = DiarClient(client) if isinstance(client, str) else client
        self._targets = _Targets(self.client, fallbacks, resumable)
        self.model = model
        self.options = make_options(options)
        self.mode = mode
        self.timeout = timeout
        self.session: PolicySession | None = None
        self.summary = None
        self._clear()

    def _clear(self):
        self.latencies: list[float] = []
        self.reasons: list[int] = []
        self.server_us: list[int] = []
        self.last = None

    def reset(self, seed: int | None = None) -> None:
        """Ends the current episode (if any) and starts a new one with ``seed``."""
        self.end()
        self._clear()
        self._targets.replaced(self.session)
        self.session = None
        self.session = PolicySession(**self._targets.session_args(), model=self.model, seed=seed,
                                     options=self.options, mode=self.mode, timeout=self.timeout).start()

    def act(self, obs) -> np.ndarray:
        """The action for ``obs`` (starts an episode first if none is running)."""
        if self.session is None or not self.session.active:
            self.reset()
        t0 = time.perf_counter()
        try:
            r = self.session.act(_flat_obs(obs))
        except BaseException:
            self.session._abandon()
            raise
        self.latencies.append(time.perf_counter() - t0)
        self.reasons.append(r.replan_reason)
        self.server_us.append(r.server_time_us)
        self.last = r
        return np.asarray(r.action, dtype=np.float32)

    __call__ = act

    @property
    def episode_id(self) -> str | None:
        return self.session.episode_id if self.session is not None else None

    @property
    def failovers(self) -> int:
        """Failovers of every episode so far (resumable agents)."""
        return self._targets.failovers + (self.session.failovers if self.session is not None else 0)

    def end(self):
        """Ends the running episode; returns its EpisodeSummary (``None`` if none ran)."""
        if self.session is not None and self.session.active:
            self.summary = self.session.end()
            return self.summary
        return None

    def close(self) -> None:
        try:
            self.end()
        finally:
            self._targets.close()
            if self._owns_client:
                self.client.close()

    def __enter__(self) -> DiarAgent:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None and self.session is not None and self.session.active:
            self.session._abandon()
        self.close()


class VectorDiarAgent:
    """``n`` episodes stepped together: ``actions = agent.act(obs)`` with ``obs`` of shape
    (n, obs_dim) (a list of per-env observations or a vector env's batch) and one ActBatch call.

    ``reset(seeds)`` starts ``len(seeds)`` fresh episodes (this can change ``n``);
    ``reset(seeds, indices=[...])`` restarts only those slots (for auto-resetting vector envs).
    ``resumable`` and ``fallbacks``: as :class:`DiarAgent`.
    """

    def __init__(self, client: DiarClient | str, n: int, model: str = "", options=None,
                 timeout: float | None = None, *, resumable: bool = False,
                 fallbacks: Sequence[DiarClient | str] = ()):
        self._owns_client = isinstance(client, str)
        self.client = DiarClient(client) if isinstance(client, str) else client
        self._targets = _Targets(self.client, fallbacks, resumable)
        self.n = n
        self.model = model
        self.options = make_options(options)
        self.timeout = timeout
        self.session: PolicySession | None = None
        self.summaries = None
        self._clear()

    def _clear(self):
        self.latencies: list[float] = []
        self.reasons: list[np.ndarray] = []
        self.server_us: list[np.ndarray] = []
        self.last = None

    def reset(self, seeds: Sequence[int] | int | None = None, indices: Sequence[int] | None = None) -> None:
        if indices is not None:
            if self.session is None or not self.session.active:
                raise RuntimeError("reset(indices=...) needs running episodes; call reset() first")
            for k, i in enumerate(indices):
                s = None if seeds is None else (int(seeds) + k if np.isscalar(seeds) else int(seeds[k]))
                self.session.restart(int(i), seed=s)
            return
        self.end()
        self._clear()
        if seeds is not None and not np.isscalar(seeds):
            self.n = len(seeds)
        self._targets.replaced(self.session)
        self.session = None
        self.session = PolicySession(**self._targets.session_args(), model=self.model, seed=seeds,
                                     options=self.options, mode="batch", n=self.n, timeout=self.timeout).start()

    def act(self, obs, indices: Sequence[int] | None = None) -> np.ndarray:
        """Actions (n, act_dim) for ``obs`` (n, obs_dim); with ``indices``, only those slots act
        (``obs`` and the result have one row per index, in that order): the others, e.g. envs
        that terminated, are not stepped on the server either."""
        if self.session is None or not self.session.active:
            self.reset()
        if isinstance(obs, dict):
            obs = obs["observation"]
        obs = np.asarray(obs, dtype=np.float32)
        if indices is not None:
            batch_indices(self.n, indices)  # a bad argument raises here and leaves the episodes running
        t0 = time.perf_counter()
        try:
            rs = self.session.act(obs, indices=indices)
        except BaseException:
            self.session._abandon()
            raise
        self.latencies.append(time.perf_counter() - t0)
        self.reasons.append(np.fromiter((r.replan_reason for r in rs), dtype=np.int8, count=len(rs)))
        self.server_us.append(np.fromiter((r.server_time_us for r in rs), dtype=np.int64, count=len(rs)))
        self.last = rs
        return np.array([r.action for r in rs], dtype=np.float32)

    __call__ = act

    @property
    def episode_ids(self) -> list[str]:
        return list(self.session.episode_ids) if self.session is not None else []

    @property
    def failovers(self) -> int:
        """Failovers of every batch of episodes so far (resumable agents)."""
        return self._targets.failovers + (self.session.failovers if self.session is not None else 0)

    def end(self):
        if self.session is not None and self.session.active:
            self.summaries = self.session.end()
            return self.summaries
        return None

    def close(self) -> None:
        try:
            self.end()
        finally:
            self._targets.close()
            if self._owns_client:
                self.client.close()

    def __enter__(self) -> VectorDiarAgent:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None and self.session is not None and self.session.active:
            self.session._abandon()
        self.close()
