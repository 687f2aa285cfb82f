"""The committed gRPC stubs (src/diar_sim/proto/) match what scripts/gen_stubs.sh generates
from proto/diar/v1/policy.proto now."""

import filecmp
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("grpc_tools", reason="grpcio-tools is not installed (pip install 'diar-sim[client]')")

PKG = Path(__file__).resolve().parents[1]
SCRIPT = PKG / "scripts" / "gen_stubs.sh"
COMMITTED = PKG / "src" / "diar_sim" / "proto"
FILES = ["__init__.py", "policy_pb2.py", "policy_pb2.pyi", "policy_pb2_grpc.py"]


def test_committed_stubs_are_current(tmp_path):
    out = tmp_path / "proto"
    subprocess.run(["bash", str(SCRIPT), str(out)], check=True, timeout=120,
                   env={**os.environ, "PYTHON": sys.executable})
    stale = [f for f in FILES if not filecmp.cmp(out / f, COMMITTED / f, shallow=False)]
    assert sorted(p.name for p in out.iterdir()) == sorted(FILES)
    assert not stale, (f"stale generated stubs {stale}: run client/python/scripts/gen_stubs.sh "
                       "(proto/diar/v1/policy.proto or grpcio-tools changed)")


def test_stubs_import_inside_the_package():
    from diar_sim.proto import policy_pb2, policy_pb2_grpc

    assert policy_pb2.DESCRIPTOR.package == "diar.v1"
    assert {s for s in policy_pb2.DESCRIPTOR.services_by_name} == {"PolicyService", "AdminService"}
    assert hasattr(policy_pb2_grpc, "PolicyServiceStub") and hasattr(policy_pb2_grpc, "AdminServiceStub")
