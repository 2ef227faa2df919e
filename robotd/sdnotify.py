"""Telling systemd how the daemon is doing: the ``sd_notify`` protocol, without libsystemd.

A service of ``Type=notify`` gets the name of an AF_UNIX datagram socket in ``NOTIFY_SOCKET``
(a file-system path, or a name in the abstract namespace when it starts with ``@``). Each
notification is one datagram of newline-separated ``KEY=value`` lines: ``READY=1``, ``STATUS=...``,
``STOPPING=1``, ``WATCHDOG=1``, ``EXTEND_TIMEOUT_USEC=...``. Without ``NOTIFY_SOCKET`` (started by
hand, in a test, under another supervisor) every call is a no-op.

The watchdog interval comes in ``WATCHDOG_USEC``; ``WATCHDOG_PID``, when set, names the process it
is meant for (a child that inherited the environment is not it). The daemon pings at about half
the interval, and only from the check that proves its event loop handles encoder samples in time:
a ping from a thread of its own would keep a wedged loop looking healthy.

Sending never blocks the caller (the socket is non-blocking) and never raises: systemd having
gone away or a full receive queue must not stop the robot. Failures are counted
(:attr:`Notifier.send_errors`) and the first one is logged. A malformed ``NOTIFY_SOCKET`` or
``WATCHDOG_USEC`` is a :class:`NotifyError` at construction, naming the variable.
"""

from __future__ import annotations

import logging
import math
import os
import socket
from collections.abc import Mapping

from robotd.errors import RobotdError

_log = logging.getLogger(__name__)

# sockaddr_un.sun_path on Linux: 108 bytes including the terminating NUL of a path name
_SUN_PATH_MAX = 108


class NotifyError(RobotdError):
    """The notification environment cannot be used; the message names the variable."""


def _socket_address(value: str) -> str | bytes:
    """The ``sendto`` address for a ``NOTIFY_SOCKET`` value (abstract names as bytes with a NUL)."""
    if value.startswith("@"):
        address: str | bytes = b"\0" + value[1:].encode()
        size = len(address)
    elif value.startswith("/"):
        address = value
        size = len(value.encode()) + 1
    else:
        raise NotifyError(f"NOTIFY_SOCKET={value!r}: expected an absolute path or an abstract name starting with '@'")
    if size > _SUN_PATH_MAX:
        raise NotifyError(f"NOTIFY_SOCKET={value!r}: longer than the {_SUN_PATH_MAX} bytes of an AF_UNIX address")
    return address


def _watchdog_interval_s(environ: Mapping[str, str]) -> float | None:
    """The watchdog interval meant for this process, in seconds, or None when there is none."""
    usec_text = environ.get("WATCHDOG_USEC")
    if not usec_text:
        return None
    try:
        usec = int(usec_text)
    except ValueError:
        raise NotifyError(f"WATCHDOG_USEC={usec_text!r}: expected a whole number of microseconds") from None
    if usec <= 0:
        raise NotifyError(f"WATCHDOG_USEC={usec_text!r}: must be > 0")
    pid_text = environ.get("WATCHDOG_PID")
    if pid_text:
        try:
            pid = int(pid_text)
        except ValueError:
            raise NotifyError(f"WATCHDOG_PID={pid_text!r}: expected a process id") from None
        if pid != os.getpid():
            return None  # the watchdog belongs to another process (we inherited its environment)
    return usec / 1e6


class Notifier:
    """Notifications to systemd's ``NOTIFY_SOCKET``; a no-op when the variable is unset or empty.

    Parameters
    ----------
    environ : mapping of str to str
        Where ``NOTIFY_SOCKET``, ``WATCHDOG_USEC`` and ``WATCHDOG_PID`` are read (the process
        environment by default; tests pass their own).

    Raises
    ------
    NotifyError
        ``NOTIFY_SOCKET`` is neither an absolute path nor an ``@`` abstract name, or too long;
        ``WATCHDOG_USEC`` or ``WATCHDOG_PID`` is not a positive whole number.
    """

    def __init__(self, environ: Mapping[str, str] = os.environ) -> None:
        target = environ.get("NOTIFY_SOCKET", "")
        self._address = _socket_address(target) if target else None
        self._target = target
        self._watchdog_interval_s = _watchdog_interval_s(environ)
        self._socket: socket.socket | None = None
        if self._address is not None:
            self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._socket.setblocking(False)
        self.send_errors = 0
        """Notifications that could not be sent (systemd gone, queue full); the first is logged."""

    @property
    def enabled(self) -> bool:
        """True when notifications go somewhere (``NOTIFY_SOCKET`` was set)."""
        return self._socket is not None

    @property
    def watchdog_interval_s(self) -> float | None:
        """systemd's watchdog interval for this process in seconds (``WATCHDOG_USEC``), or None.

        None also when ``WATCHDOG_PID`` names another process. Ping :meth:`watchdog` at about
        half of it.
        """
        return self._watchdog_interval_s

    def ready(self, status: str) -> None:
        """Start-up is complete (``READY=1``), with a status line saying in what state."""
        self._send(["READY=1", _status_line(status)])

    def status(self, text: str) -> None:
        """A free-text status line (``STATUS=``), shown by ``systemctl status``."""
        self._send([_status_line(text)])

    def stopping(self) -> None:
        """The daemon has begun its shutdown (``STOPPING=1``)."""
        self._send(["STOPPING=1"])

    def watchdog(self) -> None:
        """The event loop is healthy (``WATCHDOG=1``); call it only from the loop's health check."""
        self._send(["WATCHDOG=1"])

    def extend_timeout(self, seconds: float) -> None:
        """Ask for ``seconds`` more to finish the current phase (``EXTEND_TIMEOUT_USEC=``).

        systemd then waits at least that long from now for the next READY=1 (or for the stop to
        finish), beyond ``TimeoutStartSec=``; send it again before it runs out while a long phase
        such as the first compile of the vision kernels goes on.
        """
        if not (math.isfinite(seconds) and seconds > 0):
            raise ValueError(f"extend_timeout: seconds must be finite and > 0, got {seconds!r}")
        self._send([f"EXTEND_TIMEOUT_USEC={math.ceil(seconds * 1e6)}"])

    def close(self) -> None:
        """Close the socket; later calls are no-ops."""
        if self._socket is not None:
            self._socket.close()
            self._socket = None

    def _send(self, lines: list[str]) -> None:
        if self._socket is None or self._address is None:
            return
        try:
            self._socket.sendto("\n".join(lines).encode(), self._address)
        except OSError as exc:
            # systemd restarted, the socket vanished, or its queue is full (EAGAIN): the daemon
            # carries on; a lost WATCHDOG=1 is caught up by the next ping.
            self.send_errors += 1
            if self.send_errors == 1:
                _log.warning("sd_notify to %s failed: %s (further failures are only counted)", self._target, exc)


def _status_line(text: str) -> str:
    """``STATUS=text`` on one line: a newline in the text would start a new assignment."""
    return "STATUS=" + " ".join(text.splitlines())
