"""``PolicySession``: one episode, or n episodes stepped together, on one served model."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from .errors import DiarError, NotFound, Unavailable
from .failover import Targets, resume_all, with_failover
from .options import make_options, obs_list
from .proto import policy_pb2 as pb
from .stream import StreamCall

if TYPE_CHECKING:
    from .client import DiarClient

_DEFAULT = object()


def batch_indices(n: int, indices: Sequence[int] | None) -> list[int]:
    """The slots a batch step acts on: all ``n``, or ``indices`` (distinct, in 0..n-1, not empty)."""
    idx = list(range(n)) if indices is None else [int(i) for i in indices]
    if not idx or len(set(idx)) != len(idx) or not all(0 <= i < n for i in idx):
        raise ValueError(f"indices must be distinct slots in 0..{n - 1}, got {idx}")
    return idx


class PolicySession:
    """One episode (``mode="unary"`` or ``"stream"``) or ``n`` episodes stepped together
    (``mode="batch"``) on one model, as a context manager::

        with PolicySession(client, mode="stream", seed=3) as s:
            for t in range(300):
                r = s.act(obs)                      # ActResponse
                obs = env.step(r.action)[0]
        summary = s.summary                         # EpisodeSummary (set by end())

        with PolicySession(client, mode="batch", n=8, seed=[0, 1, ..., 7]) as s:
            rs = s.act(obs_matrix)                  # list of 8 ActResponses (one ActBatch call)

    * ``unary``: StartEpisode on start, one Act per step (with its step index: retries are
      replays), EndEpisode on end.
    * ``stream``: one StreamEpisode call; the first message starts the episode and carries the
      first observation, so :attr:`episode_id` is known after the first :meth:`act`. Ending
      reads the summary (GetEpisode) and half-closes the stream, which ends the episode.
    * ``batch``: ``n`` StartEpisode calls, one ActBatch per step, ``n`` EndEpisode calls.
      :meth:`restart` replaces one slot's episode (for auto-resetting vector envs).

    ``seed`` is an int (batch: a list of ``n`` ints, or one int: slot i gets ``seed + i``) or
    ``None`` (the server draws one). ``timeout`` is the per-step deadline (default: the
    client's).

    ``resumable=True`` starts resumable episodes (the servers need ``--resume-key-file``, the
    same one and the same bundles) and keeps each episode's latest ``resume_token`` in
    :attr:`resume_tokens`. When a call fails with UNAVAILABLE (the server died or is shutting
    down), the session moves to the next of the primary ``client`` and the ``fallbacks``
    (clients or ``host:port`` strings; round robin), continues its episodes there from their
    tokens (ResumeEpisode; stream mode: a new stream whose first message carries the token and
    the observation) and decides the failed step again with the same step index: the caller
    gets the ActResponse the lost server would have given. Each target is tried once per failed
    call (the current one last); when all fail, the original :class:`Unavailable` is raised.
    :attr:`client` is the current target's client, :attr:`failovers` counts the moves. A
    session that is not resumable never fails over.
    """

    MODES = ("unary", "stream", "batch")

    def __init__(self, client: DiarClient, model: str = "", seed=None, options=None, mode: str = "unary",
                 n: int = 1, timeout=None, *, resumable: bool = False,
                 fallbacks: Sequence[DiarClient | str] = ()):
        if mode not in self.MODES:
            raise ValueError(f"mode must be one of {self.MODES}, got {mode!r}")
        if n < 1 or (mode != "batch" and n != 1):
            raise ValueError("n must be 1, or >= 1 in batch mode")
        if fallbacks and not resumable:
            raise ValueError("fallbacks need resumable=True (only a resumable episode can move)")
        self.client = client
        self.resumable = bool(resumable)
        self.targets = Targets(client, fallbacks)
        self.failovers = 0
        self.model_name = model
        self.mode = mode
        self.n = n
        self.options = make_options(options)
        self.timeout = client.deadline if timeout is None else timeout
        if mode == "batch":
            if seed is None or isinstance(seed, (int, np.integer)):
                seeds = [None if seed is None else int(seed) + i for i in range(n)]
            else:
                seeds = [None if s is None else int(s) for s in seed]
                if len(seeds) != n:
                    raise ValueError(f"need {n} seeds, got {len(seeds)}")
            self._seeds = seeds
        else:
            self._seeds = [None if seed is None else int(seed)]
        self.episode_ids: list[str] = []
        self.steps: list[int] = []
        self.started: list[pb.StartEpisodeResponse | None] = []
        self.resume_tokens: list[bytes] = []
        self.summary: pb.EpisodeSummary | list[pb.EpisodeSummary] | None = None
        self.last: pb.ActResponse | list[pb.ActResponse] | None = None
        self._stream: StreamCall | None = None
        self._stream_resume: bytes | None = None  # the next stream message resumes from this token
        self._active = False

    # -- lifecycle --
    def __enter__(self) -> PolicySession:
        self.start()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if not self._active:
            return
        if exc_type is None:
            self.end()
        else:
            self._abandon()

    @property
    def active(self) -> bool:
        return self._active

    @property
    def episode_id(self) -> str | None:
        """The episode's id (unary/stream; in stream mode known after the first act)."""
        return self.episode_ids[0] if self.episode_ids and self.episode_ids[0] else None

    @property
    def step(self) -> int:
        """The next step's index (unary/stream)."""
        return self.steps[0] if self.steps else 0

    @property
    def target(self) -> str:
        """The current target (``host:port``): the primary's, or a fallback's after a failover."""
        return self.client.target

    @property
    def resume_token(self) -> bytes:
        """The episode's latest resume token (unary/stream; empty when not resumable)."""
        return self.resume_tokens[0] if self.resume_tokens else b""

    @property
    def seed(self):
        if self.mode == "batch":
            return [s.seed if s is not None else None for s in self.started] or self._seeds
        st = self.started[0] if self.started else None
        return st.seed if st is not None else self._seeds[0]

    def _start_request(self, seed) -> pb.StartEpisodeRequest:
        req = pb.StartEpisodeRequest(model=self.model_name, options=self.options, resumable=self.resumable)
        if seed is not None:
            req.seed = seed
        return req

    def start(self) -> PolicySession:
        if self._active:
            raise RuntimeError("the session is already started")
        self.summary, self.last = None, None
        self.client = self.targets.current
        if self.mode == "stream":
            self.episode_ids, self.steps, self.started, self.resume_tokens = [""], [0], [None], [b""]
            self._stream, self._stream_resume = StreamCall(self.client, stream_timeout=None), None
        else:
            with_failover(self, self._start_all, lambda client: None)
        self._active = True
        return self

    def _start_all(self) -> None:
        """StartEpisode of every slot on the current target (all or nothing)."""
        self.episode_ids, self.steps, self.started, self.resume_tokens = [], [], [], []
        try:
            for s in self._seeds:
                r = self._start_one(s)
                self.started.append(r)
                self.episode_ids.append(r.episode_id)
                self.steps.append(0)
                self.resume_tokens.append(r.resume_token)
        except BaseException:
            self._end_ids(self.episode_ids)
            raise

    def _start_one(self, seed) -> pb.StartEpisodeResponse:
        if self.resumable:
            return self.client.start_episode(self.model_name, seed=seed, options=self.options, resumable=True)
        return self.client.start_episode(self.model_name, seed=seed, options=self.options)

    def _switch_to(self, index: int) -> None:
        """Makes target ``index`` current (called by the failover after a reattach there)."""
        self.targets.index = index
        self.client = self.targets.client(index)
        self.failovers += 1

    def _resume_all(self, client: DiarClient) -> None:
        resume_all(self, client)

    def _reopen_stream(self, client: DiarClient) -> None:
        """A new stream on ``client`` whose first message resumes from the latest token (or,
        before the first answer, starts the episode again)."""
        if self.steps[0] > 0 and not self.resume_tokens[0]:
            raise DiarError("no resume token to continue the stream from", method="StreamEpisode")
        if self._stream is not None:
            self._stream.cancel()
        self._stream = StreamCall(client, stream_timeout=None)
        self._stream_resume = self.resume_tokens[0] or None

    def restart(self, index: int = 0, seed=_DEFAULT) -> pb.StartEpisodeResponse:
        """Ends slot ``index``'s episode and starts a fresh one there (unary and batch modes)."""
        if self.mode == "stream":
            raise RuntimeError("restart is not available in stream mode: end the session and start another")
        if not self._active:
            raise RuntimeError("the session is not started")
        seed = self._seeds[index] if seed is _DEFAULT else seed
        return with_failover(self, lambda: self._restart_slot(index, seed), self._resume_all)

    def _restart_slot(self, index: int, seed) -> pb.StartEpisodeResponse:
        try:
            self.client.end_episode(self.episode_ids[index])
        except NotFound:
            pass
        r = self._start_one(seed)
        self.started[index], self.episode_ids[index], self.steps[index] = r, r.episode_id, 0
        self.resume_tokens[index] = r.resume_token
        return r

    def act(self, observation, timeout=None, indices: Sequence[int] | None = None):
        """One step: an ``ActResponse`` (batch mode: ``observation`` is (n, obs_dim) and the
        result a list of ``n`` ActResponses).

        Batch mode, ``indices``: step only those slots (``observation`` is then
        (len(indices), obs_dim) and the result in that order); the others are left where they
        are, e.g. the episodes of envs that terminated, which must not act again."""
        if not self._active:
            raise RuntimeError("the session is not started (use it as a context manager or call start())")
        if indices is not None and self.mode != "batch":
            raise ValueError("indices apply to batch mode only")
        timeout = self.timeout if timeout is None else timeout
        if self.mode == "unary":
            r = with_failover(self, lambda: self.client.act(self.episode_ids[0], observation, step=self.steps[0],
                                                            timeout=timeout), self._resume_all)
            self.steps[0] += 1
            rs = [r]
        elif self.mode == "stream":
            r = with_failover(self, lambda: self._stream_step(obs_list(observation), timeout), self._reopen_stream)
            if not self.episode_ids[0]:
                self.episode_ids[0] = r.episode_id
            self.steps[0] += 1
            rs = [r]
        else:
            idx = batch_indices(self.n, indices)
            r = rs = with_failover(self, lambda: self.client.act_batch(
                [self.episode_ids[i] for i in idx], observation, steps=[self.steps[i] for i in idx],
                timeout=timeout), self._resume_all)
            for i in idx:
                self.steps[i] += 1
            if self.resumable:
                for i, x in zip(idx, rs):
                    self.resume_tokens[i] = x.resume_token
        if self.resumable and self.mode != "batch":
            self.resume_tokens = [x.resume_token for x in rs]
        self.last = r
        return r

    def _stream_step(self, observation: list[float], timeout) -> pb.ActResponse:
        msg = pb.EpisodeRequest(observation=observation, step=self.steps[0])
        if self._stream_resume is not None:
            msg.resume_token = self._stream_resume
        elif self.steps[0] == 0:
            msg.start.CopyFrom(self._start_request(self._seeds[0]))
        r = self._stream.send(msg, timeout)
        self._stream_resume = None
        return r

    def get_summary(self):
        """Counters so far (GetEpisode) without ending (batch: a list)."""
        if self.mode == "batch":
            return with_failover(self, lambda: [self.client.get_episode(e) for e in self.episode_ids],
                                 self._resume_all)
        if not self.episode_id:
            raise RuntimeError("no episode yet (stream mode starts it with the first act)")
        if self.mode == "stream":
            return self.client.get_episode(self.episode_id)
        return with_failover(self, lambda: self.client.get_episode(self.episode_id), self._resume_all)

    def end(self):
        """Ends the episode(s) and returns the summary (batch: a list); also kept in
        :attr:`summary`."""
        if not self._active:
            return self.summary
        self._active = False
        try:
            if self.mode == "stream":
                self.summary = self._end_stream()
            elif self.mode == "unary":
                self.summary = with_failover(self, lambda: self.client.end_episode(self.episode_ids[0]),
                                             self._resume_all)
            else:
                self.summary = with_failover(self, lambda: [self.client.end_episode(e) for e in self.episode_ids],
                                             self._resume_all)
        finally:
            self.targets.close()
        return self.summary

    def _end_stream(self) -> pb.EpisodeSummary | None:
        """Reads the summary (GetEpisode) and half-closes the stream, which ends the episode. A
        resumable episode whose server is gone is resumed on the next target (ResumeEpisode)
        and ended there (EndEpisode)."""
        if not (self.resumable and self.resume_tokens[0]):
            summary = None
            try:
                if self.episode_id:
                    summary = self.client.get_episode(self.episode_id)
            finally:
                self._stream.close()
            return summary
        moved: list[DiarClient] = []

        def attempt() -> pb.EpisodeSummary:
            if moved:
                return self.client.end_episode(self.episode_id)
            summary = self.client.get_episode(self.episode_id)
            self._stream.close()
            return summary

        def reattach(client: DiarClient) -> None:
            self._stream.cancel()
            self._resume_all(client)
            moved.append(client)

        return with_failover(self, attempt, reattach)

    def _end_ids(self, ids):
        for e in ids:
            try:
                self.client.end_episode(e, timeout=2.0)
            except DiarError:
                pass

    def _abandon(self) -> None:
        """Frees the server-side episode(s) after an error, without raising."""
        self._active = False
        try:
            if self.mode == "stream":
                if self._stream is not None:
                    self._stream.cancel()
            else:
                self._end_ids(self.episode_ids)
        finally:
            self.targets.close()
