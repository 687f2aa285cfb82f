"""Failover of resumable PolicySessions and agents against in-process fake servers (no binary).

A fake server decides ``action = [seed + step, sum(observation)]``; its resume token is
``key|episode_id|seed|next_step``, so an episode resumed on a server with the same key continues
exactly and one with another key refuses it (PERMISSION_DENIED). ``kill()`` makes every call
UNAVAILABLE, as a real client raises after its retries when the server is gone.
"""

from __future__ import annotations

import itertools
import threading

import client_harness
import numpy as np
import pytest

grpc = client_harness.need_module("grpc", "grpcio is not installed (pip install 'diar-sim[client]')")
from diar_sim import client as dc  # noqa: E402
from diar_sim.agent import DiarAgent, VectorDiarAgent  # noqa: E402
from diar_sim.failover import Targets  # noqa: E402

pb = dc.pb
_IDS = itertools.count(1)


class FakeRpcError(grpc.RpcError):
    def __init__(self, code, details):
        self._c, self._d = code, details

    def code(self):
        return self._c

    def details(self):
        return self._d


class FakeServer:
    """One server: live episodes ``{id: [seed, next_step]}``, a key, a call log."""

    def __init__(self, name: str, key: str = "k"):
        self.name, self.key, self.alive = name, key, True
        self.live: dict[str, list[int]] = {}
        self.calls: list[str] = []
        self.ended: list[str] = []

    def kill(self) -> None:
        self.alive = False
        self.live.clear()

    def check(self, method: str) -> None:
        self.calls.append(method)
        if not self.alive:
            raise dc.Unavailable(f"{self.name} is down", method=method)

    def token(self, eid: str) -> bytes:
        seed, step = self.live[eid]
        return f"{self.key}|{eid}|{seed}|{step}".encode()

    def start(self, seed, resumable: bool) -> pb.StartEpisodeResponse:
        eid = f"ep{next(_IDS)}"
        self.live[eid] = [int(seed or 0), 0]
        return pb.StartEpisodeResponse(episode_id=eid, seed=int(seed or 0),
                                       resume_token=self.token(eid) if resumable else b"")

    def resume(self, token: bytes) -> pb.StartEpisodeResponse:
        key, eid, seed, step = token.decode().split("|")
        if key != self.key:
            raise dc.PermissionDenied("resume_token: sealed with another key", method="ResumeEpisode")
        self.live[eid] = [int(seed), int(step)]
        return pb.StartEpisodeResponse(episode_id=eid, seed=int(seed), resume_token=token)

    def act(self, eid: str, obs, step, resumable: bool) -> pb.ActResponse:
        if eid not in self.live:
            raise dc.NotFound(f"episode {eid}", method="Act")
        seed, nxt = self.live[eid]
        assert step == nxt, (step, nxt)
        self.live[eid][1] += 1
        return pb.ActResponse(action=[seed + step, float(np.sum(obs))], step=step, episode_id=eid,
                              resume_token=self.token(eid) if resumable else b"")


class FakeStream:
    """The StreamEpisode call of a fake server."""

    def __init__(self, server: FakeServer, requests):
        self.server, self.requests, self.cancelled = server, requests, threading.Event()
        self.eid, self.resumable = "", False

    def __iter__(self):
        for m in self.requests:
            if self.cancelled.is_set():
                return
            if not self.server.alive:
                raise FakeRpcError(grpc.StatusCode.UNAVAILABLE, "Socket closed")
            self.server.calls.append("StreamEpisode")
            if m.resume_token:
                self.eid, self.resumable = self.server.resume(m.resume_token).episode_id, True
                self.server.calls.append("stream-resume")
            elif m.HasField("start"):
                self.resumable = m.start.resumable
                self.eid = self.server.start(m.start.seed, self.resumable).episode_id
            yield self.server.act(self.eid, list(m.observation), m.step, self.resumable)
        self.server.live.pop(self.eid, None)

    def cancel(self):
        self.cancelled.set()


