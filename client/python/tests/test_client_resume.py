"""Resumable episodes against real diar-server processes: failover after SIGKILL in every
session mode (bit-for-bit against an uninterrupted twin), the ResumeEpisode error codes and the
token of non-resumable episodes.

Servers A, B and C share one model directory (the tiny test bundle) and one resume key file;
B reads the key from ``$DIAR_RESUME_KEY_FILE``, the others from ``--resume-key-file``. The
twin runs on C, the failing-over session starts on A (killed after a few steps) with B as its
fallback.
"""

from __future__ import annotations

import os
import shutil
import time

import client_harness
import numpy as np
import pytest

client_harness.need_module("grpc", "grpcio is not installed (pip install 'diar-sim[client]')")
from diar_sim import client as dc  # noqa: E402
from diar_sim.agent import DiarAgent  # noqa: E402
from diar_sim.stream import StreamCall  # noqa: E402

OPTS = {"mode": "diar", "num_samples": 32}  # revaluation: the plan state must survive the move
KILL_AT, STEPS = 7, 45  # the failover is mid-plan (horizon 30); the run crosses a horizon


def _key(path) -> str:
    path.write_bytes(os.urandom(64))
    return str(path)


@pytest.fixture(scope="module")
def models():
    d = client_harness.models_dir()
    yield d
    shutil.rmtree(d, ignore_errors=True)


@pytest.fixture(scope="module")
def key_file(tmp_path_factory):
    return _key(tmp_path_factory.mktemp("resume-key") / "key")


@pytest.fixture(scope="module")
def twin_server(models, key_file):
    srv = client_harness.start_server("--resume-key-file", key_file, models=models)
    yield srv
    srv.stop()


@pytest.fixture()
def pair(models, key_file):
    """Servers A (to be killed) and B (the fallback; its key from the environment)."""
    a = client_harness.start_server("--resume-key-file", key_file, models=models)
    b = client_harness.start_server(models=models, env={"DIAR_RESUME_KEY_FILE": key_file})
    yield a, b
    a.stop()
    b.stop()


def _client(srv, **kw) -> dc.DiarClient:
    return dc.DiarClient(srv.addr, deadline=10.0, **kw)


def _observations(client, n, seed=0):
    obs_dim = client.get_model("").obs_dim
    return np.random.default_rng(seed).uniform(-1, 1, size=(n, obs_dim)).astype(np.float32)


def _decision(r) -> tuple:
    """What a step decided, bit for bit (not its timings)."""
    return (np.asarray(r.action, dtype=np.float32).tobytes(), r.replanned, r.replan_reason, r.plan_step,
            r.resamples, np.float32(r.q_best).tobytes(), np.float32(r.q_spread).tobytes(),
            r.HasField("v_current") and np.float32(r.v_current).tobytes(),
            r.HasField("v_future") and np.float32(r.v_future).tobytes())


def _run(session, obs) -> list:
    """Steps ``session`` over ``obs``: one ActResponse (batch: a list of them) per step."""
    return [session.act(o) for o in obs]


@pytest.mark.parametrize("mode", ["unary", "stream", "batch"])
def test_failover_after_sigkill_continues_bit_for_bit(mode, pair, twin_server):
    a, b = pair
    n = 3 if mode == "batch" else 1
    seed = [21, 22, 23] if mode == "batch" else 21
    with _client(twin_server) as c:
        obs = _observations(c, STEPS * n, seed=5).reshape(STEPS, n, -1)
        if mode != "batch":
            obs = obs[:, 0]
        with c.session(seed=seed, options=OPTS, mode=mode, n=n, resumable=True) as twin:
            expected = _run(twin, obs)
    with _client(a, retries=1) as ca, _client(b) as cb:
        with ca.session(seed=seed, options=OPTS, mode=mode, n=n, resumable=True, fallbacks=[cb]) as s:
            before = _run(s, obs[:KILL_AT])
            ids = list(s.episode_ids)
            assert all(s.resume_tokens) and s.target == a.addr and s.failovers == 0
            a.proc.kill()
            a.proc.wait(timeout=10)
            after = _run(s, obs[KILL_AT:])
            assert s.failovers == 1 and s.target == b.addr and s.client is cb
            assert s.episode_ids == ids
            mid = s.get_summary()
        got = before + after
        if mode != "batch":
            got, expected, mid = [[r] for r in got], [[r] for r in expected], [mid]
        for t, (rs, ts) in enumerate(zip(got, expected)):
            assert [r.step for r in rs] == [t] * n
            assert [r.episode_id for r in rs] == ids and all(r.resume_token for r in rs)
            assert [_decision(r) for r in rs] == [_decision(x) for x in ts], f"step {t} differs from the twin"
        assert [m.steps for m in mid] == [STEPS] * n
        summaries = s.summary if mode == "batch" else [s.summary]
        assert [x.episode_id for x in summaries] == ids and [x.steps for x in summaries] == [STEPS] * n
        if mode != "stream":  # the stream's half-close ended it; EndEpisode ended these on B
            with pytest.raises(dc.NotFound):
                cb.get_episode(ids[0])


