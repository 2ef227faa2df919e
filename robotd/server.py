"""The daemon's ZeroMQ API on its asyncio loop: a PUB socket for state, a ROUTER for requests.

``docs/api.md`` specifies the messages. What this module guarantees to the rest of the daemon:

- :meth:`ApiServer.publish` never blocks and never raises because of a subscriber: PUB drops a
  slow subscriber's messages once ``api.send_hwm_messages`` are queued for it.
- The request loop (:meth:`ApiServer.serve`) handles at most :data:`REQUEST_BATCH` requests, and
  starts no new one after :data:`REQUEST_BUDGET_S`, per wake-up, and then yields to the event
  loop, so a client flooding requests cannot delay the encoder handling that shares the loop by
  more than that. Replies never block: a reply to a vanished or full peer is dropped
  (``ROUTER_MANDATORY`` off, non-blocking sends).
- Requests are answered one at a time, in arrival order: handlers must return quickly (they
  change state and answer from memory; slow work belongs to tasks of its own).
- Every request is checked by :func:`robotd.wire.parse_request` before a handler sees it; bad
  requests get an error reply naming the field and are counted in :meth:`ApiServer.counters`. A
  frame larger than ``api.max_message_bytes`` makes ZeroMQ drop the connection without a reply.
- CURVE (``api.curve_secret_key_file`` + ``api.curve_allow_dir``): an authenticator with the
  allow-list of client public keys runs before the sockets bind; other clients get nothing, and
  are logged and counted as ``denied``.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import Counter
from collections.abc import Awaitable, Callable, Mapping
from pathlib import Path
from typing import Any

import zmq
import zmq.asyncio
import zmq.auth
from zmq.auth.asyncio import AsyncioAuthenticator
from zmq.utils.monitor import parse_monitor_message

from robotd import wire
from robotd.config import ApiSection, ConfigError
from robotd.wire import Request, RequestError, WireError

log = logging.getLogger("robotd.api")

Handler = Callable[[Request], Awaitable[Any]]
"""A command handler: returns the reply's result, raises :class:`RequestError` to refuse."""

REQUEST_BATCH = 32
"""Requests handled per wake-up of the request loop before it yields to the event loop."""

REQUEST_BUDGET_S = 0.002
"""No new request is started in a wake-up after this long, so that expensive handlers (a status
map built per request) flooded at 10 000/s still leave the loop to its other work every few ms."""

TCP_KEEPALIVE_IDLE_S = 10
"""TCP keep-alive on the ROUTER: a peer that vanished without closing (host off, cable pulled) is
dropped after 10 s idle plus 3 unanswered probes 5 s apart. Not ZMTP heartbeats: libzmq 4.3.5
aborts the process (``Assertion failed: !_io_error (src/stream_engine_base.cpp:310)``) when a
heartbeat times out on a connection whose input it stopped reading at the receive high-water mark,
which is what a flooding client does (tools/bench/daemon.py's flood phase hit it)."""

DENIAL_LOG_INTERVAL_S = 60.0
"""A denied CURVE key is logged at most this often (ZeroMQ clients reconnect every 0.1 s)."""

COUNTER_NAMES = ("requests", "replies_ok", "errors", "error.garbage", "error.envelope", "error.version",
                 "error.unknown_command", "error.args", "error.refused", "error.handler", "replies_dropped",
                 "disconnects", "handshake_failures", "denied", "published", "publish_errors")
"""Every counter :meth:`ApiServer.counters` reports (all present, zero when nothing happened)."""


class _AllowList:
    """CURVE credentials: the public keys found in ``api.curve_allow_dir`` at start-up."""

    def __init__(self, directory: str, counters: Counter) -> None:
        self.directory = directory
        self.keys = set(zmq.auth.load_certificates(directory))
        self._counters = counters
        self._logged_s: dict[bytes, float] = {}

    def callback(self, domain: str, key: bytes) -> bool:
        """The authenticator's question: is this z85 client key allowed?"""
        if key in self.keys:
            return True
        self._counters["denied"] += 1
        now_s = time.monotonic()
        if now_s - self._logged_s.get(key, -DENIAL_LOG_INTERVAL_S) >= DENIAL_LOG_INTERVAL_S:
            self._logged_s[key] = now_s
            log.warning("denied a client with CURVE key %s: not in %s", key.decode("ascii", "replace"),
                        self.directory)
        return False


