"""robotctl as a user runs it (a subprocess) against a real ApiServer whose handlers are the test's own."""

import json
import math
import os
import stat
import subprocess
import sys
import threading

import pytest
import yaml
import zmq.auth
from api.teleop_pty import Pty
from polling import WAIT_S, wait_until

from robotd import wire
from robotd.wire import RequestError

STATUS = {"t_s": 5.0, "summary": "link up, camera streaming, fusing vision, idle", "ready": True,
          "safety": {"doing": "idle", "stopped_because": None}, "rates": {"encoder": 200.0}}


def robotctl(*args, timeout_s=60):
    return subprocess.run([sys.executable, "-m", "robotd.tools.robotctl", *args], capture_output=True, text=True,
                          timeout=timeout_s)


@pytest.fixture
def daemon(api_server, recorder):
    """A server answering every command: status with STATUS, the others with what they received."""
    handlers = recorder.handlers("velocity", "stop", "estop", "set_pose", "config")
    handlers["status"] = recorder.handler(STATUS)
    return api_server(handlers)


def test_status_human_and_json(daemon):
    done = robotctl("--endpoint", daemon.cmd, "status")
    assert done.returncode == 0, done.stderr
    assert "summary: link up, camera streaming, fusing vision, idle" in done.stdout
    assert "safety:\n  doing: idle\n  stopped_because: -" in done.stdout
    done = robotctl("status", "--json", "--endpoint", daemon.cmd)  # the connection flags after the command too
    assert json.loads(done.stdout) == STATUS
    done = robotctl("--endpoint", "tcp://127.0.0.1:9", "status", "--endpoint", daemon.cmd)  # the later one wins
    assert done.returncode == 0, done.stderr


def test_commands_send_checked_arguments(daemon, recorder):
    for args in (["velocity", "0.3", "-0.2", "--ttl-s", "0.4"], ["stop"], ["estop", "on"], ["estop", "off"],
                 ["set-pose", "1.5", "-0.2", "90", "--std-m", "0.5"]):
        done = robotctl("--endpoint", daemon.cmd, *args)
        assert done.returncode == 0, done.stderr
    seen = [(request.cmd, request.args) for request in recorder.requests]
    assert seen == [("velocity", {"linear_mps": 0.3, "angular_radps": -0.2, "ttl_s": 0.4}), ("stop", {}),
                    ("estop", {"engage": True}), ("estop", {"engage": False}),
                    ("set_pose", {"x_m": 1.5, "y_m": -0.2, "yaw_rad": math.pi / 2, "x_std_m": 0.5, "y_std_m": 0.5})]


def test_refusal_is_one_line_and_status_1(api_server):
    async def refuse(request):
        raise RequestError("e-stop engaged")

    server = api_server({"velocity": refuse})
    done = robotctl("--endpoint", server.cmd, "velocity", "0.1", "0")
    assert (done.returncode, done.stderr) == (1, "robotctl: velocity refused: e-stop engaged\n")
    done = robotctl("--endpoint", server.cmd, "velocity", "0.1", "0", "--ttl-s", "5")  # checked by the daemon
    assert done.returncode == 1 and "args.ttl_s must be > 0 and <= 1" in done.stderr


def test_no_daemon_is_a_clear_error_not_a_hang(tmp_path):
    done = robotctl("--endpoint", "tcp://127.0.0.1:9", "--timeout-s", "0.5", "status")
    assert done.returncode == 4
    assert done.stderr == "robotctl: no reply from tcp://127.0.0.1:9 within 0.5 s (is robotd running?)\n"
    done = robotctl("--endpoint", f"ipc://{tmp_path}/cmd.sock", "stop")
    assert done.returncode == 4 and f"no robotd socket at {tmp_path}/cmd.sock (is robotd running?" in done.stderr
    env = {**os.environ, "XDG_RUNTIME_DIR": str(tmp_path), "RUNTIME_DIRECTORY": ""}
    done = subprocess.run([sys.executable, "-m", "robotd.tools.robotctl", "status"], capture_output=True, text=True,
                          env=env, timeout=60)
    if not os.path.exists("/run/robotd/cmd.sock"):
        assert done.returncode == 4 and f"{tmp_path}/robotd/cmd.sock" in done.stderr


