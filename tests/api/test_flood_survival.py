"""A client that floods the ROUTER past its receive high-water mark, then goes away, must not kill the server.

With ZMTP heartbeats on the ROUTER, libzmq 4.3.5 aborts the whole process (``Assertion failed:
!_io_error (src/stream_engine_base.cpp:310)``) when a heartbeat times out on a connection whose
input it stopped reading at the high-water mark. The server therefore runs in a child process
here: a regression shows as that child dying, not as the test process dying.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import msgpack
import zmq
from polling import WAIT_S

# An ApiServer whose status handler answers about 1 000 requests/s: a 10 000/s flood fills the
# receive queue within a second and keeps it full.
SERVER = textwrap.dedent("""
    import asyncio
    from robotd.config import ApiSection
    from robotd.server import ApiServer

    async def status(request):
        await asyncio.sleep(0.001)
        return {"state": "ok"}

    async def main():
        server = ApiServer(ApiSection("tcp://127.0.0.1:*", "tcp://127.0.0.1:*"), {"status": status})
        pub, cmd = await server.start()
        print(cmd, flush=True)
        await server.serve()

    asyncio.run(main())
""")
FLOOD_S = 5.0       # longer than a heartbeat timeout of a few seconds
RATE_HZ = 10_000


def _flood(endpoint: str) -> None:
    """Send ``status`` at RATE_HZ for FLOOD_S without reading much, then vanish (linger 0)."""
    context = zmq.Context()
    dealer = context.socket(zmq.DEALER)
    dealer.sndhwm = 1_000_000
    dealer.connect(endpoint)
    start_s = time.monotonic()
    sent = 0
    while (elapsed_s := time.monotonic() - start_s) < FLOOD_S:
        for _ in range(int(elapsed_s * RATE_HZ) - sent):
            dealer.send(msgpack.packb({"v": 1, "id": sent, "cmd": "status", "args": {}}))
            sent += 1
        while dealer.poll(0):
            dealer.recv()
        time.sleep(0.001)
    context.destroy(linger=0)


def _status_reply(endpoint: str) -> dict | None:
    context = zmq.Context()
    dealer = context.socket(zmq.DEALER)
    dealer.connect(endpoint)
    dealer.send(msgpack.packb({"v": 1, "id": "after", "cmd": "status", "args": {}}))
    deadline = time.monotonic() + WAIT_S
    reply = None
    while reply is None and time.monotonic() < deadline:
        if dealer.poll(100):
            body = msgpack.unpackb(dealer.recv(), raw=False)
            reply = body if body.get("id") == "after" else None
    context.destroy(linger=0)
    return reply


def test_server_survives_clients_that_flood_past_the_high_water_mark_and_vanish():
    server = subprocess.Popen([sys.executable, "-c", SERVER], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert server.stdout is not None
        endpoint = server.stdout.readline().strip()
        assert endpoint.startswith("tcp://"), server.stderr.read() if server.stderr else ""
        for _ in range(2):
            _flood(endpoint)
            assert server.poll() is None, f"the server died under the flood: {server.communicate()[1][-500:]}"
        reply = _status_reply(endpoint)
        assert server.poll() is None, f"the server died after the flood: {server.communicate()[1][-500:]}"
        assert reply is not None and reply["ok"], reply
    finally:
        server.kill()
        server.wait()
