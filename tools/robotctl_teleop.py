"""``robotctl teleop``: the terminal and socket side of teleop (the key logic is ``teleop_keys``).

The terminal is put in raw mode (no echo, no line buffering, Ctrl-C arrives as a key) and restored
on every way out: ``q``, Ctrl-C, Ctrl-D, end of input or an unreadable terminal (it went away),
SIGHUP, SIGTERM, and an error. Each way out first sends a zero velocity, so the robot stops at
once instead of when the last command's time-to-live lapses. Requests are sent without waiting for
their replies; replies (and a status request once a second) feed the line that shows the speed and
what the daemon says.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import os
import signal
import sys
import termios
import time
import tty
from typing import Any

import zmq

from robotd.client import Client
from robotd.tools.cli import EXIT_USAGE, CliError
from robotd.tools.robotctl import compact
from robotd.tools.teleop_keys import TeleopSettings, TeleopState, Velocity, decode_keys, motion, step

TICK_S = 0.02
STATUS_EVERY_S = 1.0
LAST_REPLY_WAIT_S = 0.5
NO_REPLY_AFTER_S = 2.0
MAX_IN_FLIGHT = 1000
HELP = "arrows/WASD drive, space stop, +/- speed, q quit"


class _Hangup(Exception):
    """SIGHUP or SIGTERM arrived: stop the robot and quit."""


def _raise_hangup(signum: int, frame: Any) -> None:
    raise _Hangup(signal.Signals(signum).name)


class TeleopScreen:
    """The one status line: the command being sent and the daemon's state."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.daemon = "waiting for the daemon"
        self.refused: str | None = None
        self.clipped: str | None = None
        self.last_reply_s = time.monotonic()
        self._shown = ""

    def take_reply(self, cmd: str, reply: dict) -> None:
        self.last_reply_s = time.monotonic()
        if not reply.get("ok"):
            self.refused = str(reply.get("error"))
        elif cmd == "status" and isinstance(reply.get("result"), dict):
            self.daemon = str(reply["result"].get("summary") or compact(reply["result"].get("safety")))
        elif cmd == "velocity":
            self.refused = None
            result = reply.get("result")
            self.clipped = (f"limited to {compact(result.get('linear_mps'))} m/s {compact(result.get('angular_radps'))} rad/s"
                            if isinstance(result, dict) and result.get("clipped") else None)

    def show(self, linear_mps: float, angular_radps: float, scale: float) -> None:
        silent_s = time.monotonic() - self.last_reply_s
        daemon = (f"NO REPLY for {silent_s:.0f} s" if silent_s > NO_REPLY_AFTER_S
                  else f"REFUSED: {self.refused}" if self.refused else f"daemon: {self.daemon}")
        limited = f" ({self.clipped})" if self.clipped and (linear_mps or angular_radps) else ""
        line = f"v {linear_mps:+.2f} m/s  w {angular_radps:+.2f} rad/s  x{scale:.2f}{limited} | {daemon} | {HELP}"
        try:
            columns = os.get_terminal_size(self.fd).columns
        except OSError:
            columns = 0  # not known (0 too: a pty nobody sized)
        if columns > 1:
            line = line[:columns - 1]  # a wrapped line would not redraw in place
        if line != self._shown:
            self._shown = line
            try:
                os.write(self.fd, ("\r" + line + "\x1b[K").encode(errors="replace"))
            except OSError:
                raise _Hangup("the terminal went away") from None


def _read_keys(fd: int, pending: bytes) -> tuple[list[str], bytes]:
    """Keys typed since the last read; ``eof`` when the terminal is closed or gone."""
    try:
        data = os.read(fd, 256)
    except OSError as exc:
        if exc.errno in (errno.EIO, errno.EBADF):  # the terminal went away
            return ["eof"], b""
        raise
    if not data:
        return ["eof"], b""
    return decode_keys(pending + data)