class FakeClient:
    """The subset of DiarClient a PolicySession uses, over a FakeServer."""

    deadline = 5.0

    def __init__(self, server: FakeServer, cluster: dict[str, FakeServer] | None = None):
        self.server, self.target = server, server.name
        self.cluster = cluster or {}
        self.resumable: dict[str, bool] = {}

    def with_target(self, target: str) -> FakeClient:
        return FakeClient(self.cluster[target], self.cluster)

    def close(self):
        pass

    def start_episode(self, model="", seed=None, options=None, timeout=None, resumable=False):
        self.server.check("StartEpisode")
        r = self.server.start(seed, resumable)
        self.resumable[r.episode_id] = resumable
        return r

    def resume_episode(self, token, timeout=None):
        self.server.check("ResumeEpisode")
        r = self.server.resume(token)
        self.resumable[r.episode_id] = True
        return r

    def act(self, episode_id, observation, step=None, timeout=None):
        self.server.check("Act")
        return self.server.act(episode_id, observation, step, self.resumable.get(episode_id, False))

    def act_batch(self, episode_ids, observations, steps=None, timeout=None):
        self.server.check("ActBatch")
        return [self.server.act(e, o, s, self.resumable.get(e, False))
                for e, o, s in zip(episode_ids, observations, steps)]

    def stream_episode(self, requests, timeout=None):
        return FakeStream(self.server, requests)

    def get_episode(self, episode_id, timeout=None):
        self.server.check("GetEpisode")
        if episode_id not in self.server.live:
            raise dc.NotFound(episode_id, method="GetEpisode")
        return pb.EpisodeSummary(episode_id=episode_id, steps=self.server.live[episode_id][1])

    def end_episode(self, episode_id, timeout=None):
        self.server.check("EndEpisode")
        if episode_id not in self.server.live:
            raise dc.NotFound(episode_id, method="EndEpisode")
        self.server.ended.append(episode_id)
        return pb.EpisodeSummary(episode_id=episode_id, steps=self.server.live.pop(episode_id)[1])


def _cluster(*names, keys=None):
    servers = {n: FakeServer(n, (keys or {}).get(n, "k")) for n in names}
    return servers, {n: FakeClient(s, servers) for n, s in servers.items()}


def _expected(seed, step, obs):
    return [float(seed + step), float(np.float32(np.sum(np.asarray(obs, dtype=np.float32))))]


OBS = np.arange(40, dtype=np.float32).reshape(10, 4) / 10


@pytest.mark.parametrize("mode", ["unary", "stream"])
def test_session_fails_over_and_continues_the_steps(mode):
    servers, clients = _cluster("a", "b")
    s = dc.PolicySession(clients["a"], seed=7, mode=mode, resumable=True, fallbacks=[clients["b"]]).start()
    for t in range(4):
        assert list(s.act(OBS[t]).action) == pytest.approx(_expected(7, t, OBS[t]))
    eid = s.episode_id
    servers["a"].kill()
    for t in range(4, 10):
        r = s.act(OBS[t])
        assert r.step == t and r.episode_id == eid and list(r.action) == pytest.approx(_expected(7, t, OBS[t]))
    assert s.failovers == 1 and s.target == "b" and s.client is clients["b"]
    assert s.resume_token == f"k|{eid}|7|10".encode()
    resumes = "stream-resume" if mode == "stream" else "ResumeEpisode"
    assert servers["b"].calls.count(resumes) == 1
    summary = s.end()
    assert summary.steps == 10 and summary.episode_id == eid
    if mode == "unary":
        assert servers["b"].ended == [eid]


def test_batch_session_fails_over_every_slot():
    servers, clients = _cluster("a", "b")
    with dc.PolicySession(clients["a"], seed=[1, 2, 3], mode="batch", n=3, resumable=True,
                          fallbacks=["b"]) as s:
        s.act(OBS[:3])
        ids = list(s.episode_ids)
        servers["a"].kill()
        rs = s.act(OBS[3:6])
        assert [r.step for r in rs] == [1, 1, 1] and [r.episode_id for r in rs] == ids
        assert [r.action[0] for r in rs] == [2.0, 3.0, 4.0]
        assert s.failovers == 1 and s.target == "b" and servers["b"].calls.count("ResumeEpisode") == 3
        s.restart(1, seed=9)  # a fresh, resumable episode on the current target
        assert s.resume_tokens[1].startswith(b"k|") and s.steps == [2, 0, 2]
    assert sorted(servers["b"].ended) == sorted([ids[0], ids[2], ids[1], s.episode_ids[1]])


