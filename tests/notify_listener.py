"""A stand-in for systemd's end of ``NOTIFY_SOCKET``, for tests of the daemon's notifications.

``NotifyListener`` binds a real AF_UNIX datagram socket (a path in a temporary directory, or an
abstract name) and collects what arrives, each message with the process id the kernel attests for
its sender (``SO_PASSCRED``), so a test can check that READY=1 came from the daemon's main process
(``NotifyAccess=main``) and not from the simulator child. Use it as::

    from notify_listener import NotifyListener, notify_listener  # the fixture, for pytest

    def test_ready(notify_listener):
        proc = subprocess.Popen([...], env=notify_listener.environ(watchdog_usec=2_000_000))
        message = notify_listener.wait_for("READY", timeout_s=120)
        assert message.pid == proc.pid

Waiting polls with a deadline (never a fixed sleep), as ``tests/polling.py`` does.
"""

from __future__ import annotations

import os
import socket
import struct
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

WAIT_S = 15.0
_CREDENTIALS = struct.Struct("3i")  # struct ucred: pid, uid, gid


@dataclass(frozen=True)
class Notification:
    """One datagram: its ``KEY=value`` assignments, the sender's pid, and the receive time."""

    fields: dict[str, str]
    pid: int | None
    t_s: float = field(compare=False)  # time.monotonic() at receipt


class NotifyListener:
    """Receives sd_notify datagrams on a socket file in ``directory``, or on an abstract name.

    Parameters
    ----------
    directory : Path, optional
        Where to create the socket file ``notify.sock``; without it, a unique abstract name.
    """

    def __init__(self, directory: Path | None = None) -> None:
        self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._socket.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
        if directory is None:
            name = f"robotd-test-{uuid.uuid4().hex}"
            self._socket.bind(b"\0" + name.encode())
            self.address = "@" + name
        else:
            path = directory / "notify.sock"
            self._socket.bind(str(path))
            self.address = str(path)
        self._socket.settimeout(0.05)
        self.received: list[Notification] = []

    def environ(self, *, watchdog_usec: int | None = None, watchdog_pid: int | None = None,
                base: dict[str, str] | None = None) -> dict[str, str]:
        """A process environment (``base`` or ours) with ``NOTIFY_SOCKET`` and the watchdog variables."""
        env = dict(os.environ if base is None else base)
        env["NOTIFY_SOCKET"] = self.address
        for key, value in (("WATCHDOG_USEC", watchdog_usec), ("WATCHDOG_PID", watchdog_pid)):
            env.pop(key, None)
            if value is not None:
                env[key] = str(value)
        return env

    def poll(self) -> list[Notification]:
        """Receive what has arrived within about 50 ms; appended to :attr:`received` and returned."""
        new: list[Notification] = []
        while True:
            try:
                data, ancillary, _flags, _address = self._socket.recvmsg(65536, socket.CMSG_SPACE(_CREDENTIALS.size))
            except (TimeoutError, BlockingIOError):
                break
            pid = None
            for level, kind, payload in ancillary:
                if level == socket.SOL_SOCKET and kind == socket.SCM_CREDENTIALS:
                    pid = _CREDENTIALS.unpack(payload[: _CREDENTIALS.size])[0]
            new.append(Notification(_parse(data), pid, time.monotonic()))
            self._socket.settimeout(0)  # drain the rest without waiting again
        self._socket.settimeout(0.05)
        self.received.extend(new)
        return new

    def wait_for(self, key: str, value: str | None = None, timeout_s: float = WAIT_S) -> Notification:
        """The first message (received before or during the wait) that sets ``key`` (to ``value``).

        Raises AssertionError naming the key and what did arrive when none does within ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        seen = 0
        while True:
            for message in self.received[seen:]:
                if key in message.fields and (value is None or message.fields[key] == value):
                    return message
            seen = len(self.received)
            if time.monotonic() >= deadline:
                wanted = key if value is None else f"{key}={value}"
                raise AssertionError(f"no {wanted} within {timeout_s} s; received: {[m.fields for m in self.received]}")
            self.poll()

    def messages(self, key: str) -> list[Notification]:
        """Every message received so far that sets ``key``."""
        return [message for message in self.received if key in message.fields]

    def longest_gap_s(self, key: str = "WATCHDOG", since_s: float = float("-inf")) -> float:
        """The longest time between two ``key`` messages received after ``since_s`` (or from
        ``since_s`` to the first, or from the last to now): how long the pings stopped."""
        times_s = [since_s] if since_s != float("-inf") else []
        times_s += [m.t_s for m in self.messages(key) if m.t_s > since_s] + [time.monotonic()]
        return max((b - a for a, b in zip(times_s, times_s[1:])), default=0.0)

    def close(self) -> None:
        self._socket.close()
        if not self.address.startswith("@"):
            Path(self.address).unlink(missing_ok=True)


def _parse(data: bytes) -> dict[str, str]:
    """The assignments of one datagram; a line without ``=`` is kept with an empty value, to be seen."""
    fields: dict[str, str] = {}
    for line in data.decode(errors="replace").split("\n"):
        if line:
            key, _, value = line.partition("=")
            fields[key] = value
    return fields


@pytest.fixture
def notify_listener(tmp_path: Path) -> Iterator[NotifyListener]:
    """A :class:`NotifyListener` on a socket file in the test's temporary directory."""
    listener = NotifyListener(tmp_path)
    yield listener
    listener.close()
