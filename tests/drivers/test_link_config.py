"""The config's mcu section onto LinkConfig: one source of defaults, one mapping, errors naming the key."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml
from polling import wait_until

from robotd.config import SCHEMA, ConfigError, config_from_dict, link_config
from robotd.drivers.mcu.link import LinkConfig, LinkState, McuLink
from robotd.drivers.sim.mcu import SimulatedMcu
from robotd.drivers.sim.plant import DiffDrivePlant, PlantParams

REPO_ROOT = Path(__file__).resolve().parents[2]
CAMERA_INFO = {
    "image_width": 640, "image_height": 480, "camera_name": "test",
    "camera_matrix": {"rows": 3, "cols": 3, "data": [500.0, 0, 319.5, 0, 500.0, 239.5, 0, 0, 1]},
    "distortion_model": "plumb_bob",
    "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0.0, 0.0, 0, 0, 0]},
}


def example(**mcu) -> dict:
    data = yaml.safe_load((REPO_ROOT / "robotd.example.yaml").read_text())
    data["camera"]["calibration"] = CAMERA_INFO
    data["mcu"].update(mcu)
    return data


def test_defaults_of_config_linkconfig_example_and_docs_agree():
    defaults = LinkConfig()
    keys = SCHEMA["mcu"]
    assert keys["command_rate_hz"].default == pytest.approx(1.0 / defaults.command_period_s)
    assert keys["command_timeout_s"].default == defaults.cmd_timeout_s
    assert keys["stale_after_periods"].default == defaults.stale_after_periods
    assert keys["transport_latency_s"].default == defaults.transport_latency_s
    assert keys["baudrate"].default == defaults.baudrate
    written = yaml.safe_load((REPO_ROOT / "robotd.example.yaml").read_text())["mcu"]
    documented = {}
    for line in (REPO_ROOT / "docs/configuration.md").read_text().split("## mcu", 1)[1].splitlines():
        if match := re.match(r"\| `(\w+)` \| [^|]+ \| ([^|]+) \|", line):
            documented[match[1]] = match[2].strip()
    for name, key in keys.items():
        if name != "url":
            assert written[name] == key.default, name
            assert documented[name] == ("null" if key.default is None else f"{key.default:g}"), name
    protocol_doc = (REPO_ROOT / "docs/mcu-protocol.md").read_text()
    assert f"{1.0 / defaults.command_period_s:g} Hz" in protocol_doc
    assert f"{defaults.cmd_timeout_s * 1000:g} ms" in protocol_doc


def test_the_mcu_section_maps_onto_the_link_config():
    config = config_from_dict(example(command_rate_hz=40, command_timeout_s=0.3, stale_after_periods=3,
                                      transport_latency_s=0.005, baudrate=57600), "robot.yaml")
    link = link_config(config)
    assert link.command_period_s == pytest.approx(0.025) and link.cmd_timeout_s == 0.3
    assert link.stale_after_periods == 3 and link.transport_latency_s == 0.005 and link.stale_after_s is None
    assert link.baudrate == 57600 and link.config_key == "mcu.url"
    assert link.max_wheel_speed_mps == config.robot.max_wheel_speed_mps
    assert link_config(config_from_dict(example(stale_after_s=0.1), "r.yaml")).stale_threshold_s(5000) == 0.1


@pytest.mark.parametrize("mcu, keys", [
    ({"command_rate_hz": 2.0}, ("mcu.command_timeout_s", "mcu.command_rate_hz")),
    ({"command_rate_hz": 10.0, "command_timeout_s": 0.1}, ("mcu.command_timeout_s", "mcu.command_rate_hz")),
    ({"command_timeout_s": 20.0}, ("mcu.command_timeout_s",)),
    ({"command_rate_hz": 0.0}, ("mcu.command_rate_hz",)),
    ({"transport_latency_s": -0.01}, ("mcu.transport_latency_s",)),
    ({"stale_after_s": 0.0}, ("mcu.stale_after_s",)),
    ({"stale_after_periods": float("nan")}, ("mcu.stale_after_periods",)),
])
def test_values_the_link_cannot_use_are_a_config_error_naming_file_and_key(mcu, keys):
    with pytest.raises(ConfigError) as error:
        config_from_dict(example(**mcu), "robot.yaml")
    message = str(error.value)
    assert message.startswith("robot.yaml: ") and "\n" not in message
    assert all(key in message for key in keys), message


def test_a_link_built_from_the_config_talks_to_the_firmware():
    with SimulatedMcu(DiffDrivePlant(PlantParams())).start() as mcu:
        config = config_from_dict(example(url=str(mcu.path), command_timeout_s=0.4), "robot.yaml")
        with McuLink(config.mcu.url, link_config(config)) as link:
            assert wait_until(lambda: link.state is LinkState.UP and mcu.cmd_timeout_s == pytest.approx(0.4)), \
                link.reason
