"""Generated gRPC stubs for `diar.v1` (proto/diar/v1/policy.proto). Do not edit.

Regenerate with `client/python/scripts/gen_stubs.sh` (grpcio-tools 1.86.0).
"""

from . import policy_pb2, policy_pb2_grpc  # noqa: F401
