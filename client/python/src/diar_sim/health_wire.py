"""``grpc.health.v1`` over the wire without its stubs, so no extra package is needed: the two
one-field messages HealthCheckRequest {string service = 1} and HealthCheckResponse
{ServingStatus status = 1}, encoded and decoded by hand."""

from __future__ import annotations

#: ServingStatus number -> name.
HEALTH_STATUS = {0: "UNKNOWN", 1: "SERVING", 2: "NOT_SERVING", 3: "SERVICE_UNKNOWN"}


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _read_varint(data: bytes, i: int) -> tuple[int, int]:
    """The varint starting at byte ``i`` of ``data``: (value, index of the byte after it)."""
    val, shift = 0, 0
    while True:
        b = data[i]
        i += 1
        val |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return val, i


def health_request(service: str) -> bytes:
    """An encoded HealthCheckRequest for ``service`` (``""``: the whole server)."""
    raw = service.encode()
    return b"\x0a" + _varint(len(raw)) + raw if raw else b""


def health_status(data: bytes) -> str:
    """The ``status`` field of an encoded HealthCheckResponse as a name (unknown fields skipped)."""
    i, status = 0, 0
    while i < len(data):
        key, i = _read_varint(data, i)
        field, wire = key >> 3, key & 7
        if wire == 0:
            val, i = _read_varint(data, i)
            if field == 1:
                status = val
        elif wire == 2:
            ln, i = _read_varint(data, i)
            i += ln
        elif wire == 1:
            i += 8
        elif wire == 5:
            i += 4
        else:
            raise ValueError(f"bad wire type {wire} in a HealthCheckResponse")
    return HEALTH_STATUS.get(status, f"UNKNOWN({status})")
