"""``robotd --sim``: the simulator as a child process that dies with the daemon, and its truth.

The child is ``python -m robotd.tools.sim_cli --config FILE --camera-endpoint tcp://127.0.0.1:*``
(plus ``--fault`` flags, ``--no-camera`` when vision is off, and the words of ``--sim-args``). It
gets ``PR_SET_PDEATHSIG`` = SIGTERM (Linux), so it stops when the daemon dies, even by SIGKILL: no
orphan. Its ``key: value`` lines up to ``ready`` say where its MCU pty, camera stream and truth are,
and (``truth_params:``, JSON) the true odometry scales. The child's stdin stays with the daemon:
:meth:`SimChild.inject` writes a fault line to it (``robotd-sim`` injects faults typed on stdin).

:func:`follow_truth` is the daemon's side of the truth stream: each truth sample becomes a ``truth``
record (as ``make_sim_log`` writes them) and each simulator event an event ``sim_KIND``
(``sim_collision`` when the robot touched a wall), so a ``--sim`` recording compares with the truth.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import json
import logging
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import msgpack
import zmq
import zmq.asyncio

from robotd import records
from robotd.errors import RobotdError
from robotd.truth import truth_params

log = logging.getLogger(__name__)

STARTUP_TIMEOUT_S = 300.0
"""Longest the simulator may take to print ``ready`` (its renderer compiles on a cold cache)."""

_PR_SET_PDEATHSIG = 1


def default_config(width_px: int, height_px: int) -> dict:
    """The nominal robot, camera and corridor of the simulated runs (a ``config_from_dict`` mapping).

    The camera is a 640x480 lens with ~65 deg horizontal field of view and mild barrel
    distortion, scaled to the requested size.
    """
    sx, sy = width_px / 640.0, height_px / 480.0
    calibration = {
        "image_width": width_px, "image_height": height_px, "camera_name": "sim",
        "camera_matrix": {"rows": 3, "cols": 3, "data": [500.0 * sx, 0.0, (319.5 + 0.5) * sx - 0.5,
                                                          0.0, 500.0 * sy, (239.5 + 0.5) * sy - 0.5,
                                                          0.0, 0.0, 1.0]},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": [-0.05, 0.01, 0.0, 0.0, 0.0]},
    }
    return {
        "robot": {"wheel_radius_m": 0.05, "wheel_base_m": 0.30, "ticks_per_rev": 2048},
        "camera": {"calibration": calibration, "height_m": 0.30, "pitch_deg": 3.0,
                   "forward_m": 0.0, "left_m": 0.0, "source": "sim"},
        "corridor": {"width_m": 2.0, "height_m": 2.6},
        "initial_pose": {"x_m": 0.0, "y_m": 0.0, "yaw_deg": 0.0},
    }


def write_default_config(directory: Path) -> Path:
    """The simulated runs' nominal config (:func:`default_config` at 640x480) as a YAML file in ``directory``."""
    import yaml

    path = directory / "robotd-sim.yaml"
    path.write_text(yaml.safe_dump(default_config(640, 480), sort_keys=False))
    return path


@dataclass(frozen=True)
class SimTruth:
    """Where the simulator publishes its truth (the ``truth:`` line) and its true odometry scales
    (the ``truth_params:`` line; None when it printed none)."""

    endpoint: str
    params: dict | None


class SimError(RobotdError):
    """The simulator did not start; the message has its last words."""


def _die_with_parent() -> None:
    """preexec_fn of the child: SIGTERM when the parent dies (Linux prctl)."""
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)


