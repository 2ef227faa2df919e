"""A client of robotd's ZeroMQ API (docs/api.md): requests, published messages, waiting for a goal.

Used by ``robotctl`` and by any program that drives the robot (the demo)::

    from robotd.client import Client, goal_subscriber, settings, wait_for_goal

    where = settings(endpoint="tcp://127.0.0.1:7001", pub_endpoint="tcp://127.0.0.1:7000")
    sub = goal_subscriber(where)                  # before the goal, so none of its events is missed
    with Client(where) as client:
        goal_id = client.request("goal", {"task": "follow", "lateral_m": 0.0, "to_x_m": 8.0})["goal_id"]
    final = wait_for_goal(sub, goal_id, timeout_s=120.0, on_event=print)
    sub.close()
    print(final["kind"])                          # goal_reached, goal_failed, goal_cancelled or goal_preempted

Every wait has a deadline: nothing here hangs on a daemon that is not running or went silent. The
errors are :class:`ClientError` subclasses (one line each, naming the endpoint or the request):
:class:`Refused` (the daemon answered ``ok: false``), :class:`NoReply` (no reply, no socket file,
or no published message within the deadline), :class:`GoalTimeout` (the goal did not end in time),
:class:`SetupError` (a bad config or key file).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zmq
import zmq.auth

from robotd import wire
from robotd.errors import RobotdError

DEFAULT_TIMEOUT_S = 3.0
GOAL_EVENT_KINDS = ("goal_accepted", "goal_progress", "goal_reached", "goal_failed", "goal_cancelled",
                    "goal_preempted")
FINAL_GOAL_KINDS = ("goal_reached", "goal_failed", "goal_cancelled", "goal_preempted")
SILENT_S = 5.0
"""A daemon that published nothing for this long is gone (it publishes its status every second)."""


class ClientError(RobotdError):
    """Why a request or a wait did not give an answer; the message is one line."""


class SetupError(ClientError):
    """A bad endpoint, config or key file: nothing was sent."""


class Refused(ClientError):
    """The daemon answered ``ok: false``; ``reason`` is its error, ``cmd`` the request."""

    def __init__(self, cmd: str, reason: str) -> None:
        super().__init__(f"{cmd} refused: {reason}")
        self.cmd = cmd
        self.reason = reason


class NoReply(ClientError):
    """No reply, no socket file, or no published message within the deadline."""


class GoalTimeout(ClientError):
    """The goal did not end within the time the caller allowed (the daemon is still publishing)."""


# ---------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class Settings:
    """Where the daemon is and how to authenticate (CURVE keys are raw 32-byte or z85 keys).

    ``timeout_s`` bounds each request and the wait for the first published message, s.
    """

    cmd_endpoint: str
    pub_endpoint: str
    server_key: bytes | None = None
    client_keys: tuple[bytes, bytes] | None = None
    timeout_s: float = DEFAULT_TIMEOUT_S


def connect_endpoint(endpoint: str) -> str:
    """The address to connect to for a bind address: ``tcp://*:P`` / ``0.0.0.0`` -> 127.0.0.1, ``[::]`` -> ``[::1]``."""
    if endpoint.startswith("tcp://"):
        host, _, port = endpoint[len("tcp://"):].rpartition(":")
        host = {"*": "127.0.0.1", "0.0.0.0": "127.0.0.1", "[::]": "[::1]"}.get(host, host)
        return f"tcp://{host}:{port}"
    return endpoint


def _public_key(path: str, what: str) -> bytes:
    try:
        public, _ = zmq.auth.load_certificate(path)
    except (OSError, ValueError) as exc:
        raise SetupError(f"{what} {path}: cannot read a public key: {exc}") from None
    return public


def _key_pair(path: str) -> tuple[bytes, bytes]:
    try:
        public, secret = zmq.auth.load_certificate(path)
    except (OSError, ValueError) as exc:
        raise SetupError(f"--key {path}: cannot read the key: {exc}") from None
    if secret is None:
        raise SetupError(f"--key {path}: holds no secret key (give NAME.key_secret, not NAME.key)")
    return public, secret