@pytest.mark.parametrize("args, words", [(["estop", "maybe"], "invalid choice"), (["velocity", "nan", "0"], "finite"),
                                         (["--timeout-s", "0", "status"], "--timeout-s must be > 0"),
                                         (["--endpoint", "tcp://host", "status"], "--endpoint tcp://host must be")])
def test_bad_arguments_are_status_2(args, words):
    done = robotctl(*args)
    assert done.returncode == 2 and words in done.stderr and done.stderr.count("\n") == 1


def test_endpoints_from_the_daemons_config(daemon, tmp_path, config_with_api):
    config = config_with_api(cmd_endpoint=daemon.cmd, pub_endpoint=daemon.pub)
    (tmp_path / "robot.yaml").write_text(yaml.safe_dump(config))
    done = robotctl("--config", str(tmp_path / "robot.yaml"), "status", "--json")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["summary"] == STATUS["summary"]
    (tmp_path / "bad.yaml").write_text("robot: [\n")
    done = robotctl("--config", str(tmp_path / "bad.yaml"), "status")
    assert done.returncode == 2 and "bad.yaml: not valid YAML" in done.stderr


def test_keygen_and_curve(api_server, recorder, tmp_path):
    for name in ("server", "laptop"):
        done = robotctl("keygen", str(tmp_path / "keys"), "--name", name)
        assert done.returncode == 0, done.stderr
    assert stat.S_IMODE(os.stat(tmp_path / "keys" / "laptop.key_secret").st_mode) == 0o600
    again = robotctl("keygen", str(tmp_path / "keys"), "--name", "laptop")
    assert again.returncode == 2 and "exists: not overwriting" in again.stderr
    zmq.auth.create_certificates(tmp_path / "keys", "stranger")
    (tmp_path / "allowed").mkdir()
    (tmp_path / "allowed" / "laptop.key").write_bytes((tmp_path / "keys" / "laptop.key").read_bytes())
    server = api_server(recorder.handlers("status"), curve_secret_key_file=str(tmp_path / "keys" / "server.key_secret"),
                        curve_allow_dir=str(tmp_path / "allowed"))
    common = ["--endpoint", server.cmd, "--server-key", str(tmp_path / "keys" / "server.key"), "--timeout-s", "1"]
    done = robotctl(*common, "--key", str(tmp_path / "keys" / "laptop.key_secret"), "status")
    assert done.returncode == 0, done.stderr
    done = robotctl(*common, "--key", str(tmp_path / "keys" / "stranger.key_secret"), "status")
    assert done.returncode == 4 and "is this client's key in its api.curve_allow_dir?" in done.stderr
    done = robotctl(*common, "status")
    assert done.returncode == 2 and "give this client's key with --key" in done.stderr


def test_watch_prints_lines_and_events_when_not_a_terminal(api_server):
    server = api_server({})
    stop = threading.Event()

    def publish():
        while not stop.wait(0.05):
            server.call(lambda: server.server.publish("pose", {"t_s": 1.0, "x_m": 1.25, "y_m": -0.5, "yaw_rad": 0.0,
                                                                "cov": [[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.0001]]}))
            server.call(lambda: server.server.publish("status", {**STATUS, "t_s": 1.0}))
            server.call(lambda: server.server.publish("event", {"t_s": 1.0, "kind": "safety_stop", "detail": "ttl lapsed"}))

    publisher = threading.Thread(target=publish)
    publisher.start()
    try:
        done = robotctl("--endpoint", server.cmd, "--pub-endpoint", server.pub, "watch", "--for-s", "3",
                        timeout_s=WAIT_S + 30)
    finally:
        stop.set()
        publisher.join()
    assert done.returncode == 0, done.stderr
    assert "event safety_stop: ttl lapsed" in done.stdout
    pose_lines = [line for line in done.stdout.splitlines() if line.startswith("pose")]
    assert pose_lines and "x   +1.250 m  y  -0.500 m" in pose_lines[-1]
    assert "sd 0.100 m 0.100 m 0.57 deg" in pose_lines[-1] and STATUS["summary"] in pose_lines[-1]


