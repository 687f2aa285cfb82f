"""``PolicySession``: one episode, or n episodes stepped together, on one served model."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .errors import DiarError, NotFound
from .options import make_options, obs_list
from .proto import policy_pb2 as pb
from .stream import StreamCall

if TYPE_CHECKING:
    from .client import DiarClient

_DEFAULT = object()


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
    """

    MODES = ("unary", "stream", "batch")

    def __init__(self, client: DiarClient, model: str = "", seed=None, options=None, mode: str = "unary",
                 n: int = 1, timeout=None):
        if mode not in self.MODES:
            raise ValueError(f"mode must be one of {self.MODES}, got {mode!r}")
        if n < 1 or (mode != "batch" and n != 1):
            raise ValueError("n must be 1, or >= 1 in batch mode")
        self.client = client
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
        self.summary: pb.EpisodeSummary | list[pb.EpisodeSummary] | None = None
        self.last: pb.ActResponse | list[pb.ActResponse] | None = None
        self._stream: StreamCall | None = None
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
    def seed(self):
        if self.mode == "batch":
            return [s.seed if s is not None else None for s in self.started] or self._seeds
        st = self.started[0] if self.started else None
        return st.seed if st is not None else self._seeds[0]

    def _start_request(self, seed) -> pb.StartEpisodeRequest:
        req = pb.StartEpisodeRequest(model=self.model_name, options=self.options)
        if seed is not None:
            req.seed = seed
        return req

    def start(self) -> PolicySession:
        if self._active:
            raise RuntimeError("the session is already started")
        self.summary, self.last = None, None
        if self.mode == "stream":
            self.episode_ids, self.steps, self.started = [""], [0], [None]
            self._stream = StreamCall(self.client, stream_timeout=None)
        else:
            self.episode_ids, self.steps, self.started = [], [], []
            try:
                for s in self._seeds:
                    r = self.client.start_episode(self.model_name, seed=s, options=self.options)
                    self.started.append(r)
                    self.episode_ids.append(r.episode_id)
                    self.steps.append(0)
            except BaseException:
                self._end_ids(self.episode_ids)
                raise
        self._active = True
        return self

    def restart(self, index: int = 0, seed=_DEFAULT) -> pb.StartEpisodeResponse:
        """Ends slot ``index``'s episode and starts a fresh one there (unary and batch modes)."""
        if self.mode == "stream":
            raise RuntimeError("restart is not available in stream mode: end the session and start another")
        if not self._active:
            raise RuntimeError("the session is not started")
        seed = self._seeds[index] if seed is _DEFAULT else seed
        try:
            self.client.end_episode(self.episode_ids[index])
        except NotFound:
            pass
        r = self.client.start_episode(self.model_name, seed=seed, options=self.options)
        self.started[index], self.episode_ids[index], self.steps[index] = r, r.episode_id, 0
        return r

    def act(self, observation, timeout=None):
        """One step: an ``ActResponse`` (batch mode: ``observation`` is (n, obs_dim) and the
        result a list of ``n`` ActResponses)."""
        if not self._active:
            raise RuntimeError("the session is not started (use it as a context manager or call start())")
        timeout = self.timeout if timeout is None else timeout
        if self.mode == "unary":
            r = self.client.act(self.episode_ids[0], observation, step=self.steps[0], timeout=timeout)
            self.steps[0] += 1
        elif self.mode == "stream":
            msg = pb.EpisodeRequest(observation=obs_list(observation), step=self.steps[0])
            if self.steps[0] == 0:
                msg.start.CopyFrom(self._start_request(self._seeds[0]))
            r = self._stream.send(msg, timeout)
            if not self.episode_ids[0]:
                self.episode_ids[0] = r.episode_id
            self.steps[0] += 1
        else:
            r = self.client.act_batch(self.episode_ids, observation, steps=self.steps, timeout=timeout)
            for i in range(self.n):
                self.steps[i] += 1
        self.last = r
        return r

    def get_summary(self):
        """Counters so far (GetEpisode) without ending (batch: a list)."""
        if self.mode == "batch":
            return [self.client.get_episode(e) for e in self.episode_ids]
        if not self.episode_id:
            raise RuntimeError("no episode yet (stream mode starts it with the first act)")
        return self.client.get_episode(self.episode_id)

    def end(self):
        """Ends the episode(s) and returns the summary (batch: a list); also kept in
        :attr:`summary`."""
        if not self._active:
            return self.summary
        self._active = False
        if self.mode == "stream":
            summary = None
            try:
                if self.episode_id:
                    summary = self.client.get_episode(self.episode_id)
            finally:
                self._stream.close()
            self.summary = summary
        elif self.mode == "unary":
            self.summary = self.client.end_episode(self.episode_ids[0])
        else:
            self.summary = [self.client.end_episode(e) for e in self.episode_ids]
        return self.summary

    def _end_ids(self, ids):
        for e in ids:
            try:
                self.client.end_episode(e, timeout=2.0)
            except DiarError:
                pass

    def _abandon(self) -> None:
        """Frees the server-side episode(s) after an error, without raising."""
        self._active = False
        if self.mode == "stream":
            if self._stream is not None:
                self._stream.cancel()
        else:
            self._end_ids(self.episode_ids)
