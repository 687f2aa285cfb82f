"""One StreamEpisode call driven step by step (the transport of ``PolicySession(mode="stream")``)."""

from __future__ import annotations

import queue
import threading
from typing import TYPE_CHECKING

import grpc

from .errors import DeadlineExceeded, DiarError, error_from_rpc
from .proto import policy_pb2 as pb

if TYPE_CHECKING:
    from .client import DiarClient


class StreamCall:
    """One StreamEpisode call driven in lockstep: each observation waits for its answer.

    A reader thread moves responses into a queue, so each step can have its own deadline (a
    late answer cancels the stream and raises :class:`DeadlineExceeded`)."""

    _END = object()

    def __init__(self, client: DiarClient, stream_timeout: float | None):
        self._client = client
        self._out: queue.SimpleQueue = queue.SimpleQueue()
        self._in: queue.SimpleQueue = queue.SimpleQueue()
        self._closed = False
        self._call = client.stream_episode(self._requests(), timeout=stream_timeout)
        self._reader = threading.Thread(target=self._read, name="diar-stream-reader", daemon=True)
        self._reader.start()

    def _requests(self):
        while True:
            m = self._out.get()
            if m is None:
                return
            yield m

    def _read(self):
        try:
            for r in self._call:
                self._in.put(r)
            self._in.put(self._END)
        except grpc.RpcError as e:
            self._in.put(e)
        except Exception as e:  # pragma: no cover - defensive
            self._in.put(e)

    def send(self, msg: pb.EpisodeRequest, timeout: float | None) -> pb.ActResponse:
        if self._closed:
            raise DiarError("the stream is closed", method="StreamEpisode")
        self._out.put(msg)
        try:
            r = self._in.get(timeout=timeout)
        except queue.Empty:
            self._call.cancel()
            self._closed = True
            raise DeadlineExceeded(f"no answer within {timeout:.3f} s (stream cancelled)",
                                   method="StreamEpisode") from None
        if isinstance(r, grpc.RpcError):
            self._closed = True
            raise error_from_rpc(r, "StreamEpisode") from None
        if r is self._END:
            self._closed = True
            raise DiarError("the server closed the stream", method="StreamEpisode")
        if isinstance(r, Exception):
            self._closed = True
            raise r
        return r

    def close(self, timeout: float = 5.0) -> None:
        """Half-closes (the server ends the episode) and waits for the server to finish."""
        if not self._closed:
            self._closed = True
            self._out.put(None)
            try:
                r = self._in.get(timeout=timeout)
            except queue.Empty:
                self._call.cancel()
                return
            if isinstance(r, grpc.RpcError) and r.code() not in (grpc.StatusCode.OK, grpc.StatusCode.CANCELLED):
                raise error_from_rpc(r, "StreamEpisode")

    def cancel(self) -> None:
        self._closed = True
        self._out.put(None)
        self._call.cancel()
