"""Smoke test of the real ``diar-server`` binary through grpcio.

Needs ``DIAR_SERVER_BIN`` (the path of a built ``diar-server``, e.g.
``DIAR_SERVER_BIN=target/release/diar-server``); skipped without it, failed without it under
``DIAR_REQUIRE_SERVER=1`` (see ``client_harness.missing``). The stubs are generated at
test time with grpcio-tools from the repository's ``proto/`` into a temporary directory, so the
test checks the proto as it is, not a committed copy. The server runs on free loopback ports
over a copy of the tiny fixture bundle ``tests/fixtures/bundles/tiny``.
"""

from __future__ import annotations

import importlib
import os
import shutil
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import client_harness
import pytest
from client_harness import FIXTURE, REPO, free_port, missing

grpc = client_harness.need_module("grpc", "grpcio is not installed (pip install -e 'client/python[test]')")
grpc_tools = client_harness.need_module("grpc_tools", "grpcio-tools is not installed")

PROTO = REPO / "proto"
OBS = [0.1, -0.2, 0.3, 0.05]


def _stubs(out: Path):
    """Generates and imports the diar.v1 stubs."""
    from grpc_tools import protoc

    include = Path(grpc_tools.__file__).parent / "_proto"
    out.mkdir(parents=True, exist_ok=True)
    args = ["protoc", f"-I{PROTO}", f"-I{include}", f"--python_out={out}", f"--grpc_python_out={out}",
            str(PROTO / "diar" / "v1" / "policy.proto")]
    assert protoc.main(args) == 0, "grpcio-tools failed on proto/diar/v1/policy.proto"
    sys.path.insert(0, str(out))
    try:
        return importlib.import_module("diar.v1.policy_pb2"), importlib.import_module("diar.v1.policy_pb2_grpc")
    finally:
        sys.path.remove(str(out))


def _health(channel, service: str = "", timeout: float = 2.0) -> int:
    """grpc.health.v1.Health/Check without extra stubs: returns the ServingStatus number."""
    check = channel.unary_unary("/grpc.health.v1.Health/Check",
                                request_serializer=lambda s: (b"\x0a" + bytes([len(s)]) + s.encode()) if s else b"",
                                response_deserializer=lambda b: b)
    reply = check(service, timeout=timeout)
    # HealthCheckResponse{status = 1: enum}: b"" means 0 (UNKNOWN), else b"\x08" + varint.
    return reply[1] if len(reply) >= 2 and reply[0] == 0x08 else 0


SERVING, NOT_SERVING = 1, 2


@pytest.fixture()
def server(tmp_path):
    binary = os.environ.get("DIAR_SERVER_BIN")
    if not binary:
        missing("DIAR_SERVER_BIN is not set (build with `cargo build --release -p diar-server` "
                "and set DIAR_SERVER_BIN=target/release/diar-server)")
    if not Path(binary).is_file():
        missing(f"DIAR_SERVER_BIN={binary} does not exist")
    if not (FIXTURE / "manifest.json").is_file():
        missing(f"fixture bundle {FIXTURE} is missing")
    models = tmp_path / "models"
    shutil.copytree(FIXTURE, models / "tiny")
    port, metrics_port = free_port(), free_port()
    log = (tmp_path / "server.log").open("w+")
    env = dict(os.environ, RAYON_NUM_THREADS="1")
    for k in [k for k in env if k.startswith("DIAR_") and k != "DIAR_SERVER_BIN"]:
        del env[k]
    proc = subprocess.Popen(
        [binary, "--addr", f"127.0.0.1:{port}", "--metrics-addr", f"127.0.0.1:{metrics_port}",
         "--models", str(models), "--episode-ttl", "1m", "--log", "info"],
        stdout=log, stderr=subprocess.STDOUT, env=env)
    try:
        yield {"proc": proc, "addr": f"127.0.0.1:{port}", "metrics": f"http://127.0.0.1:{metrics_port}",
               "log": log, "models": models}
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        log.close()