def test_round_robin_skips_a_target_that_refuses_the_token():
    servers, clients = _cluster("a", "b", "c", keys={"b": "other"})
    s = dc.PolicySession(clients["a"], seed=0, resumable=True, fallbacks=["b", "c"]).start()
    s.act(OBS[0])
    servers["a"].kill()
    assert s.act(OBS[1]).step == 1 and s.target == "c" and s.failovers == 1
    servers["c"].kill()  # next round: a (down), b (refuses), c (down): the original error
    with pytest.raises(dc.Unavailable) as ei:
        s.act(OBS[2])
    assert ei.value.method == "Act" and "c is down" in str(ei.value)
    assert [type(e) for e in ei.value.failover_errors] == [dc.Unavailable, dc.PermissionDenied, dc.Unavailable]
    assert servers["a"].calls.count("ResumeEpisode") == 1 and servers["b"].calls.count("ResumeEpisode") == 2
    assert s.steps == [2]  # the step was not decided


def test_a_single_target_is_resumed_again_after_a_restart():
    servers, clients = _cluster("a")
    s = dc.PolicySession(clients["a"], seed=5, resumable=True).start()
    s.act(OBS[0])
    servers["a"].live.clear()  # restarted: the episode is gone, the token still works
    original = servers["a"].act

    def flaky(*args, _done=[]):
        if not _done:
            _done.append(1)
            raise dc.Unavailable("restarting", method="Act")
        return original(*args)

    servers["a"].act = flaky
    assert s.act(OBS[1]).step == 1 and s.failovers == 1


def test_start_fails_over_and_non_resumable_sessions_do_not():
    servers, clients = _cluster("a", "b")
    servers["a"].kill()
    s = dc.PolicySession(clients["a"], seed=1, resumable=True, fallbacks=[clients["b"]]).start()
    assert s.target == "b" and s.failovers == 1 and s.resume_token
    plain = dc.PolicySession(clients["b"], seed=1).start()
    r = plain.act(OBS[0])
    assert r.resume_token == b"" and plain.resume_token == b""
    servers["b"].kill()
    with pytest.raises(dc.Unavailable):
        plain.act(OBS[1])
    assert servers["b"].calls.count("ResumeEpisode") == 0
    with pytest.raises(ValueError, match="resumable"):
        dc.PolicySession(clients["a"], fallbacks=["b"])


def test_targets_order():
    _, clients = _cluster("a", "b", "c")
    t = Targets(clients["a"], ["b", clients["c"]])
    assert t.names == ["a", "b", "c"] and t.after_current() == [1, 2, 0]
    t.index = 2
    assert t.after_current() == [0, 1, 2] and t.client(1).target == "b"


def test_agents_fail_over_and_start_the_next_episode_where_they_are():
    servers, clients = _cluster("a", "b")
    agent = DiarAgent(clients["a"], mode="stream", resumable=True, fallbacks=["b"])
    agent.reset(seed=3)
    agent.act(OBS[0])
    servers["a"].kill()
    assert agent.act(OBS[1])[0] == 4.0 and agent.failovers == 1
    assert agent.end().steps == 2
    agent.reset(seed=4)
    assert agent.session.target == "b" and agent.act(OBS[0])[0] == 4.0 and agent.failovers == 1
    agent.close()

    servers, clients = _cluster("a", "b")
    vec = VectorDiarAgent(clients["a"], 2, resumable=True, fallbacks=[clients["b"]])
    vec.reset(seeds=[0, 10])
    vec.act(OBS[:2])
    servers["a"].kill()
    assert vec.act(OBS[2:4])[:, 0].tolist() == [1.0, 11.0] and vec.failovers == 1
    vec.close()
    with pytest.raises(ValueError, match="resumable"):
        DiarAgent(clients["b"], fallbacks=["a"])


@pytest.mark.parametrize("mode", ["unary", "stream", "batch"])
def test_end_after_the_server_died_ends_on_the_next_target(mode):
    servers, clients = _cluster("a", "b")
    n = 2 if mode == "batch" else 1
    s = dc.PolicySession(clients["a"], seed=1, mode=mode, n=n, resumable=True, fallbacks=["b"]).start()
    s.act(OBS[:2] if mode == "batch" else OBS[0])
    s.act(OBS[2:4] if mode == "batch" else OBS[1])
    servers["a"].kill()
    summary = s.end()
    summaries = summary if mode == "batch" else [summary]
    assert [x.steps for x in summaries] == [2] * n and s.target == "b" and s.failovers == 1
    assert servers["b"].ended == s.episode_ids and not s.active