class SimChild:
    """The running simulator.

    Parameters
    ----------
    config_path : Path
        Robot config the simulator takes its nominal robot, camera and corridor from.
    faults : list of str
        ``--fault`` specifications passed on.
    extra_args : sequence of str
        Further ``robotd-sim`` arguments (the words of ``robotd --sim-args``), appended last.
    camera : bool
        False: ``--no-camera`` (vision is off; no frame is rendered).
    """

    def __init__(self, config_path: Path, faults: list[str], extra_args: Sequence[str] = (), *,
                 camera: bool = True) -> None:
        argv = [sys.executable, "-m", "robotd.tools.sim_cli", "--config", str(config_path),
                "--camera-endpoint", "tcp://127.0.0.1:*"]
        for fault in faults:
            argv += ["--fault", fault]
        if not camera:
            argv.append("--no-camera")
        argv += list(extra_args)
        self.process = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                        preexec_fn=_die_with_parent if sys.platform == "linux" else None)
        self.lines: dict[str, str] = {}
        self._stdin_lock = threading.Lock()

    def wait_ready(self, timeout_s: float = STARTUP_TIMEOUT_S) -> dict[str, str]:
        """The child's ``key: value`` lines once it printed ``ready``; SimError if it exits or hangs."""
        timer = threading.Timer(timeout_s, self.terminate)
        timer.start()
        try:
            assert self.process.stdout is not None
            for line in self.process.stdout:
                text = line.strip()
                if text == "ready":
                    break
                key, sep, value = text.partition(": ")
                if sep:
                    self.lines[key] = value
            else:
                status = self.process.wait()
                hint = " (its error is above)" if status == 2 else ""
                raise SimError(f"robotd-sim exited with status {status} before it was ready{hint}")
        finally:
            timer.cancel()
        threading.Thread(target=self._drain, name="sim-stdout", daemon=True).start()
        return self.lines

    def _drain(self) -> None:
        """Keep reading the child's stdout (its fault echoes), so its pipe never fills and blocks it."""
        assert self.process.stdout is not None
        for _ in self.process.stdout:
            pass

    def inject(self, line: str) -> None:
        """Send one fault line (``KIND[:ARG]``) to the simulator's stdin."""
        with self._stdin_lock:
            if self.process.stdin is None or self.process.poll() is not None:
                return
            try:
                self.process.stdin.write(line.rstrip("\n") + "\n")
                self.process.stdin.flush()
            except (BrokenPipeError, ValueError):
                pass

    def terminate(self, timeout_s: float = 5.0) -> None:
        """Stop the child (SIGTERM, then SIGKILL after ``timeout_s``)."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        if self.process.stdin is not None:
            try:
                self.process.stdin.close()
            except BrokenPipeError:
                pass


def parse_truth_params(text: str | None) -> dict | None:
    """The simulator's ``truth_params:`` line (JSON ``{"k_r": R, "k_l": L, "k_b": B}``) as a map of
    finite numbers; None when the line is absent or is not such a map (logged: the recording then
    has no true scales, nothing else changes)."""
    if text is None:
        return None
    try:
        params = truth_params({"truth_params": json.loads(text)})
    except ValueError:
        params = None
    if params is None:
        log.warning("robotd-sim's truth_params line is not a map of finite numbers: %.80s", text)
    return params


async def follow_truth(endpoint: str, record: Callable[[str, float, dict, float], None],
                       on_event: Callable[..., None]) -> None:
    """Receive the simulator's truth stream until cancelled (run it as a task on the daemon's loop).

    Parameters
    ----------
    endpoint : str
        The simulator's ``truth:`` endpoint.
    record : callable (topic, t_host_s, body, t_sensor_s) -> None
        Gets each truth sample as a ``truth`` record at its simulation time.
    on_event : callable (kind, detail, **fields) -> None
        Gets each simulator event as ``sim_KIND`` (dashes as underscores), e.g. ``sim_collision``,
        with the event's further fields (a collision's position and count).
    """
    context = zmq.asyncio.Context.instance()
    socket = context.socket(zmq.SUB)
    socket.setsockopt(zmq.LINGER, 0)
    socket.setsockopt(zmq.RCVHWM, 10_000)
    for topic in (b"truth", b"event"):
        socket.setsockopt(zmq.SUBSCRIBE, topic)
    socket.connect(endpoint)
    warned = False
    try:
        while True:
            parts = await socket.recv_multipart()
            try:
                topic, body = parts[0], msgpack.unpackb(parts[-1], raw=False)
                if topic == b"truth":
                    t_s = float(body["t_s"])
                    record("truth", t_s, records.planar_pose_body(body["x_m"], body["y_m"], body["yaw_rad"]), t_s)
                elif topic == b"event":
                    fields = {key: value for key, value in body.items() if key not in ("v", "t_s", "kind", "detail")}
                    on_event("sim_" + str(body["kind"]).replace("-", "_"), str(body.get("detail", "")), **fields)
            except (KeyError, TypeError, ValueError, IndexError) as exc:    # the simulator is ours: a bug, said once
                if not warned:
                    log.warning("simulator message on %s not understood: %s", endpoint, exc)
                    warned = True
    finally:
        socket.close(linger=0)
