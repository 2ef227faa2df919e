"""A real ZeroMQ client of the daemon's API for tests: a DEALER that waits for its reply with a deadline.

Shared by tests/api (against an ``ApiServer`` in the test process) and the daemon's tests (against
``robotd --sim``)::

    from api_client import ApiClient

    with ApiClient(cmd_endpoint) as client:
        reply = client.request("velocity", {"linear_mps": 0.1, "angular_radps": 0.0, "ttl_s": 0.5})
        assert reply["ok"], reply

``request`` returns the decoded reply map, or None when nothing came back within ``timeout_s``
(what a client without an allowed CURVE key sees). ``send_raw`` sends any frames, for malformed
requests.
"""

from __future__ import annotations

import itertools
import time
from typing import Any

import zmq
from polling import WAIT_S

from robotd import wire


class ApiClient:
    """One DEALER connected to ``endpoint``; optional CURVE keys (z85 or raw bytes)."""

    def __init__(self, endpoint: str, *, server_key: bytes | None = None,
                 client_keys: tuple[bytes, bytes] | None = None, context: zmq.Context | None = None) -> None:
        self.context = context or zmq.Context.instance()
        self.socket = self.context.socket(zmq.DEALER)
        self.socket.linger = 0
        self.socket.ipv6 = True  # tcp://[::1]:PORT too
        if server_key is not None:
            assert client_keys is not None, "CURVE needs the client's own key pair too"
            self.socket.curve_serverkey = server_key
            self.socket.curve_publickey, self.socket.curve_secretkey = client_keys
        self.socket.connect(endpoint)
        self._ids = itertools.count(1)

    def send_raw(self, *frames: bytes) -> None:
        """Send frames as they are (a DEALER adds no envelope)."""
        self.socket.send_multipart(list(frames))

    def receive(self, timeout_s: float = WAIT_S) -> Any:
        """The next reply decoded, or None after ``timeout_s``."""
        if not self.socket.poll(int(timeout_s * 1000)):
            return None
        return wire.unpack(self.socket.recv_multipart()[-1])

    def request(self, cmd: str, args: dict | None = None, timeout_s: float = WAIT_S) -> Any:
        """Send one request and wait for the reply with the same id (None on timeout)."""
        request_id = next(self._ids)
        self.send_raw(wire.pack(wire.request_body(request_id, cmd, args)))
        deadline = time.monotonic() + timeout_s
        while True:
            reply = self.receive(max(0.0, deadline - time.monotonic()))
            if reply is None or reply.get("id") == request_id:
                return reply

    def close(self) -> None:
        self.socket.close(linger=0)

    def __enter__(self) -> ApiClient:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
