"""What crosses the daemon's ZeroMQ API: the versioned msgpack envelope, requests and their checks.

Shared by the server (``robotd.server``) and its clients (``robotctl``), so both sides agree on one
definition; ``docs/api.md`` specifies the messages with a worked example of each.

- A request is one msgpack frame ``{"v": 1, "id": ID, "cmd": STR, "args": MAP}``;
  :func:`parse_request` checks the envelope and, for every command in :data:`COMMANDS`, the argument
  names, types, finiteness and ranges, raising :class:`WireError` naming the field at fault. A
  command with free-form arguments (``goal``: one task or a mission) gets its map unchecked, and its
  handler validates it (``robotd.navigation.parse_goal``).
- A reply is ``{"v": 1, "id": ID, "ok": true, "result": ...}`` (:func:`reply_ok`) or
  ``{"v": 1, "id": ID, "ok": false, "error": STR}`` (:func:`reply_error`).
- Published bodies are maps with ``"v"``, ``"t_s"`` (host monotonic s) and ``"seq"``.

Also where the sockets live by default (:func:`default_endpoint`, ipc:// paths under the runtime
directory) and which endpoints count as local (:func:`is_loopback_endpoint`), because the daemon's
configuration and robotctl both need them. This module imports only msgpack and the standard
library, so robotctl starts fast.
"""

from __future__ import annotations

import ipaddress
import math
import os
import tempfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack

from robotd.errors import RobotdError

PROTOCOL_VERSION = 1
"""The ``"v"`` of every message; a request with another version is refused."""

MAX_ID_CHARS = 256
"""Longest request id (string or bytes) accepted, so that an error reply stays small."""

MAX_STRING_CHARS = 64
"""Longest string argument (a goal id) accepted."""


class WireError(RobotdError):
    """A message that does not follow the protocol; the message names the field at fault.

    Attributes
    ----------
    reason : str
        Counter name of the fault: ``garbage`` (not msgpack), ``envelope`` (not a request map,
        bad id, cmd or args), ``version``, ``unknown_command`` or ``args``.
    request_id : Any
        The request's id when it could be read (the error reply carries it), else None.
    """

    def __init__(self, message: str, reason: str = "envelope", request_id: Any = None) -> None:
        super().__init__(message)
        self.reason = reason
        self.request_id = request_id


class RequestError(RobotdError):
    """A well-formed command the daemon refuses (e-stopped, not localised, another client drives).

    Raised by a command handler; the server answers ``{"ok": false, "error": str(exc)}``.
    """


# ---------------------------------------------------------------------------- msgpack
def _plain(value: Any) -> Any:
    """msgpack fallback: numpy scalars and arrays (anything with ``tolist``) as plain values."""
    tolist = getattr(value, "tolist", None)
    if callable(tolist):
        return tolist()
    raise TypeError(f"cannot serialise {type(value).__name__}")


def pack(body: Any) -> bytes:
    """One msgpack frame of ``body`` (str as str, bytes as bin; numpy values as plain numbers).

    Raises
    ------
    WireError
        When ``body`` holds something msgpack cannot represent.
    """
    try:
        return msgpack.packb(body, use_bin_type=True, default=_plain)
    except (TypeError, ValueError, OverflowError) as exc:
        raise WireError(f"cannot encode message: {exc}") from None


def _no_extensions(code: int, data: bytes) -> Any:
    raise ValueError(f"msgpack extension type {code} is not part of the protocol")