def settings(config: str | Path | None = None, endpoint: str | None = None, pub_endpoint: str | None = None,
             server_key: str | None = None, key: str | None = None,
             timeout_s: float = DEFAULT_TIMEOUT_S) -> Settings:
    """Settings from explicit endpoints and key files, over the ``api`` section of ``config``, over
    this machine's default ipc:// sockets (the names are robotctl's flags).

    Parameters
    ----------
    config : path, optional
        The daemon's ROBOT.yaml: its ``api`` endpoints and the CURVE server key beside
        ``api.curve_secret_key_file``.
    endpoint, pub_endpoint : str, optional
        Request and published-messages endpoints (a bind address is connected on loopback).
    server_key : path, optional
        The daemon's CURVE public key file ``NAME.key``.
    key : path, optional
        This client's ``NAME.key_secret``.
    timeout_s : float
        Deadline of each request, s.

    Raises
    ------
    SetupError
        A bad endpoint or key file, or CURVE without this client's key.
    robotd.config.ConfigError
        A bad config file (naming the file and key).
    """
    cmd_endpoint = config_pub = server_key_file = None
    if config is not None:
        from robotd.config import load_config  # loads numpy and the vision models: only when asked for

        api = load_config(config).api
        cmd_endpoint, config_pub = api.cmd_endpoint, api.pub_endpoint
        if api.curve_secret_key_file is not None:
            secret = api.curve_secret_key_file
            public_file = secret[:-len("_secret")] if secret.endswith("_secret") else secret
            server_key_file = public_file if Path(public_file).exists() else secret
    cmd_endpoint = endpoint or cmd_endpoint or wire.client_default_endpoint("cmd")
    pub = pub_endpoint or config_pub or wire.client_default_endpoint("pub")
    for flag, where in (("--endpoint", cmd_endpoint), ("--pub-endpoint", pub)):
        problem = wire.endpoint_problem(where)
        if problem is not None:
            raise SetupError(f"{flag} {where} {problem}")
    server_public = None
    if server_key is not None:
        server_public = _public_key(server_key, "--server-key")
    elif server_key_file is not None:
        server_public = _public_key(server_key_file,
                                    "the server key of api.curve_secret_key_file (or give --server-key)")
    client_keys = _key_pair(key) if key is not None else None
    if server_public is not None and client_keys is None:
        raise SetupError("the daemon uses CURVE: give this client's key with --key NAME.key_secret "
                         "(robotctl keygen DIR writes one)")
    return Settings(connect_endpoint(cmd_endpoint), connect_endpoint(pub), server_public, client_keys, timeout_s)


def _require_socket_file(endpoint: str) -> None:
    """Fail fast for an ipc:// endpoint whose socket file does not exist (no daemon there)."""
    if endpoint.startswith("ipc:///") and not Path(endpoint[len("ipc://"):]).exists():
        raise NoReply(f"no robotd socket at {endpoint[len('ipc://'):]} (is robotd running? "
                      "--endpoint or --config say where it is)")


def _secure(socket: zmq.Socket, settings: Settings) -> None:
    """CURVE keys when the daemon uses CURVE; IPv6 for a ``tcp://[...]`` endpoint."""
    socket.ipv6 = True
    if settings.server_key is not None and settings.client_keys is not None:
        socket.curve_serverkey = settings.server_key
        socket.curve_publickey, socket.curve_secretkey = settings.client_keys


