"""Python client of the DIAR policy server (``diar.v1.PolicyService`` / ``AdminService``).

Needs the ``[client]`` extra (grpcio, protobuf)::

    from diar_sim.client import DiarClient

    client = DiarClient("127.0.0.1:50051", deadline=10.0, retries=3)
    client.wait_for_serving(timeout=30)
    with client.session(seed=0, options={"mode": "diar", "num_samples": 64}) as s:
        r = s.act([0.1, 0.2, 0.0, 0.0])          # an ActResponse: r.action, r.replan_reason, ...
        summary = s.end()                         # an EpisodeSummary

Behaviour
---------
* **Deadlines.** Every call gets a deadline: ``timeout=`` on the call, else the client's
  ``deadline`` (seconds; ``None`` = none). The deadline applies to each attempt.
* **Retries.** UNAVAILABLE (server loading or restarting, connection refused) is retried up to
  ``retries`` times with exponential backoff and jitter (``backoff`` doubling up to
  ``max_backoff``). RESOURCE_EXHAUSTED (episode table or inference queue full) is retried too,
  but at most ``resource_exhausted_retries`` times and with a longer backoff, so an overloaded
  server is not hammered. No other code is retried. Every ``Act`` / ``ActBatch`` request of a
  session carries its step index, so the server answers a retried step from its replay slot and
  never decides a step twice. Streams are never retried.
* **Errors.** A failed call raises a :class:`DiarError` subclass picked by the status code
  (:class:`InvalidArgument`, :class:`NotFound`, :class:`ResourceExhausted`,
  :class:`DeadlineExceeded`, :class:`Unavailable`, :class:`Unauthenticated`, ...), carrying
  ``code``, ``details`` and ``method``. :class:`InvalidArgument` also has ``field``: the server
  starts such messages with the offending field (``"observation: has 3 values, ..."``).
* **Auth.** ``token=`` sends ``authorization: Bearer <token>`` on every call.

Sessions (:meth:`DiarClient.session`, or :class:`PolicySession` directly) run one episode
(``mode="unary"``: StartEpisode, Act per step, EndEpisode; ``mode="stream"``: one
StreamEpisode call for the whole episode) or ``n`` episodes side by side (``mode="batch"``:
one ActBatch call per step for all of them).
"""

from __future__ import annotations

import queue
import random
import re
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import grpc
import numpy as np

from .proto import policy_pb2 as pb
from .proto import policy_pb2_grpc as pb_grpc

__all__ = [
    "DiarClient",
    "PolicySession",
    "DiarError",
    "InvalidArgument",
    "NotFound",
    "AlreadyExists",
    "ResourceExhausted",
    "DeadlineExceeded",
    "Unavailable",
    "Unauthenticated",
    "PermissionDenied",
    "FailedPrecondition",
    "Aborted",
    "OutOfRange",
    "Cancelled",
    "Unimplemented",
    "Internal",
    "REPLAN_REASONS",
    "reason_name",
    "make_options",
    "pb",
]

#: ReplanReason enum value -> short name.
REPLAN_REASONS = {
    pb.REPLAN_REASON_NONE: "none",
    pb.REPLAN_REASON_START: "start",
    pb.REPLAN_REASON_HORIZON: "horizon",
    pb.REPLAN_REASON_REVALUATION: "revaluation",
}


def reason_name(reason: int) -> str:
    """``"none" | "start" | "horizon" | "revaluation"`` for a ``ReplanReason`` value."""
    return REPLAN_REASONS.get(reason, f"unknown({reason})")


# ---- errors ------------------------------------------------------------------------------------


class DiarError(Exception):
    """A failed call. ``code`` is the ``grpc.StatusCode`` (``None`` for client-side errors)."""

    code: grpc.StatusCode | None = None

    def __init__(self, details: str, code: grpc.StatusCode | None = None, method: str = ""):
        self.details = details
        if code is not None:
            self.code = code
        self.method = method
        where = f"{method}: " if method else ""
        name = self.code.name if self.code is not None else "CLIENT_ERROR"
        super().__init__(f"{where}{name}: {details}")


