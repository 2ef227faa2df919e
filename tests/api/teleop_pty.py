"""robotctl on a real pseudo-terminal, for the teleop and watch tests (against a test server or robotd --sim)."""

from __future__ import annotations

import os
import pty
import signal
import sys
import termios
import threading
import time


class Pty:
    """``robotctl ARGS`` on a new pty (its controlling terminal); the output is drained by a thread.

    ``Pty.teleop(endpoint, ...)`` is ``robotctl --endpoint ENDPOINT teleop --repeat-delay-s 0.5 ...``.
    """

    def __init__(self, *robotctl_args: str) -> None:
        pid, fd = pty.fork()
        if pid == 0:  # the child: nothing but exec
            os.execv(sys.executable, [sys.executable, "-m", "robotd.tools.robotctl", *robotctl_args])
        self.pid, self.fd = pid, fd
        self.output = bytearray()
        self.status: int | None = None
        self.before = termios.tcgetattr(fd)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while True:
            try:
                data = os.read(self.fd, 4096)
            except OSError:
                return
            if not data:
                return
            self.output += data

    @classmethod
    def teleop(cls, endpoint: str, *teleop_args: str) -> Pty:
        return cls("--endpoint", endpoint, "teleop", "--repeat-delay-s", "0.5", *teleop_args)

    def raw(self) -> bool:
        return not termios.tcgetattr(self.fd)[3] & termios.ECHO

    def type(self, data: bytes, times: int = 1, every_s: float = 0.03) -> None:
        for _ in range(times):
            os.write(self.fd, data)
            time.sleep(every_s)

    def exited(self) -> bool:
        if self.status is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.status = os.waitstatus_to_exitcode(status)
        return self.status is not None

    def kill(self) -> None:
        if not self.exited():
            os.kill(self.pid, signal.SIGKILL)
            os.waitpid(self.pid, 0)
        try:
            os.close(self.fd)
        except OSError:
            pass