# ---------------------------------------------------------------------------- requests
class Client:
    """A DEALER to the daemon: ``request`` waits for the reply with a deadline; ``send`` does not."""

    def __init__(self, settings: Settings, context: zmq.Context | None = None) -> None:
        _require_socket_file(settings.cmd_endpoint)
        self.settings = settings
        self.socket = (context or zmq.Context.instance()).socket(zmq.DEALER)
        self.socket.linger = 500  # a last stop command still leaves when the program exits at once
        _secure(self.socket, settings)
        self.socket.connect(settings.cmd_endpoint)
        self._ids = itertools.count(1)

    def send(self, cmd: str, args: dict | None = None) -> int:
        """Send a request without waiting; its id."""
        request_id = next(self._ids)
        self.socket.send(wire.pack(wire.request_body(request_id, cmd, args)), flags=zmq.NOBLOCK)
        return request_id

    def receive_now(self) -> dict | None:
        """A reply that has arrived, or None."""
        try:
            frames = self.socket.recv_multipart(flags=zmq.NOBLOCK)
        except zmq.Again:
            return None
        try:
            reply = wire.unpack(frames[-1])
        except wire.WireError:
            return None
        return reply if isinstance(reply, dict) else None

    def request(self, cmd: str, args: dict | None = None) -> Any:
        """The result of one request.

        Raises
        ------
        Refused
            The daemon refused it (``ok: false``), with its error.
        NoReply
            No reply within ``settings.timeout_s``.
        """
        request_id = self.send(cmd, args)
        deadline = time.monotonic() + self.settings.timeout_s
        while (left_s := deadline - time.monotonic()) > 0:
            if not self.socket.poll(max(1, int(left_s * 1000))):
                break
            reply = self.receive_now()
            if reply is not None and reply.get("id") == request_id:
                if reply.get("ok"):
                    return reply.get("result")
                raise Refused(cmd, str(reply.get("error")))
        raise NoReply(self.no_reply_message())

    def no_reply_message(self) -> str:
        hint = ("is robotd running, and is this client's key in its api.curve_allow_dir?"
                if self.settings.server_key is not None else "is robotd running?")
        return f"no reply from {self.settings.cmd_endpoint} within {self.settings.timeout_s:g} s ({hint})"

    def close(self, linger_s: float | None = None) -> None:
        self.socket.close(linger=None if linger_s is None else int(linger_s * 1000))

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


# ---------------------------------------------------------------------------- published messages
def subscriber(settings: Settings, topics: tuple[str, ...]) -> zmq.Socket:
    """A SUB socket on the daemon's published messages of ``topics`` (it joins asynchronously)."""
    _require_socket_file(settings.pub_endpoint)
    socket: zmq.Socket = zmq.Context.instance().socket(zmq.SUB)
    socket.linger = 0
    _secure(socket, settings)
    for topic in topics:
        socket.subscribe(topic.encode())
    socket.connect(settings.pub_endpoint)
    return socket


def decode_published(frames: list[bytes]) -> tuple[str, Any] | None:
    """(topic, body) of one published message, or None for one that is not [topic, msgpack body]."""
    if len(frames) != 2:
        return None
    try:
        return frames[0].decode(errors="replace"), wire.unpack(frames[1])
    except wire.WireError:
        return None


def receive(socket: zmq.Socket, timeout_s: float) -> tuple[str, dict] | None:
    """The next published (topic, body) within ``timeout_s``, or None; undecodable messages are skipped."""
    deadline = time.monotonic() + timeout_s
    while (left_s := deadline - time.monotonic()) > 0:
        if not socket.poll(max(1, int(left_s * 1000))):
            return None
        message = decode_published(socket.recv_multipart())
        if message is not None and isinstance(message[1], dict):
            return message
    return None


