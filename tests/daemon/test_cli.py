"""``robotd``'s command line without a running daemon: --check-config, usage errors, journald logging."""

from __future__ import annotations

import logging
import subprocess
import sys

import yaml

from robotd.cli import setup_logging
from robotd.simchild import default_config


def _robotd(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "robotd.cli", *args], capture_output=True, text=True, timeout=120)


def test_check_config_accepts_a_good_file_and_names_the_key_of_a_bad_one(tmp_path):
    good = tmp_path / "good.yaml"
    good.write_text(yaml.safe_dump({**default_config(640, 480), "safety": {"max_linear_mps": 0.45}}))
    result = _robotd("--check-config", str(good))
    assert result.returncode == 0 and result.stdout.strip() == f"{good}: ok"
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({**default_config(640, 480), "safety": {"max_linear_mps": -1.0}}))
    result = _robotd("--check-config", str(bad))
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "safety.max_linear_mps" in result.stderr and str(bad) in result.stderr
    typo = tmp_path / "typo.yaml"
    typo.write_text(yaml.safe_dump({**default_config(640, 480), "log": {"keep_file": 3}}))
    result = _robotd("--check-config", str(typo))
    assert result.returncode == 2 and "log.keep_files" in result.stderr


def test_without_config_or_sim_is_a_one_line_usage_error():
    result = _robotd()
    assert result.returncode == 2 and result.stderr.count("\n") == 1 and "--config" in result.stderr
    result = _robotd("--fault", "unplug:1", "--config", "nowhere.yaml")
    assert result.returncode == 2 and result.stderr.count("\n") == 1


def test_journald_lines_carry_the_priority_and_no_timestamp(capsys):
    root = logging.getLogger()
    saved = root.handlers[:], root.level
    try:
        setup_logging("info", {"JOURNAL_STREAM": "8:12345"})
        logging.getLogger("robotd.test").warning("link down")
        setup_logging("info", {})
        logging.getLogger("robotd.test").info("link up")
    finally:
        root.handlers[:], root.level = saved[0], saved[1]
    journal, plain = capsys.readouterr().err.splitlines()
    assert journal == "<4>robotd.test: link down"
    assert plain.endswith("robotd INFO robotd.test: link up") and plain[:4].isdigit()


def test_on_a_robot_without_its_devices_it_serves_and_says_why(tmp_path):
    """``robotd --config`` (no --sim) with an absent MCU and camera: the API answers, status names the
    device and key at fault, motion is refused, SIGTERM stops it with status 0."""
    from daemon.robotd_harness import Client
    from polling import wait_until

    config = default_config(640, 480)
    config["mcu"] = {"url": str(tmp_path / "no-such-tty")}
    config["camera"]["source"] = "sim:tcp://127.0.0.1:9"          # nothing publishes there
    config["api"] = {"pub_endpoint": f"ipc://{tmp_path}/pub.sock", "cmd_endpoint": f"ipc://{tmp_path}/cmd.sock"}
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(config))
    process = subprocess.Popen([sys.executable, "-m", "robotd.cli", "--config", str(path)], stdout=subprocess.PIPE,
                               stderr=subprocess.DEVNULL, text=True)
    client = None
    try:
        assert process.stdout.readline().strip() == f"api.pub: ipc://{tmp_path}/pub.sock"
        assert process.stdout.readline().strip() == f"api.cmd: ipc://{tmp_path}/cmd.sock"
        client = Client(f"ipc://{tmp_path}/cmd.sock")
        assert wait_until(lambda: "mcu.url" in client.ok("status")["link"]["reason"], 300)
        status = client.ok("status")
        assert status["link"]["state"] != "up" and str(tmp_path / "no-such-tty") in status["link"]["reason"]
        reply = client.request("velocity", linear_mps=0.1, angular_radps=0.0, ttl_s=0.5)
        assert not reply["ok"] and "MCU link" in reply["error"]
    finally:
        if client is not None:
            client.close()
        process.terminate()
        code = process.wait(120)
    assert code == 0


def test_sim_args_need_sim_and_a_shell_like_line(tmp_path):
    result = _robotd("--sim-args", "--seed 3", "--config", "nowhere.yaml")
    assert result.returncode == 2 and "--sim-args needs --sim" in result.stderr and result.stderr.count("\n") == 1
    result = _robotd("--sim", "--sim-args", "--seed '3")
    assert result.returncode == 2 and "--sim-args" in result.stderr and "quotation" in result.stderr


def test_a_sim_argument_robotd_sim_refuses_fails_the_start_with_its_reason(tmp_path):
    result = _robotd("--sim", "--sim-args", "--seed -1")
    assert result.returncode == 1
    assert "--seed must be from 0" in result.stderr           # robotd-sim's own line
    assert "robotd-sim exited with status 2 before it was ready" in result.stderr


def test_truth_params_line_is_trusted_only_as_a_map_of_finite_numbers():
    from robotd.simchild import parse_truth_params

    assert parse_truth_params('{"k_r": 0.98, "k_l": 1.02, "k_b": 1.03}') == {"k_r": 0.98, "k_l": 1.02, "k_b": 1.03}
    assert parse_truth_params(None) is None                   # a simulator that prints none
    for bad in ('{"k_r": NaN}', "[1, 2]", "{not json", '{"k_r": "big"}'):
        assert parse_truth_params(bad) is None