def unpack(data: bytes) -> Any:
    """Decode one msgpack frame; map keys must be strings (or bytes); nesting is bounded by
    msgpack's own stack (about 1000 levels).

    The frame's size is bounded before it gets here (the socket's ``MAXMSGSIZE``).

    Raises
    ------
    WireError
        ``reason="garbage"``: not exactly one msgpack value, or an extension type.
    """
    try:
        return msgpack.unpackb(data, raw=False, ext_hook=_no_extensions)
    except (ValueError, TypeError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as exc:
        # TypeError: kept in case msgpack lets an unhashable map key through (a map or an array)
        detail = str(exc) or type(exc).__name__
        raise WireError(f"message is not one msgpack value ({detail})", reason="garbage") from None


# ---------------------------------------------------------------------------- commands
@dataclass(frozen=True)
class Arg:
    """One command argument: a name with its unit, a kind (``float``, ``bool`` or ``string``) and a range.

    ``float`` accepts msgpack integers and floats (not booleans) and requires a finite value;
    ``string`` a str of 1 to :data:`MAX_STRING_CHARS` characters; ``check`` returns a complaint such
    as ``"must be > 0 and <= 1"`` or None.
    """

    name: str
    kind: str
    required: bool = True
    check: Callable[[Any], str | None] | None = None


def _ttl(value: float) -> str | None:
    return None if 0 < value <= 1 else "must be > 0 and <= 1"


def _positive(value: float) -> str | None:
    return None if value > 0 else "must be > 0"


FREE_FORM = None
"""The spec of a command whose ``args`` map its handler checks (``goal``: the task or mission)."""

COMMANDS: dict[str, tuple[Arg, ...] | None] = {
    "status": (),
    "config": (),
    "stop": (),
    "velocity": (Arg("linear_mps", "float"), Arg("angular_radps", "float"), Arg("ttl_s", "float", check=_ttl)),
    "estop": (Arg("engage", "bool"),),
    "set_pose": (Arg("x_m", "float"), Arg("y_m", "float"), Arg("yaw_rad", "float"),
                 Arg("x_std_m", "float", False, _positive), Arg("y_std_m", "float", False, _positive),
                 Arg("yaw_std_rad", "float", False, _positive)),
    "goal": FREE_FORM,
    "cancel": (Arg("goal_id", "string", False),),
}
"""Every command with its arguments (:data:`FREE_FORM`: a map the handler checks). A command the
server has no handler for is refused."""


@dataclass(frozen=True)
class Request:
    """A checked request: ``args`` holds exactly the command's arguments (floats as float).

    ``client`` is the ROUTER identity of the sender (handlers use it for teleop ownership).
    """

    id: Any
    cmd: str
    args: dict
    client: bytes


def _check_id(value: Any) -> None:
    if value is not None and not isinstance(value, (bool, int, float, str, bytes)):
        raise WireError(f"id must be nil, a number, a string or bytes, got {type(value).__name__}")
    if isinstance(value, (str, bytes)) and len(value) > MAX_ID_CHARS:
        raise WireError(f"id must be at most {MAX_ID_CHARS} characters, got {len(value)}")
    if isinstance(value, float) and not math.isfinite(value):
        raise WireError("id must be finite")


def parse_request(frame: bytes, client: bytes) -> Request:
    """Check one request frame: envelope, command and arguments.

    Parameters
    ----------
    frame : bytes
        The msgpack body of the request.
    client : bytes
        The sender's ROUTER identity.

    Raises
    ------
    WireError
        Naming the field at fault, with ``reason`` for the counters and ``request_id`` when the id
        was readable.
    """
    body = unpack(frame)
    if not isinstance(body, dict):
        raise WireError(f"request must be a map {{v, id, cmd, args}}, got {_kind(body)}")
    request_id = body.get("id")
    _check_id(request_id)
    version = body.get("v")
    if version != PROTOCOL_VERSION or isinstance(version, bool):
        raise WireError(f"v must be {PROTOCOL_VERSION}, got {version!r:.40}", "version", request_id)
    for name in body:
        if name not in ("v", "id", "cmd", "args"):
            raise WireError(f"unknown request field {name!r:.40} (fields: v, id, cmd, args)", request_id=request_id)
    cmd = body.get("cmd")
    if not isinstance(cmd, str):
        raise WireError(f"cmd must be a string, got {_kind(cmd)}", request_id=request_id)
    args = body.get("args", {})
    if not isinstance(args, dict):
        raise WireError(f"args must be a map, got {_kind(args)}", request_id=request_id)
    if cmd not in COMMANDS:
        raise WireError(f"unknown command {cmd!r:.40} (commands: {', '.join(COMMANDS)})", "unknown_command", request_id)
    spec = COMMANDS[cmd]
    if spec is None:        # FREE_FORM: the handler checks the map
        return Request(request_id, cmd, args, client)
    return Request(request_id, cmd, check_args(cmd, args, spec, request_id), client)


def check_args(cmd: str, args: Mapping, spec: tuple[Arg, ...], request_id: Any = None) -> dict:
    """The arguments of ``cmd`` checked against ``spec``; floats converted to float.

    Raises
    ------
    WireError
        ``reason="args"``, naming ``args.NAME``.
    """
    known = {arg.name for arg in spec}
    for name in args:
        if name not in known:
            expected = ", ".join(sorted(known)) or "none"
            raise WireError(f"{cmd}: unknown argument args.{name!s:.40} (arguments: {expected})", "args", request_id)
    checked: dict[str, Any] = {}
    for arg in spec:
        if arg.name not in args:
            if arg.required:
                raise WireError(f"{cmd}: args.{arg.name} is required", "args", request_id)
            continue
        complaint = _complaint(arg, args[arg.name])
        if complaint is not None:
            raise WireError(f"{cmd}: args.{arg.name} {complaint}, got {args[arg.name]!r:.40}", "args", request_id)
        value = args[arg.name]
        checked[arg.name] = float(value) if arg.kind == "float" else value
    return checked


def _complaint(arg: Arg, value: Any) -> str | None:
    if arg.kind == "bool":
        return None if isinstance(value, bool) else "must be true or false"
    if arg.kind == "string":
        ok = isinstance(value, str) and 0 < len(value) <= MAX_STRING_CHARS
        return None if ok else f"must be a string of 1 to {MAX_STRING_CHARS} characters"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return "must be a number"
    if not math.isfinite(value):
        return "must be finite"
    if isinstance(value, int) and abs(value) > 2**53:
        return "is out of range"
    return arg.check(float(value)) if arg.check is not None else None


def _kind(value: Any) -> str:
    return "nil" if value is None else type(value).__name__


# ---------------------------------------------------------------------------- bodies
def request_body(request_id: Any, cmd: str, args: Mapping | None = None) -> dict:
    """The request map a client sends."""
    return {"v": PROTOCOL_VERSION, "id": request_id, "cmd": cmd, "args": dict(args or {})}


def reply_ok(request_id: Any, result: Any) -> dict:
    """The reply to a request that was carried out."""
    return {"v": PROTOCOL_VERSION, "id": request_id, "ok": True, "result": result}


def reply_error(request_id: Any, message: str) -> dict:
    """The reply to a request that was refused; nothing was changed."""
    return {"v": PROTOCOL_VERSION, "id": request_id, "ok": False, "error": message}


# ---------------------------------------------------------------------------- endpoints
SOCKET_NAMES = {"pub": "pub.sock", "cmd": "cmd.sock"}
"""File names of the ipc:// sockets in the runtime directory."""


def runtime_directory(environ: Mapping[str, str] = os.environ) -> Path:
    """Where the daemon's ipc:// sockets live by default.

    ``$RUNTIME_DIRECTORY`` (set by systemd's ``RuntimeDirectory=``, its first entry), else
    ``$XDG_RUNTIME_DIR/robotd``, else ``robotd-UID`` in the temporary directory.
    """
    systemd_dir = environ.get("RUNTIME_DIRECTORY", "").split(":")[0]
    if systemd_dir:
        return Path(systemd_dir)
    xdg = environ.get("XDG_RUNTIME_DIR")
    if xdg:
        return Path(xdg) / "robotd"
    return Path(tempfile.gettempdir()) / f"robotd-{os.getuid()}"


def default_endpoint(name: str, environ: Mapping[str, str] = os.environ) -> str:
    """The default endpoint ``ipc://RUNTIME_DIRECTORY/pub.sock`` (``name="pub"``) or ``cmd.sock``."""
    return f"ipc://{runtime_directory(environ) / SOCKET_NAMES[name]}"


def client_default_endpoint(name: str, environ: Mapping[str, str] = os.environ) -> str:
    """The endpoint a client on this machine tries without configuration.

    The daemon's own default for this environment when its socket exists, else the systemd
    service's ``/run/robotd`` socket when that exists (a user's shell has no
    ``$RUNTIME_DIRECTORY``), else the default for this environment.
    """
    own = default_endpoint(name, environ)
    service = f"ipc:///run/robotd/{SOCKET_NAMES[name]}"
    if not Path(own[len("ipc://"):]).exists() and Path(service[len("ipc://"):]).exists():
        return service
    return own


def endpoint_problem(endpoint: str) -> str | None:
    """Why ``endpoint`` cannot be bound by the daemon, or None: ``tcp://HOST:PORT`` or ``ipc://PATH``."""
    if endpoint.startswith("ipc://"):
        path = endpoint[len("ipc://"):]
        return None if path.startswith(("/", "@")) else "must be ipc://ABSOLUTE_PATH (or ipc://@abstract)"
    if endpoint.startswith("tcp://"):
        host, _, port = endpoint[len("tcp://"):].rpartition(":")
        if not host or not (port == "*" or (port.isdigit() and 0 < int(port) < 65536)):
            return "must be tcp://HOST:PORT (PORT 1-65535 or *)"
        return None
    return "must be tcp://HOST:PORT or ipc://PATH"


def is_loopback_endpoint(endpoint: str) -> bool:
    """True for ipc:// and for tcp:// on localhost, 127.0.0.0/8 or [::1]; false for every other bind."""
    if endpoint.startswith("ipc://"):
        return True
    if not endpoint.startswith("tcp://"):
        return False
    host = endpoint[len("tcp://"):].rpartition(":")[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # an interface name or "*": every address of that interface
