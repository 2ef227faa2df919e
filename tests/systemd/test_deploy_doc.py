"""docs/deploy.md stays true to the configuration and the unit it describes."""

import copy
import re
from pathlib import Path

import yaml

from robotd.config import config_from_dict
from robotd.simchild import default_config

REPO_ROOT = Path(__file__).resolve().parents[2]
DEPLOY_DOC = REPO_ROOT / "docs" / "deploy.md"
EXAMPLE = REPO_ROOT / "robotd.example.yaml"
UNIT = REPO_ROOT / "systemd" / "robotd.service"


def _merged(base: dict, overrides: dict) -> dict:
    result = copy.deepcopy(base)
    for section, values in overrides.items():
        result.setdefault(section, {}).update(values)
    return result


def test_the_config_of_the_deploy_steps_is_valid(tmp_path: Path):
    """The example config with the doc's settings validates (with a calibration file in a temporary
    directory instead of /etc/robotd/camera.yaml, which exists only on a robot)."""
    blocks = re.findall(r"```yaml\n(.*?)```", DEPLOY_DOC.read_text(), re.S)
    settings = next(yaml.safe_load(block) for block in blocks if "mcu" in yaml.safe_load(block))
    assert settings["camera"]["calibration"] == "/etc/robotd/camera.yaml"
    calibration = tmp_path / "camera.yaml"
    calibration.write_text(yaml.safe_dump(default_config(640, 480)["camera"]["calibration"]))
    settings["camera"]["calibration"] = str(calibration)
    example = yaml.safe_load(EXAMPLE.read_text())
    config = config_from_dict(_merged(example, settings), str(DEPLOY_DOC), base_dir=REPO_ROOT)
    assert config.log.directory is not None and config.log.directory.startswith("/var/lib/robotd/")  # StateDirectory=
    assert config.mcu.url == "/dev/robot-mcu"  # the udev rule's SYMLINK


def test_the_doc_quotes_the_unit_s_limits():
    unit = UNIT.read_text()
    doc = DEPLOY_DOC.read_text()
    for key in ("TimeoutStartSec", "WatchdogSec", "TimeoutStopSec", "RestartSec", "UMask"):
        value = re.search(rf"^{key}=(\S+)$", unit, re.M)
        assert value, f"{key} missing from the unit"
        assert f"{key}={value.group(1)}" in doc, f"docs/deploy.md does not say {key}={value.group(1)}"