def _wait_serving(channel, proc, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, "diar-server exited during startup"
        try:
            if _health(channel) == SERVING:
                return
        except grpc.RpcError:
            pass
        time.sleep(0.05)
    raise AssertionError("diar-server never reported SERVING")


def _log_text(server) -> str:
    server["log"].flush()
    return Path(server["log"].name).read_text()


def test_grpc_smoke(server, tmp_path):
    pb, pb_grpc = _stubs(tmp_path / "stubs")
    proc = server["proc"]
    with grpc.insecure_channel(server["addr"]) as channel:
        _wait_serving(channel, proc)
        assert _health(channel, "diar.v1.PolicyService") == SERVING
        stub = pb_grpc.PolicyServiceStub(channel)

        models = stub.ListModels(pb.ListModelsRequest(), timeout=5)
        assert models.default_model == "tiny"
        info = models.models[0]
        assert (info.obs_dim, info.act_dim, info.random_weights) == (4, 2, True)

        # One short episode.
        started = stub.StartEpisode(pb.StartEpisodeRequest(seed=1, options=pb.EpisodeOptions(mode="diar")), timeout=5)
        assert started.model.name == "tiny" and started.options.num_samples == 16
        eid = started.episode_id
        for step in range(5):
            r = stub.Act(pb.ActRequest(episode_id=eid, observation=OBS, step=step), timeout=5)
            assert r.step == step and len(r.action) == 2
            assert all(-1.0 <= a <= 1.0 for a in r.action)
            if step == 0:
                assert r.replanned and r.replan_reason == pb.REPLAN_REASON_START
            assert r.HasField("v_current")
        replay = stub.Act(pb.ActRequest(episode_id=eid, observation=OBS, step=4), timeout=5)
        assert replay.replayed and replay.step == 4

        with pytest.raises(grpc.RpcError) as bad:
            stub.Act(pb.ActRequest(episode_id=eid, observation=[0.0, 0.0]), timeout=5)
        assert bad.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert bad.value.details().startswith("observation: has 2 values")

        summary = stub.EndEpisode(pb.EndEpisodeRequest(episode_id=eid), timeout=5)
        assert summary.steps == 5 and summary.replans_by_reason.start == 1
        with pytest.raises(grpc.RpcError) as gone:
            stub.Act(pb.ActRequest(episode_id=eid, observation=OBS), timeout=5)
        assert gone.value.code() == grpc.StatusCode.NOT_FOUND

        # A streamed episode: start + 3 observations, half-close.
        def requests():
            yield pb.EpisodeRequest(start=pb.StartEpisodeRequest(seed=2), observation=OBS)
            for i in range(1, 3):
                yield pb.EpisodeRequest(observation=[0.1 * i, 0.0, 0.0, 0.0])
        answers = list(stub.StreamEpisode(requests(), timeout=10))
        assert [a.step for a in answers] == [0, 1, 2]
        assert len({a.episode_id for a in answers}) == 1

        # Stateless plan.
        plan = stub.Plan(pb.PlanRequest(observation=OBS, num_samples=8, top_k=3, seed=0), timeout=5)
        assert len(plan.candidates) == 3 and len(plan.first_action) == 2

        # SIGHUP reloads (the bundle is unchanged) and the server keeps serving.
        proc.send_signal(signal.SIGHUP)
        deadline = time.monotonic() + 10
        while "SIGHUP" not in _log_text(server):
            assert time.monotonic() < deadline, "no SIGHUP reload in the log"
            time.sleep(0.05)
        assert _health(channel) == SERVING
        assert stub.ListModels(pb.ListModelsRequest(), timeout=5).models[0].name == "tiny"

    with urllib.request.urlopen(server["metrics"] + "/metrics", timeout=5) as resp:
        text = resp.read().decode()
    for name in ["diar_act_duration_seconds", "diar_requests_total", "diar_episodes_started_total",
                 "diar_model_info"]:
        assert name in text, name

    # SIGTERM drains and exits cleanly.
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=20) == 0
    log = _log_text(server)
    assert "RANDOM WEIGHTS" in log, "the random-weights warning is missing"
    assert "stopped" in log