def test_curve_keys_from_the_daemons_config(api_server, recorder, tmp_path, config_with_api):
    keys = tmp_path / "keys"
    keys.mkdir()
    for name in ("server", "laptop"):
        zmq.auth.create_certificates(keys, name)
    (tmp_path / "allowed").mkdir()
    (tmp_path / "allowed" / "laptop.key").write_bytes((keys / "laptop.key").read_bytes())
    server = api_server(recorder.handlers("status"), curve_secret_key_file=str(keys / "server.key_secret"),
                        curve_allow_dir=str(tmp_path / "allowed"))
    port = server.cmd.rpartition(":")[2]
    config = config_with_api(cmd_endpoint=f"tcp://0.0.0.0:{port}", pub_endpoint="tcp://0.0.0.0:7",
                             curve_secret_key_file="keys/server.key_secret", curve_allow_dir="allowed")
    (tmp_path / "robot.yaml").write_text(yaml.safe_dump(config))
    # the server's public key is read from server.key beside the secret file; the bind address is connected on loopback
    done = robotctl("--config", str(tmp_path / "robot.yaml"), "--key", str(keys / "laptop.key_secret"), "status")
    assert done.returncode == 0, done.stderr


def test_watch_redraws_in_place_on_a_terminal(api_server):
    server = api_server({})
    session = Pty("--pub-endpoint", server.pub, "--endpoint", server.cmd, "watch", "--for-s", "1.5")
    try:
        assert wait_until(session.exited) and session.status == 0
        assert wait_until(lambda: bytes(session.output).endswith(b"\x1b[?25h"))  # the cursor is shown again
    finally:
        session.kill()
    assert session.output.count(b"\x1b[H\x1b[J") >= 2 and f"robotd on {server.pub}".encode() in session.output


def test_default_ipc_endpoints_need_no_flags(api_server, recorder, tmp_path, monkeypatch):
    runtime = tmp_path / "xdg"
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(runtime))
    monkeypatch.delenv("RUNTIME_DIRECTORY", raising=False)
    server = api_server(recorder.handlers("stop"), pub_endpoint=wire.default_endpoint("pub"),
                        cmd_endpoint=wire.default_endpoint("cmd"))
    assert server.cmd == f"ipc://{runtime}/robotd/cmd.sock"
    done = robotctl("stop")  # the child inherits XDG_RUNTIME_DIR and finds the same socket
    assert done.returncode == 0, done.stderr
    assert [request.cmd for request in recorder.requests] == ["stop"]


def test_watch_shows_a_goals_progress_on_its_own_line_not_as_events():
    from robotd.tools.robotctl_watch import WatchView

    view = WatchView()
    progress = {"t_s": 1.0, "kind": "goal_progress", "detail": "progress", "goal_id": "g1", "task_index": 0,
                "tasks": 2, "task": {"task": "follow"}, "distance_to_go_m": 2.5, "lateral_error_m": 0.01,
                "elapsed_s": 3.0}
    assert view.add("event", progress, 1.0) is None  # not printed once per event when piped
    screen = view.screen(1.0, "tcp://127.0.0.1:1")
    assert "  goal g1 task 1/2 follow: 2.50 m to go, lateral error +0.010 m, 3.0 s" in screen
    assert view.add("event", {"t_s": 2.0, "kind": "goal_reached", "detail": "reached", "goal_id": "g1"}, 2.0)
    screen = view.screen(2.0, "tcp://127.0.0.1:1")
    assert "  event goal_reached: reached" in screen and not any("m to go" in line for line in screen)
