"""Daemon side against ``robotd-sim`` as a separate process: real pty, real link, real sockets.

The simulator is started exactly as a user would (``python -m robotd.tools.sim_cli``), its printed
``mcu.url`` is opened with :class:`drivers.mcu.link.McuLink` and its ``camera.source`` with the
``sim:`` camera source. Encoder samples and frames must arrive with sane host timestamps, wheel
commands must move the ticks, faults typed on its stdin must be survived, and SIGTERM must end it
cleanly with exit status 0.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from polling import wait_until

from robotd.drivers.camera.capture import CameraState, CaptureSettings
from robotd.drivers.camera.source import open_camera
from robotd.drivers.mcu.link import LinkConfig, LinkState, McuLink
from robotd.drivers.samples import tick_delta
from robotd.drivers.sim.truth import TruthSubscriber

REPO_ROOT = Path(__file__).resolve().parents[2]
# On a cold numba cache robotd-sim compiles the renderer before it prints 'ready' (measured here:
# over 10 min of wall time on the loaded 2-core machine; seconds once cached), so the wait is long.
# It only bounds a broken start; a working one returns as soon as 'ready' arrives.
START_TIMEOUT_S = 1200.0
WAIT_S = 15.0
WIDTH_PX, HEIGHT_PX, FPS = 160, 120, 15.0


class SimProcess:
    """``robotd-sim`` in a subprocess; its stdout lines are collected on a thread."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "robotd.tools.sim_cli", *args], cwd=REPO_ROOT, stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1)
        self.lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._pump, daemon=True).start()
        self.info: dict[str, str] = {}

    def _pump(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def wait_ready(self) -> dict[str, str]:
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.5)
            except queue.Empty:
                if self.proc.poll() is not None:
                    pytest.fail(f"robotd-sim exited with {self.proc.returncode}: {self.proc.stderr.read()}")
                continue
            if line == "ready":
                return self.info
            key, _, value = line.partition(": ")
            self.info[key] = value
        pytest.fail("robotd-sim did not print 'ready'")

    def send(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def terminate(self) -> int:
        self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout=30.0)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()


@pytest.fixture
def sim_process():
    sim = SimProcess("--camera-endpoint", "tcp://127.0.0.1:*", "--fps", str(FPS), "--rate", "100",
                     "--width-px", str(WIDTH_PX), "--height-px", str(HEIGHT_PX), "--seed", "2")
    yield sim
    if sim.proc.poll() is None:
        sim.proc.kill()
        sim.proc.wait()


def test_daemon_reads_encoders_and_frames_from_robotd_sim(sim_process):
    info = sim_process.wait_ready()
    assert os.path.islink(info["mcu.url"])
    assert os.path.realpath(info["mcu.url"]) == info["mcu.pty"] and info["mcu.pty"].startswith("/dev/pts/")
    assert info["camera.source"].startswith("sim:tcp://127.0.0.1:")
    samples = []
    link = McuLink(info["mcu.url"], LinkConfig(backoff_max_s=0.2), on_sample=samples.append)
    camera = open_camera(info["camera.source"], width_px=WIDTH_PX, height_px=HEIGHT_PX, fps=FPS,
                         settings=CaptureSettings(stall_periods=10, backoff_max_s=0.2))
    truth = TruthSubscriber(info["truth"])
    with link, camera:
        assert wait_until(lambda: link.state is LinkState.UP), link.reason
        assert wait_until(lambda: len(samples) >= 20)
        frame = camera.get(WAIT_S)
        assert frame is not None, camera.status
        now_s = time.monotonic()

        # encoder samples: host-monotonic times, in order, just behind "now"
        recent = samples[-20:]
        assert all(b.t_s > a.t_s for a, b in zip(recent, recent[1:]))
        assert 0.0 <= now_s - recent[-1].t_s < 1.0
        # frames: exposure stamp before arrival, both within a second of now, the configured size
        assert frame.image.shape == (HEIGHT_PX, WIDTH_PX)
        assert frame.t_capture_s < frame.t_received_s <= now_s
        assert now_s - frame.t_capture_s < 2.0

        # wheel commands move the ticks (and the true robot)
        before = samples[-1]
        start = truth.receive(WAIT_S)
        link.set_velocity(0.2, 0.2)
        assert wait_until(lambda: tick_delta(samples[-1].left_ticks, before.left_ticks) > 200)
        link.set_velocity(0.0, 0.0)
        after = samples[-1]
        assert tick_delta(after.right_ticks, before.right_ticks) > 200
        moved = None
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            moved = truth.receive(WAIT_S)
            if moved is not None and moved.x_m > start.x_m + 0.02:
                break
        assert moved is not None and moved.x_m > start.x_m + 0.02

        # faults typed on the simulator's stdin: the camera stalls and recovers, the link replugs
        sim_process.send("no-frames:1.5")
        assert wait_until(lambda: camera.status.state is CameraState.STALLED)
        assert wait_until(lambda: camera.status.state is CameraState.UP)
        sim_process.send("unplug:0.5")
        assert wait_until(lambda: link.state is not LinkState.UP)
        assert wait_until(lambda: link.state is LinkState.UP), link.reason
        count = len(samples)
        assert wait_until(lambda: len(samples) > count + 10)
    truth.close()
    assert camera.counters["frames"] >= 2 and camera.counters["stalls"] >= 1
    assert sim_process.terminate() == 0
    assert not os.path.exists(info["mcu.url"]), "the device symlink is removed on exit"


def test_robotd_sim_rejects_bad_flags_without_traceback():
    result = subprocess.run([sys.executable, "-m", "robotd.tools.sim_cli", "--fault", "explode@3"],
                            cwd=REPO_ROOT, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert "unknown kind 'explode'" in result.stderr
    assert "Traceback" not in result.stderr


def test_robotd_sim_exits_cleanly_on_sigint_with_scheduled_faults():
    sim = SimProcess("--no-camera", "--camera-endpoint", "tcp://127.0.0.1:*",
                     "--fault", "garbage:32@0", "--fault", "mcu-reset:brownout@0.1")
    try:
        info = sim.wait_ready()
        assert "camera.source" not in info and info["truth"].startswith("tcp://127.0.0.1:")
        samples = []
        with McuLink(info["mcu.url"], LinkConfig(backoff_max_s=0.2), on_sample=samples.append) as link:
            assert wait_until(lambda: link.state is LinkState.UP), link.reason
            assert wait_until(lambda: len(samples) >= 5)
        sim.proc.send_signal(signal.SIGINT)
        assert sim.proc.wait(timeout=30.0) == 0
        assert "Traceback" not in sim.proc.stderr.read()
    finally:
        if sim.proc.poll() is None:
            sim.proc.kill()
            sim.proc.wait()
