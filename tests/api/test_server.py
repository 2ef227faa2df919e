"""robotd.server.ApiServer over real sockets: requests from DEALER and REQ clients, bad input, floods,
publishing to subscribers that never read."""

import asyncio
import time

import msgpack
import pytest
import zmq
from api_client import ApiClient
from polling import WAIT_S, wait_until

from robotd import wire
from robotd.server import REQUEST_BATCH, REQUEST_BUDGET_S, ApiServer
from robotd.wire import RequestError

VELOCITY = {"linear_mps": 0.25, "angular_radps": 0.5, "ttl_s": 0.5}


def test_dealer_and_req_clients_get_replies_with_their_id(api_server, recorder):
    server = api_server(recorder.handlers("velocity", "status"))
    with ApiClient(server.cmd) as client:
        reply = client.request("velocity", {"linear_mps": 1, "angular_radps": 0.5, "ttl_s": 0.5})
    assert reply == {"v": 1, "id": 1, "ok": True,
                     "result": {"cmd": "velocity", "args": {"linear_mps": 1.0, "angular_radps": 0.5, "ttl_s": 0.5}}}
    (seen,) = recorder.requests
    assert isinstance(seen.client, bytes) and seen.client
    req = zmq.Context.instance().socket(zmq.REQ)
    req.linger = 0
    req.connect(server.cmd)
    req.send(wire.pack(wire.request_body("req-1", "status")))
    assert req.poll(int(WAIT_S * 1000))
    assert wire.unpack(req.recv())["id"] == "req-1"
    req.close()
    counters = server.counters()
    assert counters["requests"] == 2 and counters["replies_ok"] == 2 and counters["errors"] == 0


@pytest.mark.parametrize("frames, reason, words", [
    ([b"\xc1garbage"], "garbage", "not one msgpack value"),
    ([b"\x81\x91\x01\x02"], "garbage", "not allowed for map key"),  # a map key that is an array
    ([msgpack.packb([1, 2])], "envelope", "request must be a map"),
    ([wire.pack({"v": 9, "id": 5, "cmd": "velocity", "args": VELOCITY})], "version", "v must be 1, got 9"),
    ([wire.pack(wire.request_body(5, "velocity", {**VELOCITY, "ttl_s": float("nan")}))], "args", "args.ttl_s"),
    ([wire.pack(wire.request_body(5, "velocity", {**VELOCITY, "ttl_s": 3}))], "args", "args.ttl_s must be > 0"),
    ([wire.pack(wire.request_body(5, "warp"))], "unknown_command", "unknown command 'warp'"),
    ([wire.pack(wire.request_body(5, "estop", {"engage": True}))], "unknown_command", "no such command"),
    ([b"a", b"b"], "envelope", "a request is one frame"),
])
def test_bad_requests_get_an_error_reply_change_nothing_and_are_counted(api_server, recorder, frames, reason, words):
    server = api_server(recorder.handlers("velocity"))  # no estop handler: this daemon has no such command
    with ApiClient(server.cmd) as client:
        client.send_raw(*frames)
        reply = client.receive()
        assert reply["ok"] is False and words in reply["error"], reply
        assert reply["id"] == (5 if reason not in ("garbage", "envelope") else None)
        # the server carries on: a good request still works
        assert client.request("velocity", VELOCITY)["ok"]
    assert len(recorder.requests) == 1  # only the good one reached the handler
    counters = server.counters()
    assert counters[f"error.{reason}"] == 1 and counters["errors"] == 1 and counters["replies_ok"] == 1


def test_refusals_and_handler_failures_are_error_replies(api_server):
    async def refuse(request):
        raise RequestError("e-stop engaged: release it with estop engage=false")

    async def broken(request):
        raise ZeroDivisionError

    server = api_server({"velocity": refuse, "stop": broken, "status": lambda request: asyncio.sleep(0, "fine")})
    with ApiClient(server.cmd) as client:
        assert client.request("velocity", VELOCITY) == {"v": 1, "id": 1, "ok": False,
                                                       "error": "e-stop engaged: release it with estop engage=false"}
        assert client.request("stop")["error"] == "internal error in stop: ZeroDivisionError"
        assert client.request("status")["result"] == "fine"
    counters = server.counters()
    assert counters["error.refused"] == 1 and counters["error.handler"] == 1 and counters["replies_ok"] == 1


