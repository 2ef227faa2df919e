"""A wrong CURVE key against a real ``robotd --sim`` configured with CURVE: no reply, logged, counted;
the allowed key gets replies and published poses."""

import json
import subprocess
import sys

import pytest
import yaml
import zmq
import zmq.auth
from daemon.robotd_harness import Robotd
from polling import WAIT_S, wait_until

from robotd.simchild import default_config

pytestmark = pytest.mark.daemon


@pytest.fixture(scope="module")
def curve_robotd(tmp_path_factory):
    directory = tmp_path_factory.mktemp("curve")
    (directory / "keys").mkdir()
    (directory / "allowed").mkdir()
    for name in ("server", "laptop", "stranger"):
        zmq.auth.create_certificates(directory / "keys", name)
    (directory / "allowed" / "laptop.key").write_bytes((directory / "keys" / "laptop.key").read_bytes())
    config = default_config(640, 480)
    config["api"] = {"curve_secret_key_file": "keys/server.key_secret", "curve_allow_dir": "allowed"}
    (directory / "robot.yaml").write_text(yaml.safe_dump(config))
    daemon = Robotd(directory, "--config", str(directory / "robot.yaml")).start()
    yield daemon, directory
    daemon.stop()


def robotctl(daemon, directory, key, *args, timeout_s=WAIT_S):
    """robotctl with ``key``; ``timeout_s`` for its reply: generous where one must come (a daemon busy
    with vision on a loaded two-core machine has been seen to take over 2 s), short where none may."""
    common = ["--endpoint", daemon.lines["api.cmd"], "--pub-endpoint", daemon.lines["api.pub"],
              "--server-key", str(directory / "keys" / "server.key"), "--key", str(directory / "keys" / key)]
    return subprocess.run([sys.executable, "-m", "robotd.tools.robotctl", *common, "--timeout-s", str(timeout_s), *args],
                          capture_output=True, text=True, timeout=120)


def test_allowed_key_works_wrong_key_gets_nothing(curve_robotd):
    daemon, directory = curve_robotd
    done = robotctl(daemon, directory, "stranger.key_secret", "status", timeout_s=2)
    assert done.returncode == 4 and "is this client's key in its api.curve_allow_dir?" in done.stderr
    assert wait_until(lambda: "denied a client with CURVE key" in daemon.stderr())
    done = robotctl(daemon, directory, "laptop.key_secret", "status", "--json")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["api"]["denied"] >= 1
    done = robotctl(daemon, directory, "laptop.key_secret", "watch", "--for-s", "2")
    assert done.returncode == 0 and any(line.startswith("pose ") and " x " in line for line in done.stdout.splitlines())
    assert daemon.sub.of("pose") == []  # the harness's plain subscriber got nothing
