#!/usr/bin/env bash
# Regenerates the Python gRPC stubs of proto/diar/v1/policy.proto into src/diar_sim/proto/.
#
#   client/python/scripts/gen_stubs.sh [OUT_DIR]     (default: client/python/src/diar_sim/proto)
#
# Uses grpcio-tools (the `[client]` extra) from $PYTHON, else `python3`. protoc writes
# `diar/v1/policy_pb2*.py` with absolute imports (`from diar.v1 import policy_pb2`); they are
# flattened into one package and rewritten as relative imports, so the stubs live inside
# `diar_sim.proto` and need nothing on sys.path. tests/test_client_stubs.py reruns this script
# into a temporary directory and fails when the committed stubs differ.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
proto_root="$(cd "$here/../../proto" && pwd)"
out="${1:-$here/src/diar_sim/proto}"
python="${PYTHON:-python3}"

tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
"$python" -m grpc_tools.protoc -I "$proto_root" \
    --python_out="$tmp" --pyi_out="$tmp" --grpc_python_out="$tmp" \
    diar/v1/policy.proto

mkdir -p "$out"
for f in policy_pb2.py policy_pb2.pyi policy_pb2_grpc.py; do
    sed -e 's/^from diar\.v1 import policy_pb2 as /from . import policy_pb2 as /' \
        "$tmp/diar/v1/$f" > "$out/$f"
done
tools_version="$("$python" -c 'import importlib.metadata as m; print(m.version("grpcio-tools"))')"
cat > "$out/__init__.py" <<PY
"""Generated gRPC stubs for \`diar.v1\` (proto/diar/v1/policy.proto). Do not edit.

Regenerate with \`client/python/scripts/gen_stubs.sh\` (grpcio-tools ${tools_version}).
"""

from . import policy_pb2, policy_pb2_grpc  # noqa: F401
PY
