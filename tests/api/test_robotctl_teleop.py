"""robotctl teleop on a real pseudo-terminal: keys typed on the pty arrive as velocity requests at the
test's server; every way out stops the robot and restores the terminal."""

import fcntl
import os
import signal
import struct
import sys
import termios

import pytest
from api.teleop_pty import Pty
from polling import wait_until


@pytest.fixture
def teleop(api_server, recorder):
    started = []

    def start(velocity_result=None):
        server = api_server({"velocity": recorder.handler(velocity_result or {"accepted": True}),
                             "status": recorder.handler({"summary": "idle, link up"})})
        session = Pty.teleop(server.cmd)
        started.append(session)
        assert wait_until(lambda: session.raw() and b"daemon: idle, link up" in session.output), bytes(session.output)
        return session

    yield start
    for session in started:
        session.kill()


def velocities(recorder):
    return [(request.args["linear_mps"], request.args["angular_radps"]) for request in recorder.requests
            if request.cmd == "velocity"]


def test_held_key_drives_release_stops_q_quits_and_restores_the_terminal(teleop, recorder):
    session = teleop()
    session.type(b"w", times=30)  # a held key: the terminal repeats it every 30 ms
    assert wait_until(lambda: velocities(recorder).count((0.2, 0.0)) >= 5)
    assert b"v +0.20 m/s" in session.output
    assert wait_until(lambda: velocities(recorder)[-1] == (0.0, 0.0))  # released: no repeat came
    session.type(b"\x1b[D", times=10)  # left arrow
    assert wait_until(lambda: (0.0, 0.8) in velocities(recorder))
    assert wait_until(lambda: velocities(recorder)[-1] == (0.0, 0.0))
    session.type(b"q")
    assert wait_until(session.exited) and session.status == 0
    after = termios.tcgetattr(session.fd)
    assert after[3] & termios.ECHO and after[3] & termios.ICANON and after[3] == session.before[3]


def test_the_daemons_limit_is_shown(teleop, recorder):
    session = teleop({"linear_mps": 0.1, "angular_radps": 0.0, "clipped": True, "expires_in_s": 0.5})
    session.type(b"w", times=10)
    assert wait_until(lambda: b"v +0.20 m/s  w +0.00 rad/s  x1.00 (limited to 0.1 m/s 0 rad/s)" in session.output)
    session.type(b"q")
    assert wait_until(session.exited) and session.status == 0


def test_the_line_fits_the_terminal(teleop):
    session = teleop()
    fcntl.ioctl(session.fd, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 40, 0, 0))
    session.type(b"w", times=10)
    line = b"v +0.20 m/s  w +0.00 rad/s  x1.00 | daemon: idle, link up"[:39]
    assert wait_until(lambda: b"\r" + line + b"\x1b[K" in session.output)
    session.type(b"q")
    assert wait_until(session.exited) and session.status == 0


@pytest.mark.parametrize("way_out", ["ctrl-c", "sigterm", "hangup"])
def test_every_way_out_stops_the_robot(teleop, recorder, way_out):
    session = teleop()
    session.type(b"d", times=5)
    assert wait_until(lambda: (0.0, -0.8) in velocities(recorder))
    moving = len(velocities(recorder))
    if way_out == "ctrl-c":
        session.type(b"\x03")
    elif way_out == "sigterm":
        os.kill(session.pid, signal.SIGTERM)
    else:
        os.close(session.fd)  # the terminal goes away: SIGHUP, then EOF
    assert wait_until(session.exited)
    assert session.status == 0
    assert (0.0, 0.0) in velocities(recorder)[moving - 1:]


def test_teleop_needs_a_terminal(api_server, recorder):
    import subprocess

    server = api_server({"status": recorder.handler({"summary": "idle"})})
    done = subprocess.run([sys.executable, "-m", "robotd.tools.robotctl", "--endpoint", server.cmd, "teleop"],
                          stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "teleop needs a terminal" in done.stderr
