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
    good.write_text(yaml.safe_dump({**default_config(640, 480), "safety": {"max_linear_mps": 0.3}}))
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