class ApiServer:
    """PUB + ROUTER sockets of the daemon, driven by its asyncio loop.

    Parameters
    ----------
    api : ApiSection
        Endpoints, queue bounds, message size, CURVE files.
    handlers : mapping of str to Handler
        One coroutine per command (names from ``robotd.wire.COMMANDS``); a command without a handler
        is answered "unknown command".
    sim : bool
        Bind both sockets on free ports of 127.0.0.1 instead of the configured endpoints.

    Raises
    ------
    ValueError
        For a handler of a command ``robotd.wire`` does not define.
    """

    def __init__(self, api: ApiSection, handlers: Mapping[str, Handler], *, sim: bool = False) -> None:
        unknown = sorted(set(handlers) - set(wire.COMMANDS))
        if unknown:
            raise ValueError(f"handlers for commands robotd.wire does not define: {', '.join(unknown)}")
        self.api = api
        self.handlers = dict(handlers)
        self.sim = sim
        self._counters: Counter = Counter()
        self._seq: dict[str, int] = {}
        self._context: zmq.asyncio.Context | None = None
        self._auth: AsyncioAuthenticator | None = None
        self._pub: zmq.Socket | None = None
        self._router: zmq.asyncio.Socket | None = None
        self._router_now: zmq.Socket | None = None  # the same socket, for non-blocking calls without futures
        self._monitor: zmq.asyncio.Socket | None = None
        self._monitor_now: zmq.Socket | None = None
        self._serving: asyncio.Task | None = None

    # ------------------------------------------------------------------ life cycle
    async def start(self) -> tuple[str, str]:
        """Check the security settings, start CURVE if configured, bind PUB and ROUTER.

        Returns
        -------
        (str, str)
            The bound PUB and ROUTER endpoints (with the actual ports).

        Raises
        ------
        ConfigError
            A non-loopback bind without CURVE, an unreadable key file or allow-list directory, or
            an endpoint that cannot be bound (in use, no permission), naming the ``api.`` key.
        """
        self.api.check_security()
        server_keys = self._load_server_keys()
        self._context = zmq.asyncio.Context()
        if server_keys is not None:
            assert self.api.curve_allow_dir is not None
            if not Path(self.api.curve_allow_dir).is_dir():
                raise ConfigError(f"api.curve_allow_dir {self.api.curve_allow_dir}: no such directory")
            try:
                allow = _AllowList(self.api.curve_allow_dir, self._counters)
            except (OSError, ValueError) as exc:
                raise ConfigError(f"api.curve_allow_dir {self.api.curve_allow_dir}: cannot read the client "
                                  f"keys: {exc}") from None
            if not allow.keys:
                log.warning("api.curve_allow_dir %s holds no client keys (*.key): no client can connect",
                            allow.directory)
            self._auth = AsyncioAuthenticator(self._context)
            self._auth.start()
            self._auth.configure_curve_callback("*", allow)
            log.info("CURVE on: %d allowed client keys from %s", len(allow.keys), allow.directory)
        pub_endpoint, cmd_endpoint = ((("tcp://127.0.0.1:*",) * 2) if self.sim
                                      else (self.api.pub_endpoint, self.api.cmd_endpoint))
        self._pub = zmq.Socket(self._context, zmq.PUB)  # a plain socket: publish() is synchronous
        self._pub.sndhwm = self.api.send_hwm_messages
        self._router = self._context.socket(zmq.ROUTER)
        self._router.sndhwm = self.api.send_hwm_messages
        self._router.rcvhwm = self.api.receive_hwm_messages
        self._router.maxmsgsize = self.api.max_message_bytes
        self._router.router_mandatory = 0
        self._router.tcp_keepalive = 1
        self._router.tcp_keepalive_idle = TCP_KEEPALIVE_IDLE_S
        self._router.tcp_keepalive_intvl = TCP_KEEPALIVE_IDLE_S // 2
        self._router.tcp_keepalive_cnt = 3
        self._router_now = zmq.Socket.shadow(self._router.underlying)
        for socket in (self._pub, self._router):
            socket.linger = 0
            if server_keys is not None:
                socket.curve_publickey, socket.curve_secretkey = server_keys
                socket.curve_server = True
        self._monitor = self._router.get_monitor_socket(
            zmq.EVENT_DISCONNECTED | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
            | zmq.EVENT_HANDSHAKE_FAILED_AUTH)
        self._monitor_now = zmq.Socket.shadow(self._monitor.underlying)
        bound = (_bind(self._pub, pub_endpoint, "api.pub_endpoint"), _bind(self._router, cmd_endpoint, "api.cmd_endpoint"))
        log.info("API: publishing on %s, requests on %s", *bound)
        return bound

    def _load_server_keys(self) -> tuple[bytes, bytes] | None:
        path = self.api.curve_secret_key_file
        if path is None:
            return None
        if not Path(path).is_file():
            raise ConfigError(f"api.curve_secret_key_file {path}: no such file (robotctl keygen DIR --name server "
                              "writes one)")
        try:
            public, secret = zmq.auth.load_certificate(path)
        except (OSError, ValueError) as exc:
            raise ConfigError(f"api.curve_secret_key_file {path}: cannot read the server key: {exc}") from None
        if secret is None:
            raise ConfigError(f"api.curve_secret_key_file {path}: holds no secret key (give NAME.key_secret, "
                              "not the public NAME.key)")
        return public, secret

    async def close(self) -> None:
        """Stop the request loop, close the sockets and the authenticator. Idempotent."""
        if self._serving is not None and not self._serving.done():
            self._serving.cancel()
            try:
                await self._serving
            except asyncio.CancelledError:
                pass
        if self._router is not None:
            self._router.disable_monitor()
        for socket in (self._monitor, self._router, self._pub):
            if socket is not None:
                socket.close(linger=0)
        if self._auth is not None:
            self._auth.stop()
        if self._context is not None:
            self._context.term()
        self._monitor = self._monitor_now = self._router = self._router_now = self._pub = None
        self._auth = self._context = None

    # ------------------------------------------------------------------ publishing
    def publish(self, topic: str, body: dict) -> None:
        """Send ``[topic, msgpack body]`` to every subscriber; never blocks, never raises for a subscriber.

        Parameters
        ----------
        topic : str
            ``pose``, ``odom``, ``vision``, ``status`` or ``event``.
        body : dict
            The message; must hold ``"t_s"`` (host monotonic s). ``"v"`` and a per-topic ``"seq"``
            (0, 1, 2, ...) are added; the caller's dict is not modified.

        A body msgpack cannot encode (a value of a type it does not know) is not sent: it is logged
        (once per topic) and counted in ``publish_errors``, so a bad value never stops the caller's
        encoder or vision handling.

        Raises
        ------
        ValueError
            When ``body`` has no ``t_s`` (a bug of the caller, not a runtime condition).
        """
        if "t_s" not in body:
            raise ValueError(f"published {topic} body has no t_s")
        if self._pub is None:
            return
        seq = self._seq.get(topic, 0)
        message = {**body, "v": wire.PROTOCOL_VERSION, "seq": seq}
        try:
            data = wire.pack(message)
        except WireError as exc:
            if self._counters[f"publish_errors.{topic}"] == 0:
                log.error("%s message not published: %s", topic, exc)
            self._counters[f"publish_errors.{topic}"] += 1
            self._counters["publish_errors"] += 1
            return
        self._seq[topic] = seq + 1
        try:  # two sends: a third cheaper than send_multipart for messages this small
            self._pub.send(topic.encode(), zmq.SNDMORE | zmq.NOBLOCK)
            self._pub.send(data, zmq.NOBLOCK)
        except zmq.Again:  # PUB drops at the high-water mark instead; kept for other transports
            return
        self._counters["published"] += 1

    # ------------------------------------------------------------------ requests
    async def serve(self) -> None:
        """Answer requests until :meth:`close`; run it as a task. Never raises for a client's fault."""
        if self._router is None or self._monitor is None:
            raise RuntimeError("ApiServer.serve() before start()")
        self._serving = asyncio.current_task()
        poller = zmq.asyncio.Poller()
        poller.register(self._router, zmq.POLLIN)
        poller.register(self._monitor, zmq.POLLIN)
        while True:
            ready = dict(await poller.poll())
            if self._monitor in ready:
                self._drain_monitor()
            if self._router in ready:
                await self._handle_batch()
            # a poll on a ready socket completes without suspending: let the loop's other work run
            await asyncio.sleep(0)

    async def _handle_batch(self) -> None:
        assert self._router_now is not None
        end_s = time.monotonic() + REQUEST_BUDGET_S
        for _ in range(REQUEST_BATCH):
            if time.monotonic() > end_s:
                return
            try:
                frames = self._router_now.recv_multipart(flags=zmq.NOBLOCK)
            except zmq.Again:
                return
            try:
                await self._handle(frames)
            except Exception:  # a bug of ours must cost one request, not the API
                log.exception("request from client %s not handled", frames[0].hex())
                self._counters["errors"] += 1
                self._counters["error.handler"] += 1

    async def _handle(self, frames: list[bytes]) -> None:
        """One ROUTER message: ``[identity, body]`` (DEALER) or ``[identity, b"", body]`` (REQ)."""
        self._counters["requests"] += 1
        client, envelope, body = frames[0], frames[1:-1], frames[-1]
        if len(frames) < 2 or envelope not in ([], [b""]):
            message = "a request is one frame (after an empty delimiter from REQ sockets)"
            self._reply(client, [b""] if frames[1:2] == [b""] else [], wire.reply_error(None, message), "envelope")
            return
        try:
            request = wire.parse_request(body, client)
        except WireError as exc:
            self._reply(client, envelope, wire.reply_error(exc.request_id, str(exc)), exc.reason)
            return
        handler = self.handlers.get(request.cmd)
        if handler is None:
            message = f"unknown command {request.cmd!r}: this daemon has no such command"
            self._reply(client, envelope, wire.reply_error(request.id, message), "unknown_command")
            return
        try:
            result = await handler(request)
        except RequestError as exc:
            self._reply(client, envelope, wire.reply_error(request.id, str(exc)), "refused")
            return
        except Exception as exc:  # a handler's bug must not end the API
            log.exception("handler of %s failed", request.cmd)
            message = f"internal error in {request.cmd}: {type(exc).__name__}"
            self._reply(client, envelope, wire.reply_error(request.id, message), "handler")
            return
        self._reply(client, envelope, wire.reply_ok(request.id, result), None)

    def _reply(self, client: bytes, envelope: list[bytes], body: dict, error: str | None) -> None:
        try:
            data = wire.pack(body)
        except WireError as exc:
            log.error("reply to %s not serialisable: %s", body.get("id"), exc)
            data, error = wire.pack(wire.reply_error(body.get("id"), f"internal error: {exc}")), "handler"
        self._counters["replies_ok" if error is None else "errors"] += 1
        if error is not None:
            self._counters[f"error.{error}"] += 1
        assert self._router_now is not None
        try:
            self._router_now.send_multipart([client, *envelope, data], flags=zmq.NOBLOCK)
        except zmq.Again:  # the client's queue is full: it is not reading its replies
            self._counters["replies_dropped"] += 1

    def _drain_monitor(self) -> None:
        assert self._monitor_now is not None
        while True:
            try:
                event = parse_monitor_message(self._monitor_now.recv_multipart(flags=zmq.NOBLOCK))
            except zmq.Again:
                return
            if event["event"] == zmq.EVENT_DISCONNECTED:
                self._counters["disconnects"] += 1
            else:
                self._counters["handshake_failures"] += 1
                log.info("API handshake failed on %s (event %s)", event["endpoint"].decode(errors="replace"),
                         zmq.Event(event["event"]).name)

    def counters(self) -> dict[str, int]:
        """Requests, replies and errors by reason, disconnects, CURVE denials, published messages."""
        return {name: self._counters[name] for name in COUNTER_NAMES}


def _bind(socket: zmq.Socket, endpoint: str, key: str) -> str:
    """Bind, creating the directory of an ipc:// socket (mode 0750) and letting its group connect.

    Raises
    ------
    ConfigError
        Naming ``key`` (``api.pub_endpoint``...) when the endpoint cannot be bound (in use, no
        permission, an ipc path too long, an address of no interface).
    """
    try:
        if endpoint.startswith("ipc:///"):
            Path(endpoint[len("ipc://"):]).parent.mkdir(mode=0o750, parents=True, exist_ok=True)
        socket.ipv6 = endpoint.startswith("tcp://[")
        socket.bind(endpoint)
        bound = socket.getsockopt_string(zmq.LAST_ENDPOINT)
        if bound.startswith("ipc:///"):
            Path(bound[len("ipc://"):]).chmod(0o660)
    except (zmq.ZMQError, OSError) as exc:
        hint = " (is another robotd running?)" if getattr(exc, "errno", None) == zmq.EADDRINUSE else ""
        raise ConfigError(f"{key} {endpoint}: cannot bind: {exc.strerror or exc}{hint}") from None
    return bound