class InvalidArgument(DiarError, ValueError):
    """INVALID_ARGUMENT. ``field`` is the offending field named by the server, or ``None``."""

    code = grpc.StatusCode.INVALID_ARGUMENT
    _FIELD = re.compile(r"^([A-Za-z_][\w.\[\]]*):\s")

    def __init__(self, details: str, code=None, method: str = ""):
        super().__init__(details, code, method)
        m = self._FIELD.match(details or "")
        self.field = m.group(1) if m else None


class NotFound(DiarError, LookupError):
    """NOT_FOUND: unknown model, or unknown / ended / expired episode."""

    code = grpc.StatusCode.NOT_FOUND


class AlreadyExists(DiarError):
    code = grpc.StatusCode.ALREADY_EXISTS


class ResourceExhausted(DiarError):
    """RESOURCE_EXHAUSTED: too many episodes, or the inference queue is full."""

    code = grpc.StatusCode.RESOURCE_EXHAUSTED


class DeadlineExceeded(DiarError, TimeoutError):
    """DEADLINE_EXCEEDED: the deadline passed before the answer came."""

    code = grpc.StatusCode.DEADLINE_EXCEEDED


class Unavailable(DiarError, ConnectionError):
    """UNAVAILABLE: no connection, or the server is loading or shutting down."""

    code = grpc.StatusCode.UNAVAILABLE


class Unauthenticated(DiarError, PermissionError):
    """UNAUTHENTICATED: a bearer token is required and was missing or wrong."""

    code = grpc.StatusCode.UNAUTHENTICATED


class PermissionDenied(DiarError, PermissionError):
    code = grpc.StatusCode.PERMISSION_DENIED


class FailedPrecondition(DiarError):
    """FAILED_PRECONDITION: e.g. an ActRequest.step that is neither the next step nor a retry."""

    code = grpc.StatusCode.FAILED_PRECONDITION


class Aborted(DiarError):
    code = grpc.StatusCode.ABORTED


class OutOfRange(DiarError):
    code = grpc.StatusCode.OUT_OF_RANGE


class Cancelled(DiarError):
    code = grpc.StatusCode.CANCELLED


class Unimplemented(DiarError):
    code = grpc.StatusCode.UNIMPLEMENTED


class Internal(DiarError):
    """INTERNAL, UNKNOWN or DATA_LOSS: a server-side failure."""

    code = grpc.StatusCode.INTERNAL


_BY_CODE: dict[grpc.StatusCode, type[DiarError]] = {
    c.code: c
    for c in (
        InvalidArgument, NotFound, AlreadyExists, ResourceExhausted, DeadlineExceeded, Unavailable,
        Unauthenticated, PermissionDenied, FailedPrecondition, Aborted, OutOfRange, Cancelled,
        Unimplemented, Internal,
    )
}
_BY_CODE[grpc.StatusCode.UNKNOWN] = Internal
_BY_CODE[grpc.StatusCode.DATA_LOSS] = Internal


def error_from_rpc(err: grpc.RpcError, method: str = "") -> DiarError:
    """The :class:`DiarError` for a ``grpc.RpcError``."""
    code = err.code() if hasattr(err, "code") else grpc.StatusCode.UNKNOWN
    details = (err.details() if hasattr(err, "details") else None) or str(err)
    cls = _BY_CODE.get(code, DiarError)
    return cls(details, code, method)


# ---- options and observations ------------------------------------------------------------------

_OPTION_FIELDS = {f.name for f in pb.EpisodeOptions.DESCRIPTOR.fields}


def make_options(options: pb.EpisodeOptions | Mapping[str, Any] | None = None, **kwargs) -> pb.EpisodeOptions:
    """An ``EpisodeOptions`` from a message, a dict and/or keyword arguments (``None`` values are
    left unset, so the server takes the model's default)."""
    out = pb.EpisodeOptions()
    if isinstance(options, pb.EpisodeOptions):
        out.CopyFrom(options)
    elif options:
        kwargs = {**dict(options), **kwargs}
    for k, v in kwargs.items():
        if k not in _OPTION_FIELDS:
            raise ValueError(f"unknown episode option {k!r}; known: {sorted(_OPTION_FIELDS)}")
        if v is not None:
            setattr(out, k, v)
    return out


def _obs(observation) -> list[float]:
    return np.asarray(observation, dtype=np.float32).reshape(-1).tolist()