def test_agent_fails_over_and_starts_the_next_episode_on_the_fallback(pair):
    a, b = pair
    with _client(a, retries=1) as ca:
        obs = _observations(ca, 12, seed=2)
        with DiarAgent(ca, options=OPTS, mode="stream", resumable=True, fallbacks=[b.addr]) as agent:
            agent.reset(seed=4)
            for o in obs[:5]:
                agent.act(o)
            a.proc.kill()
            a.proc.wait(timeout=10)
            for o in obs[5:]:
                agent.act(o)
            assert agent.failovers == 1 and agent.end().steps == 12
            agent.reset(seed=5)
            assert agent.session.target == b.addr and agent.act(obs[0]).shape == (2,)


def test_replay_after_a_resume_on_another_server(pair):
    a, b = pair
    with _client(a) as ca, _client(b) as cb:
        obs = _observations(ca, 3, seed=4)
        st = ca.start_episode(seed=6, options=OPTS, resumable=True)
        ca.act(st.episode_id, obs[0], step=0)
        r1 = ca.act(st.episode_id, obs[1], step=1)
        resumed = cb.resume_episode(r1.resume_token)
        assert resumed.episode_id == st.episode_id and resumed.seed == 6 and resumed.resume_token
        assert resumed.options == st.options and resumed.model.version == st.model.version
        again = cb.act(st.episode_id, obs[1], step=1)  # the token holds the last step's answer
        assert again.replayed and _decision(again) == _decision(r1)
        on_a, on_b = ca.act(st.episode_id, obs[2], step=2), cb.act(st.episode_id, obs[2], step=2)
        assert _decision(on_a) == _decision(on_b) and on_b.step == 2 and not on_b.replayed
        ca.end_episode(st.episode_id)
        cb.end_episode(st.episode_id)


def test_summaries_count_the_resumes(pair):
    """EpisodeSummary.resumes: one ResumeEpisode, and one stream resumed by its first message."""
    a, b = pair
    with _client(a) as ca, _client(b) as cb:
        obs = _observations(ca, 2)
        st = ca.start_episode(seed=1, resumable=True)
        token = ca.act(st.episode_id, obs[0], step=0).resume_token
        assert cb.resume_episode(token).episode_id == st.episode_id
        cb.act(st.episode_id, obs[1], step=1)
        unary = cb.end_episode(st.episode_id)
        with ca.session(seed=2, mode="stream", resumable=True) as s:
            s.act(obs[0])
        call = StreamCall(cb, stream_timeout=None)
        r = call.send(dc.pb.EpisodeRequest(resume_token=s.resume_token, observation=obs[1].tolist(), step=1), 10.0)
        assert r.step == 1 and r.episode_id == s.episode_id
        stream = cb.get_episode(s.episode_id)
        call.close()
        assert (unary.steps, stream.steps) == (2, 2)
        assert (unary.resumes, stream.resumes) == (1, 1)


def test_resume_episode_is_idempotent_and_refuses_a_stale_token(twin_server):
    with _client(twin_server) as c:
        obs = _observations(c, 3)
        st = c.start_episode(seed=1, options=OPTS, resumable=True)
        assert st.resume_token and st.resume_token_ttl_ms > 0
        r0 = c.act(st.episode_id, obs[0], step=0)
        again = c.resume_episode(r0.resume_token)  # live here in the token's state: unchanged
        assert again.episode_id == st.episode_id and again.seed == 1
        r1 = c.act(st.episode_id, obs[1], step=1)
        assert r1.step == 1 and not r1.replayed
        assert c.act(st.episode_id, obs[1], step=1).replayed  # the replay rule still holds
        with pytest.raises(dc.FailedPrecondition):  # the live episode moved past r0
            c.resume_episode(r0.resume_token)
        c.end_episode(st.episode_id)


