"""Status-code mapping, retries and deadlines of diar_sim.client against a real diar-server."""

import time

import client_harness
import pytest

grpc = client_harness.need_module("grpc", "grpcio is not installed (pip install 'diar-sim[client]')")
from diar_sim import client as dc  # noqa: E402

OBS = [0.1, -0.2, 0.3, 0.05]


@pytest.fixture(scope="module")
def server():
    return client_harness.shared_server()


@pytest.fixture()
def client(server):
    with dc.DiarClient(server.addr, deadline=10.0, retries=2) as c:
        yield c


def test_error_classes_from_codes():
    class Fake(grpc.RpcError):
        def __init__(self, code, details):
            self._c, self._d = code, details

        def code(self):
            return self._c

        def details(self):
            return self._d

    e = dc.error_from_rpc(Fake(grpc.StatusCode.INVALID_ARGUMENT, "options.num_samples: must be 1..=4096"), "Act")
    assert isinstance(e, dc.InvalidArgument) and isinstance(e, ValueError)
    assert e.field == "options.num_samples" and e.method == "Act" and "must be" in str(e)
    assert dc.InvalidArgument("no field here").field is None
    for code, cls in [
        (grpc.StatusCode.NOT_FOUND, dc.NotFound), (grpc.StatusCode.RESOURCE_EXHAUSTED, dc.ResourceExhausted),
        (grpc.StatusCode.DEADLINE_EXCEEDED, dc.DeadlineExceeded), (grpc.StatusCode.UNAVAILABLE, dc.Unavailable),
        (grpc.StatusCode.UNAUTHENTICATED, dc.Unauthenticated), (grpc.StatusCode.FAILED_PRECONDITION, dc.FailedPrecondition),
        (grpc.StatusCode.UNKNOWN, dc.Internal), (grpc.StatusCode.INTERNAL, dc.Internal),
    ]:
        err = dc.error_from_rpc(Fake(code, "x"))
        assert type(err) is cls and err.code == code and isinstance(err, dc.DiarError)
    assert isinstance(dc.DeadlineExceeded("x"), TimeoutError)
    assert isinstance(dc.NotFound("x"), LookupError)


def test_make_options():
    o = dc.make_options({"mode": "ldcq", "num_samples": None}, sampler="ddim", sampler_steps=5)
    assert o.mode == "ldcq" and o.sampler == "ddim" and o.sampler_steps == 5
    assert not o.HasField("num_samples")
    with pytest.raises(ValueError, match="unknown episode option"):
        dc.make_options(num_sample=3)


def test_models_and_health(client):
    assert client.health() == "SERVING"
    lm = client.list_models()
    assert lm.default_model == "tiny" and [m.name for m in lm.models] == ["tiny"]
    m = client.get_model("")
    assert (m.obs_dim, m.act_dim) == (4, 2) and m.random_weights and m.defaults.HasField("mode")
    with pytest.raises(dc.NotFound):
        client.get_model("no-such-model")


def test_wrong_observation_length_is_invalid_argument_naming_the_field(client):
    ep = client.start_episode(seed=1)
    with pytest.raises(dc.InvalidArgument) as ei:
        client.act(ep.episode_id, [0.1, 0.2, 0.3])
    assert ei.value.field == "observation", ei.value.details
    assert "3" in ei.value.details and ei.value.method == "Act"
    with pytest.raises(dc.InvalidArgument) as ei:
        client.act(ep.episode_id, [0.0, float("nan"), 0.0, 0.0])
    assert ei.value.field == "observation[1]", ei.value.details
    client.end_episode(ep.episode_id)


def test_bad_options_are_invalid_argument(client):
    with pytest.raises(dc.InvalidArgument) as ei:
        client.start_episode(options={"num_samples": 0})
    assert ei.value.field is not None and "num_samples" in ei.value.field
    with pytest.raises(dc.InvalidArgument):
        client.start_episode(options={"mode": "nonsense"})


def test_unknown_and_ended_episodes_are_not_found(client):
    with pytest.raises(dc.NotFound):
        client.act("no-such-episode", OBS)
    with pytest.raises(dc.NotFound):
        client.get_episode("no-such-episode")
    ep = client.start_episode(seed=2)
    client.act(ep.episode_id, OBS, step=0)
    s = client.end_episode(ep.episode_id)
    assert s.steps == 1 and s.replans_by_reason.start == 1
    with pytest.raises(dc.NotFound):
        client.act(ep.episode_id, OBS)
    with pytest.raises(dc.NotFound):
        client.start_episode(model="no-such-model")


def test_step_index_replays_and_rejects_gaps(client):
    ep = client.start_episode(seed=3)
    r0 = client.act(ep.episode_id, OBS, step=0)
    again = client.act(ep.episode_id, OBS, step=0)
    assert again.replayed and list(again.action) == list(r0.action) and again.step == 0
    with pytest.raises(dc.FailedPrecondition):
        client.act(ep.episode_id, OBS, step=5)
    client.end_episode(ep.episode_id)


def test_unavailable_is_retried_with_backoff_then_raised():
    port = client_harness.free_port()  # nothing listens there
    c = dc.DiarClient(f"127.0.0.1:{port}", deadline=2.0, retries=3, backoff=0.05, max_backoff=0.2)
    t0 = time.monotonic()
    with pytest.raises(dc.Unavailable) as ei:
        c.list_models()
    elapsed = time.monotonic() - t0
    # three sleeps of 0.025-0.05, 0.05-0.1 and 0.1-0.2 s
    assert 0.17 <= elapsed < 5.0, elapsed
    assert ei.value.method == "ListModels" and isinstance(ei.value, ConnectionError)
    with pytest.raises(dc.Unavailable):
        c.wait_for_serving(timeout=0.3)
    c.close()


def test_resource_exhausted_retries_are_capped(monkeypatch):
    c = dc.DiarClient("127.0.0.1:1", retries=10, resource_exhausted_retries=2, backoff=0.001)
    calls = []

    class Busy(grpc.RpcError):
        def code(self):
            return grpc.StatusCode.RESOURCE_EXHAUSTED

        def details(self):
            return "too many episodes"

    def fn(req, timeout=None, metadata=None):
        calls.append(timeout)
        raise Busy()

    with pytest.raises(dc.ResourceExhausted):
        c._call("StartEpisode", fn, None, timeout=1.5)
    assert calls == [1.5, 1.5, 1.5]  # the first try and 2 retries, each with the deadline
    c.close()


def test_deadline_exceeded(client):
    heavy = {"num_samples": 4096, "sampler": "ddpm", "extra_steps": 50, "mode": "no_revaluation"}
    ep = client.start_episode(seed=4, options=heavy)
    with pytest.raises(dc.DeadlineExceeded) as ei:
        client.act(ep.episode_id, OBS, step=0, timeout=0.005)
    assert isinstance(ei.value, TimeoutError)
    try:
        client.end_episode(ep.episode_id)
    except dc.NotFound:
        pass


def test_bearer_token():
    srv = client_harness.start_server("--auth-token", "s3cret")
    try:
        with dc.DiarClient(srv.addr, retries=0) as anon:
            assert anon.health() == "SERVING"  # health stays open
            with pytest.raises(dc.Unauthenticated):
                anon.list_models()
        with dc.DiarClient(srv.addr, retries=0, token="wrong") as bad:
            with pytest.raises(dc.Unauthenticated):
                bad.start_episode()
        with dc.DiarClient(srv.addr, retries=0, token="s3cret") as ok:
            assert ok.list_models().default_model == "tiny"
            rel = ok.reload_models()
            assert [r.name for r in rel.results] == ["tiny"]
    finally:
        srv.stop()