# grpc.health.v1 by hand (two one-field messages), so no extra package is needed:
# HealthCheckRequest {string service = 1}, HealthCheckResponse {ServingStatus status = 1}.
HEALTH_STATUS = {0: "UNKNOWN", 1: "SERVING", 2: "NOT_SERVING", 3: "SERVICE_UNKNOWN"}


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _health_request(service: str) -> bytes:
    raw = service.encode()
    return b"\x0a" + _varint(len(raw)) + raw if raw else b""


def _health_status(data: bytes) -> str:
    """The ``status`` field of an encoded HealthCheckResponse (unknown fields skipped)."""
    i, status = 0, 0
    while i < len(data):
        key, shift = 0, 0
        while True:
            b = data[i]
            i += 1
            key |= (b & 0x7F) << shift
            shift += 7
            if not b & 0x80:
                break
        field, wire = key >> 3, key & 7
        if wire == 0:
            val, shift = 0, 0
            while True:
                b = data[i]
                i += 1
                val |= (b & 0x7F) << shift
                shift += 7
                if not b & 0x80:
                    break
            if field == 1:
                status = val
        elif wire == 2:
            ln, shift = 0, 0
            while True:
                b = data[i]
                i += 1
                ln |= (b & 0x7F) << shift
                shift += 7
                if not b & 0x80:
                    break
            i += ln
        elif wire == 1:
            i += 8
        elif wire == 5:
            i += 4
        else:
            raise ValueError(f"bad wire type {wire} in a HealthCheckResponse")
    return HEALTH_STATUS.get(status, f"UNKNOWN({status})")


# ---- the client --------------------------------------------------------------------------------