def test_resume_errors(twin_server, tmp_path, models):
    other = client_harness.start_server("--resume-key-file", _key(tmp_path / "other"), models=models)
    try:
        with _client(twin_server) as c, _client(other) as co:
            obs = _observations(c, 1)
            st = c.start_episode(seed=3, resumable=True)
            token = c.act(st.episode_id, obs[0], step=0).resume_token
            for i in (len(token) // 2, len(token) - 1):
                bad = bytearray(token)
                bad[i] ^= 0x01
                with pytest.raises(dc.PermissionDenied):
                    c.resume_episode(bytes(bad))
            with pytest.raises(dc.PermissionDenied):  # sealed with another key
                co.resume_episode(token)
            for malformed in (b"", b"\x00\x01\x02"):
                with pytest.raises(dc.InvalidArgument):
                    c.resume_episode(malformed)
            foreign = co.start_episode(seed=3, resumable=True).resume_token
            with pytest.raises(dc.PermissionDenied):
                c.resume_episode(foreign)
            assert c.resume_episode(token).episode_id == st.episode_id  # live in the token's state
            c.end_episode(st.episode_id)
            with pytest.raises(dc.FailedPrecondition):  # an id this server ended is not resumed
                c.resume_episode(token)
    finally:
        other.stop()


def test_resumable_needs_a_resume_key():
    with _client(client_harness.shared_server()) as c:  # started without --resume-key-file
        with pytest.raises(dc.FailedPrecondition):
            c.start_episode(seed=1, resumable=True)
        with pytest.raises(dc.FailedPrecondition):
            with c.session(seed=1, mode="stream", resumable=True) as s:
                s.act([0.0] * c.get_model("").obs_dim)


def test_an_expired_token_is_failed_precondition(tmp_path, models):
    key = _key(tmp_path / "k")
    servers = [client_harness.start_server("--resume-key-file", key, "--resume-token-ttl", "1s", models=models)
               for _ in range(2)]
    try:
        with _client(servers[0]) as c, _client(servers[1]) as other:
            obs = _observations(c, 2)
            st = c.start_episode(seed=2, resumable=True)
            assert st.resume_token_ttl_ms == 1000
            old = c.act(st.episode_id, obs[0], step=0).resume_token
            time.sleep(2.0)
            fresh = c.act(st.episode_id, obs[1], step=1).resume_token
            with pytest.raises(dc.FailedPrecondition):
                other.resume_episode(old)
            assert other.resume_episode(fresh).episode_id == st.episode_id  # a fresh one is accepted
    finally:
        for srv in servers:
            srv.stop()


def test_non_resumable_episodes_carry_no_token_and_decide_the_same(twin_server):
    with _client(twin_server) as c:
        obs = _observations(c, 35, seed=9)
        with c.session(seed=8, options=OPTS) as plain:
            rs = [plain.act(o) for o in obs]
            assert not plain.started[0].resume_token and plain.resume_token == b""
        with c.session(seed=8, options=OPTS, resumable=True) as res:
            rr = [res.act(o) for o in obs]
    assert all(r.resume_token == b"" for r in rs) and all(r.resume_token for r in rr)
    assert [_decision(r) for r in rs] == [_decision(r) for r in rr]


def test_a_server_restarted_at_the_same_address_takes_the_episode_back(models, key_file, twin_server):
    """One address, a new process behind it (a restart, or another replica behind a load
    balancer): the session resumes there; the episode is unknown to the new process (NOT_FOUND)
    or the channel is still reconnecting (UNAVAILABLE), and either way it continues exactly."""
    with _client(twin_server) as c:
        obs = _observations(c, 20, seed=9)
        with c.session(seed=4, options=OPTS) as twin:
            expected = _run(twin, obs)
    a = client_harness.start_server("--resume-key-file", key_file, models=models)
    again = None
    try:
        with _client(a, retries=0) as ca, ca.session(seed=4, options=OPTS, resumable=True) as s:
            before = _run(s, obs[:6])
            a.proc.kill()
            a.proc.wait(timeout=10)
            again = client_harness.start_server("--resume-key-file", key_file, models=models, addr=a.addr)
            after = _run(s, obs[6:])
            assert s.failovers == 1 and s.target == a.addr
        assert [_decision(r) for r in before + after] == [_decision(r) for r in expected]
    finally:
        a.stop()
        if again is not None:
            again.stop()