def test_unserialisable_result_is_an_error_reply(api_server):
    async def status(request):
        return {"when": object()}

    server = api_server({"status": status})
    with ApiClient(server.cmd) as client:
        reply = client.request("status")
    assert reply["ok"] is False and "internal error" in reply["error"]


def test_oversized_message_disconnects_the_peer_without_a_reply(api_server, recorder):
    server = api_server(recorder.handlers("status"), max_message_bytes=1024)
    with ApiClient(server.cmd) as big:
        big.send_raw(wire.pack(wire.request_body(1, "status")) + b"\x00" * 2000)
        assert big.receive(timeout_s=1.0) is None
        assert wait_until(lambda: server.counters()["disconnects"] >= 1)
    with ApiClient(server.cmd) as other:
        assert other.request("status")["ok"]
    assert len(recorder.requests) == 1


def test_handler_must_have_a_protocol_command():
    with pytest.raises(ValueError, match="teleport"):
        ApiServer(None, {"teleport": None})  # type: ignore[arg-type, dict-item]


class LoopTurns:
    """Counts the turns of a server's event loop (a task that ticks at every turn) and the turn in
    which each request was handled: how many requests ran in a row without the loop's other work."""

    def __init__(self, server) -> None:
        self.server = server
        self.turn = 0
        self.handled_in: list[int] = []
        self._task = None

    async def _tick(self) -> None:
        while True:
            self.turn += 1
            await asyncio.sleep(0)

    def __enter__(self) -> "LoopTurns":
        self._task = self.server.call(lambda: asyncio.ensure_future(self._tick()))
        return self

    def __exit__(self, *exc_info) -> None:
        self.server.call(self._task.cancel)

    def mark(self) -> None:
        """Call from a handler."""
        self.handled_in.append(self.turn)

    def longest_run(self) -> int:
        return max(self.handled_in.count(turn) for turn in set(self.handled_in))


def send_and_count_replies(endpoint: str, cmd: str, n: int, timeout_s: float = WAIT_S) -> int:
    """Send ``n`` requests at once from one DEALER, then read replies until ``n`` or a timeout."""
    with ApiClient(endpoint) as client:
        body = wire.pack(wire.request_body(0, cmd))
        for _ in range(n):
            client.send_raw(body)
        replies = 0
        while replies < n and client.receive(timeout_s) is not None:
            replies += 1
    return replies


def test_flood_is_handled_in_bounded_batches_that_let_other_tasks_run(api_server):
    """10 000 queued requests: between two batches the loop runs its other tasks (the encoder's)."""
    async def status(request):
        turns.mark()

    server = api_server({"status": status}, receive_hwm_messages=20_000, send_hwm_messages=20_000)
    with LoopTurns(server) as turns:
        assert send_and_count_replies(server.cmd, "status", 10_000) == 10_000
    assert turns.longest_run() <= REQUEST_BATCH  # never more requests in a row without the other task running


def test_expensive_requests_end_a_batch_after_the_time_budget(api_server):
    """Handlers that each hold the loop for >= 1 ms: a wake-up starts no request after 2 ms (at most 3)."""
    async def status(request):
        turns.mark()
        time.sleep(0.001)  # a handler that computes for a millisecond without yielding

    assert REQUEST_BUDGET_S == 0.002
    server = api_server({"status": status})
    with LoopTurns(server) as turns:
        assert send_and_count_replies(server.cmd, "status", 200) == 200
    assert turns.longest_run() <= 3


def test_reply_to_a_vanished_client_does_not_block_the_server(api_server):
    async def slow_status(request):
        await asyncio.sleep(0.5)
        return "late"

    server = api_server({"status": slow_status}, send_hwm_messages=1)
    gone = ApiClient(server.cmd, context=zmq.Context())
    for _ in range(5):
        gone.send_raw(wire.pack(wire.request_body(1, "status")))
    gone.close()
    gone.context.term()
    with ApiClient(server.cmd) as client:
        assert client.request("status")["result"] == "late"