class _Session:
    """One teleop run: the state machine, the requests in flight, the screen."""

    def __init__(self, client: Client, settings: TeleopSettings, fd: int) -> None:
        self.client = client
        self.settings = settings
        self.fd = fd
        self.state = TeleopState()
        out = sys.stdout.fileno()
        self.screen = TeleopScreen(out if os.isatty(out) else fd)
        self.in_flight: dict[int, str] = {}
        self.next_status_s = 0.0

    def send(self, command: Velocity | None) -> None:
        if len(self.in_flight) > MAX_IN_FLIGHT:  # the daemon stopped answering: forget the oldest
            self.in_flight.clear()
        if command is not None:
            args = {"linear_mps": command.linear_mps, "angular_radps": command.angular_radps, "ttl_s": command.ttl_s}
            self.in_flight[self.client.send("velocity", args)] = "velocity"

    def feed(self, key: str | None) -> None:
        self.state, command = step(self.state, key, time.monotonic(), self.settings)
        self.send(command)

    def take_replies(self) -> None:
        while (reply := self.client.receive_now()) is not None:
            request_id = reply.get("id")
            cmd = self.in_flight.pop(request_id, "") if isinstance(request_id, int) else ""
            self.screen.take_reply(cmd, reply)

    def run(self) -> None:
        poller = zmq.Poller()
        poller.register(self.fd, zmq.POLLIN)
        poller.register(self.client.socket, zmq.POLLIN)
        pending = b""
        while not self.state.quit:
            ready = dict(poller.poll(int(TICK_S * 1000)))
            if self.fd in ready:
                keys, pending = _read_keys(self.fd, pending)
                for key in keys:
                    self.feed(key)
            if self.client.socket in ready:
                self.take_replies()
            self.feed(None)
            now_s = time.monotonic()
            if now_s >= self.next_status_s:
                self.next_status_s = now_s + STATUS_EVERY_S
                self.in_flight[self.client.send("status")] = "status"
            linear_mps, angular_radps = motion(self.state, self.settings)
            self.screen.show(linear_mps, angular_radps, self.state.scale)

    def stop_robot(self) -> None:
        """Send a zero velocity and wait briefly for its reply, so it is delivered before the exit."""
        request_id = self.client.send("velocity", {"linear_mps": 0.0, "angular_radps": 0.0, "ttl_s": self.settings.ttl_s})
        deadline = time.monotonic() + LAST_REPLY_WAIT_S
        while time.monotonic() < deadline and self.client.socket.poll(10):
            reply = self.client.receive_now()
            if reply is not None and reply.get("id") == request_id:
                return


def teleop(client: Client, args: argparse.Namespace) -> int:
    """Drive from the keyboard until a quit key, a hang-up or SIGTERM; exit status 0."""
    fd = sys.stdin.fileno()
    if not os.isatty(fd):
        raise CliError("teleop needs a terminal on standard input", EXIT_USAGE)
    if not 0 < args.ttl_s <= 1:
        raise CliError(f"--ttl-s must be > 0 and <= 1, got {args.ttl_s:g}", EXIT_USAGE)
    client.request("status")  # fails with a clear error (status 4) when the daemon does not answer
    settings = TeleopSettings(linear_mps=args.linear_mps, angular_radps=args.angular_radps, ttl_s=args.ttl_s,
                              renew_s=min(0.1, args.ttl_s / 3), first_repeat_s=args.repeat_delay_s)
    session = _Session(client, settings, fd)
    saved = termios.tcgetattr(fd)
    previous = {signum: signal.signal(signum, _raise_hangup) for signum in (signal.SIGHUP, signal.SIGTERM)}
    try:
        tty.setraw(fd, termios.TCSANOW)
        session.run()
    except (_Hangup, KeyboardInterrupt):
        pass
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        session.stop_robot()
        with contextlib.suppress(termios.error, OSError):  # the terminal may be gone
            termios.tcsetattr(fd, termios.TCSADRAIN, saved)
            os.write(fd, b"\r\n")
    return 0
