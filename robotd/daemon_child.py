"""``robotd --sim`` as a child of a client program (the demo, bench.navigation, bench.daemon).

The daemon prints its endpoints as ``key: value`` lines and then ``ready`` on standard output
(``api.pub``, ``api.cmd``, ``truth``: docs/api.md). :class:`DaemonChild` starts it, reads its
standard output on a thread of its own (a pipe nobody reads would fill and block the daemon),
waits for ``ready`` and stops it the way systemd does (SIGTERM: wheels to zero, log closed).
"""

from __future__ import annotations

import queue
import subprocess
import threading
import time
from collections.abc import Iterable
from pathlib import Path

from robotd.errors import RobotdError


class DaemonNotReady(RobotdError):
    """The daemon exited, hung or printed no endpoint before ``ready``; the message has its last words."""


class DaemonChild:
    """A running ``robotd`` command, its standard error in a file and the endpoints it printed.

    Parameters
    ----------
    argv : list of str
        The command (``python -m robotd.cli --sim ...``).
    stderr_path : Path
        Where its standard error goes (its log; the tail goes into error messages).
    """

    def __init__(self, argv: list[str], stderr_path: Path) -> None:
        self.stderr_path = stderr_path
        self.endpoints: dict[str, str] = {}
        with open(stderr_path, "w") as stderr:
            self.process = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=stderr,
                                            text=True)
        self._lines: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._read_stdout, name="robotd stdout", daemon=True).start()

    def _read_stdout(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self._lines.put(line.rstrip("\n"))
        self._lines.put(None)

    def stderr_tail(self, lines: int = 15) -> str:
        """The last ``lines`` lines of its standard error."""
        return "\n".join(self.stderr_path.read_text(errors="replace").splitlines()[-lines:])

    def wait_ready(self, timeout_s: float, required: Iterable[str] = ("api.cmd", "api.pub")) -> dict[str, str]:
        """The ``key: value`` lines once it printed ``ready``.

        Raises
        ------
        DaemonNotReady
            It exited first, printed nothing for ``timeout_s`` seconds, or lacked a ``required`` key.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                line = self._lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                raise DaemonNotReady(f"robotd --sim not ready within {timeout_s:g} s:\n{self.stderr_tail()}") from None
            if line is None:
                raise DaemonNotReady(f"robotd --sim exited with status {self.process.wait()} before it was "
                                     f"ready:\n{self.stderr_tail()}")
            if line == "ready":
                break
            key, sep, value = line.partition(": ")
            if sep:
                self.endpoints[key] = value
        missing = sorted(set(required) - self.endpoints.keys())
        if missing:
            raise DaemonNotReady(f"robotd --sim did not print {', '.join(missing)} before ready")
        return self.endpoints

    def stop(self, timeout_s: float = 60.0) -> int:
        """SIGTERM, then wait (SIGKILL after ``timeout_s``); its exit status."""
        if self.process.poll() is None:
            self.process.terminate()
        try:
            return self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            return self.process.wait()