def test_published_messages_carry_version_and_per_topic_sequence(api_server):
    server = api_server({})
    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.linger = 0
    sub.subscribe(b"")
    sub.connect(server.pub)
    # a SUB joins asynchronously: publish until the first message arrives
    assert wait_until(lambda: server.call(lambda: server.server.publish("event", {"t_s": 1.0, "kind": "hello"}))
                      or sub.poll(0))
    while sub.poll(200):
        sub.recv_multipart()
    body = {"t_s": 12.5, "x_m": 1.0}
    server.call(lambda: server.server.publish("pose", body))
    server.call(lambda: server.server.publish("pose", body))
    messages = [sub.recv_multipart() for _ in range(2)] if sub.poll(int(WAIT_S * 1000)) else []
    sub.close()
    assert [topic for topic, _ in messages] == [b"pose", b"pose"]
    decoded = [wire.unpack(data) for _, data in messages]
    assert decoded == [{"t_s": 12.5, "x_m": 1.0, "v": 1, "seq": 0}, {"t_s": 12.5, "x_m": 1.0, "v": 1, "seq": 1}]
    assert body == {"t_s": 12.5, "x_m": 1.0}  # the caller's dict is left alone
    with pytest.raises(ValueError, match="no t_s"):
        server.call(lambda: server.server.publish("pose", {"x_m": 1.0}))


def test_subscriber_that_never_reads_never_blocks_publishing(api_server):
    """100 000 messages to a subscriber that reads none: every publish returns, the mark drops the rest."""
    server = api_server({}, send_hwm_messages=1000)
    slow = zmq.Context.instance().socket(zmq.SUB)
    slow.linger = 0
    slow.rcvhwm = 1000
    slow.subscribe(b"")
    slow.connect(server.pub)
    assert wait_until(lambda: server.call(lambda: server.server.publish("status", {"t_s": 0.0})) or slow.poll(0))
    n = 100_000
    pad = "x" * 500

    def publish_all() -> int:
        for i in range(n):
            server.server.publish("pose", {"t_s": float(i), "pad": pad})
        return n

    # a blocking send would never return: call() then fails after its timeout
    assert server.call(publish_all, timeout_s=120) == n
    assert server.counters()["published"] >= n
    received = 0
    while slow.poll(500):
        slow.recv_multipart()
        received += 1
    slow.close()
    assert 0 < received < n // 2  # what the queues held; the rest was dropped, not waited for


def test_client_stalled_at_the_receive_mark_for_seconds_is_served_to_the_end(api_server):
    """Requests queued past RCVHWM for longer than a heartbeat timeout (3 s): every one is answered.

    With ZMTP heartbeats on the ROUTER, libzmq 4.3.5 aborted the process here (a heartbeat timing
    out on a connection whose input it had stopped reading): the server uses TCP keep-alive instead.
    """
    async def slow_status(request):
        await asyncio.sleep(0.004)
        return None

    server = api_server({"status": slow_status}, receive_hwm_messages=100)
    n = 1000  # 4 s of handling at least; within the client's own send mark (1000)
    assert send_and_count_replies(server.cmd, "status", n, timeout_s=30) == n
    with ApiClient(server.cmd) as client:
        assert client.request("status")["ok"]


def test_a_body_msgpack_cannot_encode_is_counted_not_raised(api_server, caplog):
    server = api_server({})
    with caplog.at_level("ERROR", logger="robotd.api"):
        for _ in range(3):
            server.call(lambda: server.server.publish("vision", {"t_s": 1.0, "reasons": {"a", "b"}}))
    counters = server.counters()
    assert counters["publish_errors"] == 3 and counters["published"] == 0
    assert [record.getMessage() for record in caplog.records if "not published" in record.getMessage()] == [
        "vision message not published: cannot encode message: cannot serialise set"]


def test_a_flooding_client_does_not_starve_another(api_server):
    """ZeroMQ queues each client separately and the ROUTER takes from them in turn."""
    async def status(request):
        await asyncio.sleep(0)
        return None

    server = api_server({"status": status}, receive_hwm_messages=100)
    n = 3000
    with ApiClient(server.cmd) as flood, ApiClient(server.cmd) as other:
        body = wire.pack(wire.request_body(0, "status"))
        assert flood.request("status") is not None and other.request("status") is not None  # both connected
        for _ in range(n):
            flood.send_raw(body)
        other.send_raw(wire.pack(wire.request_body("mine", "status")))
        flood_replies = 0
        while other.receive(timeout_s=0) is None:
            assert flood.receive() is not None
            flood_replies += 1
    assert flood_replies < n // 2  # answered long before the flood was
