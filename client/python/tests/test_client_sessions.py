"""PolicySession (unary, stream, batch) and the gymnasium agents against a real diar-server."""

import numpy as np
import client_harness
import pytest

client_harness.need_module("grpc", "grpcio is not installed (pip install 'diar-sim[client]')")
from diar_sim import client as dc  # noqa: E402
from diar_sim.agent import DiarAgent, VectorDiarAgent  # noqa: E402
from diar_sim.envs import make_eval_env  # noqa: E402

OPTS = {"mode": "no_revaluation"}  # re-plans exactly every H steps


@pytest.fixture(scope="module")
def client():
    with dc.DiarClient(client_harness.shared_server().addr, deadline=10.0) as c:
        yield c


def _observations(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, size=(n, 4)).astype(np.float32)


def test_unary_session(client):
    obs = _observations(35)
    with client.session(seed=11, options=OPTS) as s:
        assert s.episode_id and s.started[0].seed == 11 and s.started[0].options.mode == "no_revaluation"
        horizon = s.started[0].model.horizon
        rs = [s.act(o) for o in obs]
        mid = s.get_summary()
        assert mid.steps == 35
    assert [r.step for r in rs] == list(range(35))
    assert rs[0].replan_reason == dc.pb.REPLAN_REASON_START
    assert [dc.reason_name(r.replan_reason) for r in rs if r.replanned] == ["start", "horizon"]
    assert rs[horizon].replan_reason == dc.pb.REPLAN_REASON_HORIZON
    assert all(len(r.action) == 2 and all(-1 <= a <= 1 for a in r.action) for r in rs)
    assert s.summary.steps == 35 and s.summary.replans == 2
    with pytest.raises(dc.NotFound):
        client.get_episode(s.episode_id)


def test_stream_session_matches_unary(client):
    obs = _observations(40, seed=1)
    with client.session(seed=5, options={"mode": "diar"}) as u:
        unary = [list(u.act(o).action) for o in obs]
    with client.session(seed=5, options={"mode": "diar"}, mode="stream") as s:
        assert s.episode_id is None  # known after the first step
        rs = [s.act(o) for o in obs]
        eid = s.episode_id
        assert eid and all(r.episode_id == eid for r in rs)
    assert [list(r.action) for r in rs] == unary  # same seed, same observations, same actions
    assert s.summary.steps == 40 and s.summary.episode_id == eid
    with pytest.raises(dc.NotFound):  # the half-close ended the episode
        client.get_episode(eid)


def test_stream_session_errors_close_the_stream(client):
    with pytest.raises(dc.InvalidArgument) as ei:
        with client.session(mode="stream") as s:
            s.act([0.0, 0.0, 0.0, 0.0])
            s.act([0.0, 0.0])
    assert ei.value.field == "observation" and ei.value.method == "StreamEpisode"
    with pytest.raises(dc.NotFound):
        with client.session(model="no-such-model", mode="stream") as s:
            s.act([0.0] * 4)


def test_batch_session(client):
    n = 3
    obs = _observations(n)
    with client.session(seed=[1, 2, 3], options=OPTS, mode="batch", n=n) as s:
        assert len(set(s.episode_ids)) == n
        for t in range(32):
            rs = s.act(obs + 0.01 * t)
            assert [r.episode_id for r in rs] == s.episode_ids and all(r.step == t for r in rs)
        first = s.episode_ids[1]
        s.restart(1, seed=9)
        assert s.episode_ids[1] != first and s.steps == [32, 0, 32]
        rs = s.act(obs)
        assert rs[1].replan_reason == dc.pb.REPLAN_REASON_START and rs[0].step == 32
        with pytest.raises(ValueError):
            s.act(obs[:2])
    assert [x.steps for x in s.summary] == [33, 1, 33]
    with pytest.raises(dc.NotFound):
        client.get_episode(first)


def test_batch_is_all_or_nothing(client):
    with client.session(mode="batch", n=2) as s:
        bad = np.zeros((2, 4), dtype=np.float32)
        bad[1, 2] = np.inf
        with pytest.raises(dc.InvalidArgument):
            s.act(bad)
        assert s.steps == [0, 0]  # nothing was decided
        assert [r.step for r in s.act(np.zeros((2, 4)))] == [0, 0]


def test_agent_over_the_eval_env(client):
    env = make_eval_env("umaze", seed=0)
    for mode in ("unary", "stream"):
        with DiarAgent(client, options=OPTS, mode=mode) as agent:
            for episode in range(2):
                obs, _ = env.reset(seed=episode)
                agent.reset(seed=episode)
                for _ in range(40):
                    action = agent.act(obs)
                    assert action.shape == (2,) and action.dtype == np.float32
                    obs, _, terminated, truncated, _ = env.step(action)
                assert len(agent.latencies) == 40 and agent.reasons[0] == dc.pb.REPLAN_REASON_START
                eid = agent.episode_id
                summary = agent.end()
                assert summary.steps == 40 and summary.episode_id == eid


def test_vector_agent(client):
    envs = [make_eval_env("umaze", seed=0) for _ in range(3)]
    with VectorDiarAgent(client, 3, options=OPTS) as agent:
        obs = np.stack([e.reset(seed=i)[0] for i, e in enumerate(envs)])
        agent.reset(seeds=[10, 11, 12])
        for t in range(31):
            actions = agent.act(obs)
            assert actions.shape == (3, 2)
            obs = np.stack([e.step(a)[0] for e, a in zip(envs, actions)])
        assert len(agent.latencies) == 31 and agent.reasons[30].tolist() == [2, 2, 2]
        agent.reset(seeds=[20], indices=[2])
        agent.act(obs)
        assert agent.reasons[-1].tolist() == [0, 0, 1]
        agent.reset(seeds=[1, 2])  # a new, smaller set of episodes
        assert agent.n == 2 and agent.act(obs[:2]).shape == (2, 2)
        ids = agent.episode_ids
    assert [s.steps for s in agent.summaries] == [1, 1]
    with pytest.raises(dc.NotFound):
        client.get_episode(ids[0])