class DiarClient:
    """Typed client of one server.

    Args:
        target: ``host:port`` (or any gRPC target string).
        deadline: default per-attempt deadline in seconds (``None``: none).
        retries: most retries of an UNAVAILABLE call.
        token: bearer token for servers started with ``--auth-token``.
        backoff: first retry delay in seconds (doubles per retry, with jitter).
        max_backoff: longest retry delay.
        resource_exhausted_retries: most retries of a RESOURCE_EXHAUSTED call (also bounded by
            ``retries``).
        channel: an existing ``grpc.Channel`` to use instead of creating one.
        options: extra channel options (``[(key, value), ...]``).
    """

    def __init__(
        self,
        target: str,
        deadline: float | None = 10.0,
        retries: int = 3,
        token: str | None = None,
        *,
        backoff: float = 0.05,
        max_backoff: float = 2.0,
        resource_exhausted_retries: int = 2,
        channel: grpc.Channel | None = None,
        options: Sequence[tuple[str, Any]] = (),
    ):
        if retries < 0 or resource_exhausted_retries < 0:
            raise ValueError("retries must be >= 0")
        self.target = target
        self.deadline = deadline
        self.retries = retries
        self.backoff = backoff
        self.max_backoff = max_backoff
        self.resource_exhausted_retries = resource_exhausted_retries
        self._metadata = (("authorization", f"Bearer {token}"),) if token else None
        self._owns_channel = channel is None
        if channel is None:
            channel = grpc.insecure_channel(
                target,
                options=[
                    ("grpc.enable_retries", 0),  # retries are ours (see the module doc)
                    ("grpc.max_receive_message_length", 16 << 20),
                    ("grpc.max_send_message_length", 16 << 20),
                    *options,
                ],
            )
        self.channel = channel
        self._policy = pb_grpc.PolicyServiceStub(channel)
        self._admin = pb_grpc.AdminServiceStub(channel)
        self._health = None
        self._rng = random.Random()

    # -- plumbing --
    def close(self) -> None:
        if self._owns_channel:
            self.channel.close()

    def __enter__(self) -> DiarClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _sleep_for(self, attempt: int, exhausted: bool) -> float:
        base = self.backoff * (4.0 if exhausted else 1.0)
        d = min(self.max_backoff, base * (2.0 ** attempt))
        return d * (0.5 + 0.5 * self._rng.random())

    def _call(self, method: str, fn, request, timeout=None, metadata=None):
        """Calls ``fn(request)`` with the deadline, metadata and retry policy."""
        timeout = self.deadline if timeout is None else timeout
        md = metadata if metadata is not None else self._metadata
        attempt = exhausted = 0
        while True:
            try:
                return fn(request, timeout=timeout, metadata=md)
            except grpc.RpcError as e:
                code = e.code()
                if code == grpc.StatusCode.UNAVAILABLE and attempt < self.retries:
                    delay = self._sleep_for(attempt, False)
                elif (code == grpc.StatusCode.RESOURCE_EXHAUSTED and attempt < self.retries
                      and exhausted < self.resource_exhausted_retries):
                    delay = self._sleep_for(attempt, True)
                    exhausted += 1
                else:
                    raise error_from_rpc(e, method) from None
                attempt += 1
                time.sleep(delay)

    # -- health --
    def health(self, service: str = "", timeout: float | None = None) -> str:
        """The ``grpc.health.v1`` status of ``service`` (``""``: the whole server), e.g.
        ``"SERVING"``. No retries."""
        if self._health is None:
            self._health = self.channel.unary_unary(
                "/grpc.health.v1.Health/Check", request_serializer=_health_request,
                response_deserializer=_health_status)
        try:
            return self._health(service, timeout=timeout if timeout is not None else self.deadline,
                                metadata=self._metadata)
        except grpc.RpcError as e:
            raise error_from_rpc(e, "Health/Check") from None

    def wait_for_serving(self, timeout: float = 30.0, service: str = "", poll: float = 0.05) -> None:
        """Blocks until health reports SERVING; raises :class:`Unavailable` after ``timeout``."""
        end = time.monotonic() + timeout
        last = "no answer"
        while True:
            try:
                last = self.health(service, timeout=max(0.05, min(2.0, end - time.monotonic())))
                if last == "SERVING":
                    return
            except DiarError as e:
                last = str(e)
            if time.monotonic() >= end:
                raise Unavailable(f"{self.target} not SERVING after {timeout:.1f} s (last: {last})",
                                  method="Health/Check")
            time.sleep(poll)

    # -- models --
    def list_models(self, timeout=None) -> pb.ListModelsResponse:
        return self._call("ListModels", self._policy.ListModels, pb.ListModelsRequest(), timeout)

    def get_model(self, name: str = "", timeout=None) -> pb.ModelInfo:
        return self._call("GetModel", self._policy.GetModel, pb.GetModelRequest(name=name), timeout)

    def reload_models(self, timeout=None, token: str | None = None) -> pb.ReloadModelsResponse:
        """AdminService.ReloadModels. ``token`` overrides the client's (admin token)."""
        md = (("authorization", f"Bearer {token}"),) if token else None
        return self._call("ReloadModels", self._admin.ReloadModels, pb.ReloadModelsRequest(), timeout, md)

    # -- episodes --
    def start_episode(self, model: str = "", seed: int | None = None, options=None,
                      timeout=None) -> pb.StartEpisodeResponse:
        req = pb.StartEpisodeRequest(model=model, options=make_options(options))
        if seed is not None:
            req.seed = int(seed)
        return self._call("StartEpisode", self._policy.StartEpisode, req, timeout)

    def act(self, episode_id: str, observation, step: int | None = None, timeout=None) -> pb.ActResponse:
        req = pb.ActRequest(episode_id=episode_id, observation=_obs(observation))
        if step is not None:
            req.step = int(step)
        return self._call("Act", self._policy.Act, req, timeout)

    def act_batch(self, episode_ids: Sequence[str], observations, steps: Sequence[int] | None = None,
                  timeout=None) -> list[pb.ActResponse]:
        """One step for each episode (ActBatch, all or nothing); responses in request order."""
        obs = np.asarray(observations, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[0] != len(episode_ids):
            raise ValueError(f"observations must be ({len(episode_ids)}, obs_dim), got {obs.shape}")
        reqs = []
        for i, eid in enumerate(episode_ids):
            r = pb.ActRequest(episode_id=eid, observation=obs[i].tolist())
            if steps is not None:
                r.step = int(steps[i])
            reqs.append(r)
        resp = self._call("ActBatch", self._policy.ActBatch, pb.ActBatchRequest(requests=reqs), timeout)
        if len(resp.responses) != len(reqs):
            raise DiarError(f"ActBatch answered {len(resp.responses)} of {len(reqs)} requests", method="ActBatch")
        return list(resp.responses)

    def stream_episode(self, requests: Iterable[pb.EpisodeRequest], timeout=None):
        """The raw StreamEpisode call: returns the response iterator (also the call object).
        Most users want ``session(mode="stream")``. ``timeout`` bounds the whole stream
        (default: none)."""
        return self._policy.StreamEpisode(iter(requests), timeout=timeout, metadata=self._metadata)

    def get_episode(self, episode_id: str, timeout=None) -> pb.EpisodeSummary:
        return self._call("GetEpisode", self._policy.GetEpisode, pb.GetEpisodeRequest(episode_id=episode_id), timeout)

    def end_episode(self, episode_id: str, timeout=None) -> pb.EpisodeSummary:
        return self._call("EndEpisode", self._policy.EndEpisode, pb.EndEpisodeRequest(episode_id=episode_id), timeout)

    def plan(self, observation, model: str = "", num_samples: int | None = None, top_k: int | None = None,
             seed: int | None = None, options=None, timeout=None) -> pb.PlanResponse:
        req = pb.PlanRequest(model=model, observation=_obs(observation), options=make_options(options))
        if num_samples is not None:
            req.num_samples = int(num_samples)
        if top_k is not None:
            req.top_k = int(top_k)
        if seed is not None:
            req.seed = int(seed)
        return self._call("Plan", self._policy.Plan, req, timeout)

    # -- sessions --
    def session(self, model: str = "", seed=None, options=None, mode: str = "unary", n: int = 1,
                timeout=None) -> PolicySession:
        """A :class:`PolicySession` (not started yet; use it as a context manager)."""
        return PolicySession(self, model=model, seed=seed, options=options, mode=mode, n=n, timeout=timeout)


_DEFAULT = object()


# ---- sessions ----------------------------------------------------------------------------------


class _StreamCall:
    """One StreamEpisode call driven in lockstep: each observation waits for its answer.

    A reader thread moves responses into a queue, so each step can have its own deadline (a
    late answer cancels the stream and raises :class:`DeadlineExceeded`)."""

    _END = object()

    def __init__(self, client: DiarClient, stream_timeout: float | None):
        self._client = client
        self._out: queue.SimpleQueue = queue.SimpleQueue()
        self._in: queue.SimpleQueue = queue.SimpleQueue()
        self._closed = False
        self._call = client.stream_episode(self._requests(), timeout=stream_timeout)
        self._reader = threading.Thread(target=self._read, name="diar-stream-reader", daemon=True)
        self._reader.start()

    def _requests(self):
        while True:
            m = self._out.get()
            if m is None:
                return
            yield m

    def _read(self):
        try:
            for r in self._call:
                self._in.put(r)
            self._in.put(self._END)
        except grpc.RpcError as e:
            self._in.put(e)
        except Exception as e:  # pragma: no cover - defensive
            self._in.put(e)

    def send(self, msg: pb.EpisodeRequest, timeout: float | None) -> pb.ActResponse:
        if self._closed:
            raise DiarError("the stream is closed", method="StreamEpisode")
        self._out.put(msg)
        try:
            r = self._in.get(timeout=timeout)
        except queue.Empty:
            self._call.cancel()
            self._closed = True
            raise DeadlineExceeded(f"no answer within {timeout:.3f} s (stream cancelled)",
                                   method="StreamEpisode") from None
        if isinstance(r, grpc.RpcError):
            self._closed = True
            raise error_from_rpc(r, "StreamEpisode") from None
        if r is self._END:
            self._closed = True
            raise DiarError("the server closed the stream", method="StreamEpisode")
        if isinstance(r, Exception):
            self._closed = True
            raise r
        return r

    def close(self, timeout: float = 5.0) -> None:
        """Half-closes (the server ends the episode) and waits for the server to finish."""
        if not self._closed:
            self._closed = True
            self._out.put(None)
            try:
                r = self._in.get(timeout=timeout)
            except queue.Empty:
                self._call.cancel()
                return
            if isinstance(r, grpc.RpcError) and r.code() not in (grpc.StatusCode.OK, grpc.StatusCode.CANCELLED):
                raise error_from_rpc(r, "StreamEpisode")

    def cancel(self) -> None:
        self._closed = True
        self._out.put(None)
        self._call.cancel()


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
        self._stream: _StreamCall | None = None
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
            self._stream = _StreamCall(self.client, stream_timeout=None)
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
            msg = pb.EpisodeRequest(observation=_obs(observation), step=self.steps[0])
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
