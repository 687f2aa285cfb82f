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
* **Resumable episodes.** ``start_episode(..., resumable=True)`` (a server with
  ``--resume-key-file``) returns a ``resume_token``, and so does every ActResponse of the
  episode; :meth:`DiarClient.resume_episode` continues the episode from its latest token on any
  server with the same bundle and key. ``session(resumable=True, fallbacks=[...])`` keeps the
  tokens and fails over to the next server when one becomes UNAVAILABLE (:mod:`.failover`).

Sessions (:meth:`DiarClient.session`, or :class:`PolicySession` directly) run one episode
(``mode="unary"``: StartEpisode, Act per step, EndEpisode; ``mode="stream"``: one
StreamEpisode call for the whole episode) or ``n`` episodes side by side (``mode="batch"``:
one ActBatch call per step for all of them).

The pieces live in their own modules (:mod:`.errors`, :mod:`.options`, :mod:`.session`,
:mod:`.stream`, :mod:`.health_wire`); everything public is importable from here.
"""

from __future__ import annotations

import random
import time
from collections.abc import Iterable, Sequence
from typing import Any

import grpc
import numpy as np

from .errors import (
    Aborted, AlreadyExists, Cancelled, DeadlineExceeded, DiarError, FailedPrecondition, Internal, InvalidArgument,
    NotFound, OutOfRange, PermissionDenied, ResourceExhausted, Unauthenticated, Unavailable, Unimplemented,
    error_from_rpc,
)
from .health_wire import HEALTH_STATUS, health_request, health_status  # noqa: F401 (HEALTH_STATUS re-exported)
from .options import REPLAN_REASONS, make_options, obs_list, reason_name
from .proto import policy_pb2 as pb
from .proto import policy_pb2_grpc as pb_grpc
from .session import PolicySession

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
        self._token = token
        self._metadata = (("authorization", f"Bearer {token}"),) if token else None
        self._owns_channel = channel is None
        self._options = tuple(options)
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
    def with_target(self, target: str) -> DiarClient:
        """A new client of ``target`` with this client's deadline, retries, backoff, token and
        channel options (its own channel: close it when done). Refused for a client built on a
        caller's ``channel`` (TLS, say): a plain channel to ``target`` would drop its security, so
        pass a :class:`DiarClient` of the fallback instead."""
        if not self._owns_channel:
            raise ValueError(f"cannot derive a client of {target!r} from one built on its own channel "
                             "(it may be TLS): pass a DiarClient for each fallback")
        return DiarClient(target, deadline=self.deadline, retries=self.retries, token=self._token,
                          backoff=self.backoff, max_backoff=self.max_backoff,
                          resource_exhausted_retries=self.resource_exhausted_retries, options=self._options)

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
                "/grpc.health.v1.Health/Check", request_serializer=health_request,
                response_deserializer=health_status)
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
                      timeout=None, resumable: bool = False) -> pb.StartEpisodeResponse:
        """StartEpisode. ``resumable=True`` asks for resume tokens (the response's and every
        ActResponse's ``resume_token``); FAILED_PRECONDITION on a server without a resume key."""
        req = pb.StartEpisodeRequest(model=model, options=make_options(options), resumable=bool(resumable))
        if seed is not None:
            req.seed = int(seed)
        return self._call("StartEpisode", self._policy.StartEpisode, req, timeout)

    def resume_episode(self, token: bytes, timeout=None) -> pb.StartEpisodeResponse:
        """ResumeEpisode: continues a resumable episode from its latest ``resume_token`` (on
        this or any server with the same bundle version and resume key); it keeps its id.
        Raises :class:`PermissionDenied` for an altered or foreign token,
        :class:`FailedPrecondition` for an expired one (or an unknown model version, or an
        episode live here that moved past the token)."""
        req = pb.ResumeEpisodeRequest(resume_token=bytes(token))
        return self._call("ResumeEpisode", self._policy.ResumeEpisode, req, timeout)

    def act(self, episode_id: str, observation, step: int | None = None, timeout=None) -> pb.ActResponse:
        req = pb.ActRequest(episode_id=episode_id, observation=obs_list(observation))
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
        req = pb.PlanRequest(model=model, observation=obs_list(observation), options=make_options(options))
        if num_samples is not None:
            req.num_samples = int(num_samples)
        if top_k is not None:
            req.top_k = int(top_k)
        if seed is not None:
            req.seed = int(seed)
        return self._call("Plan", self._policy.Plan, req, timeout)

    # -- sessions --
    def session(self, model: str = "", seed=None, options=None, mode: str = "unary", n: int = 1,
                timeout=None, *, resumable: bool = False,
                fallbacks: Sequence[DiarClient | str] = ()) -> PolicySession:
        """A :class:`PolicySession` (not started yet; use it as a context manager).
        ``resumable`` and ``fallbacks``: see :class:`PolicySession`."""
        return PolicySession(self, model=model, seed=seed, options=options, mode=mode, n=n, timeout=timeout,
                             resumable=resumable, fallbacks=fallbacks)