def goal_subscriber(settings: Settings) -> zmq.Socket:
    """A SUB socket on ``event`` and ``status`` that is known to receive: call it before sending a goal.

    A SUB socket joins some time after it connects and drops what was published before; this one
    also subscribes to ``pose`` (published at the encoder rate) until the first message arrives,
    so when it returns the goal's events cannot be missed.

    Raises
    ------
    NoReply
        Nothing was published within ``settings.timeout_s`` (wrong ``pub_endpoint``, daemon not running).
    """
    socket = subscriber(settings, ("event", "status", "pose"))
    if receive(socket, settings.timeout_s) is None:
        socket.close()
        hint = ("is robotd running, and is this client's key in its api.curve_allow_dir?"
                if settings.server_key is not None else "is robotd running, is --pub-endpoint right?")
        raise NoReply(f"nothing published on {settings.pub_endpoint} within {settings.timeout_s:g} s ({hint})")
    socket.unsubscribe(b"pose")
    return socket


def _outcome_from_status(body: dict, goal_id: str) -> dict | None:
    """The end of ``goal_id`` as the status's ``goal.last`` says it (its final event was missed)."""
    goal = body.get("goal")
    if not isinstance(goal, dict) or (goal.get("state") == "running" and goal.get("goal_id") == goal_id):
        return None
    last = goal.get("last")
    if not isinstance(last, dict) or last.get("goal_id") != goal_id:
        return None
    kind = f"goal_{last.get('outcome')}"
    if kind not in FINAL_GOAL_KINDS:
        return None
    return {"kind": kind, "goal_id": goal_id, "t_s": body.get("t_s"), "cause": last.get("cause"),
            "detail": f"goal {goal_id}: {last.get('outcome')} (from the daemon's status; the event was missed)"}


def wait_for_goal(sub: zmq.Socket, goal_id: str, timeout_s: float | None,
                  on_event: Callable[[dict], None] | None = None, silent_s: float = SILENT_S) -> dict:
    """Wait for the end of goal ``goal_id``; the final event.

    Parameters
    ----------
    sub : zmq.Socket
        A SUB socket on the ``event`` and ``status`` topics (:func:`goal_subscriber`), made before
        the goal was sent.
    goal_id : str
        The ``goal_id`` of the ``goal`` request's result.
    timeout_s : float or None
        How long the goal may take, s; None: no limit (the daemon's silence still ends the wait).
    on_event : callable, optional
        Called with each goal event body of this goal (accepted, progress and the final one), in order.
    silent_s : float
        A daemon that published nothing (not even its 1 Hz status) for this long is gone, s.

    Returns
    -------
    dict
        The final event body: ``kind`` is ``goal_reached``, ``goal_failed`` (with ``cause``),
        ``goal_cancelled`` or ``goal_preempted`` (with ``by``); reached and failed carry the final
        fused pose ``x_m``, ``y_m``, ``yaw_rad`` (and ``cov``). If the event itself was missed and the
        daemon's status reports the goal's end, a body built from the status (``kind``, ``cause``,
        ``detail``; no pose).

    Raises
    ------
    GoalTimeout
        The goal did not end within ``timeout_s``.
    NoReply
        Nothing was published for ``silent_s`` (the daemon stopped or the connection is gone).
    """
    started_s = time.monotonic()
    heard_s = started_s
    while True:
        now_s = time.monotonic()
        if timeout_s is not None and now_s - started_s >= timeout_s:
            raise GoalTimeout(f"goal {goal_id} did not end within {timeout_s:g} s")
        wait_s = heard_s + silent_s - now_s
        if timeout_s is not None:
            wait_s = min(wait_s, started_s + timeout_s - now_s)
        message = receive(sub, max(0.001, wait_s))
        if message is None:
            if time.monotonic() - heard_s >= silent_s:
                raise NoReply(f"the daemon published nothing for {silent_s:g} s while goal {goal_id} ran "
                              "(stopped, or the connection is gone)")
            continue
        heard_s = time.monotonic()
        topic, body = message
        if topic == "status":
            final = _outcome_from_status(body, goal_id)
        elif topic == "event" and body.get("goal_id") == goal_id and body.get("kind") in GOAL_EVENT_KINDS:
            if on_event is not None:
                on_event(body)
            final = body if body.get("kind") in FINAL_GOAL_KINDS else None
        else:
            final = None
        if final is not None:
            return final
