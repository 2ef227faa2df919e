"""The config's api section: defaults under the runtime directory, and binds other machines could reach."""

import pytest

from robotd import wire
from robotd.config import ApiSection, ConfigError, config_from_dict


def test_defaults_are_ipc_sockets_in_the_runtime_directory(monkeypatch, config_with_api):
    monkeypatch.setenv("RUNTIME_DIRECTORY", "/run/robotd")
    api = config_from_dict(config_with_api(), "robotd.yaml").api
    assert (api.pub_endpoint, api.cmd_endpoint) == ("ipc:///run/robotd/pub.sock", "ipc:///run/robotd/cmd.sock")
    assert (api.pose_decimation, api.status_rate_hz, api.send_hwm_messages, api.max_message_bytes) == (1, 1.0, 1000, 65536)
    assert not api.curve
    # the log header keeps "default" rather than this machine's path
    assert config_from_dict(config_with_api(), "x").to_dict()["api"]["cmd_endpoint"] is None


def test_curve_paths_resolve_against_the_config_file(tmp_path, config_with_api):
    config = config_from_dict(config_with_api(cmd_endpoint="tcp://0.0.0.0:7001", pub_endpoint="tcp://*:7002",
                                              curve_secret_key_file="keys/server.key_secret",
                                              curve_allow_dir="/etc/robotd/clients"), "robotd.yaml", base_dir=tmp_path)
    assert config.api.curve_secret_key_file == str(tmp_path / "keys" / "server.key_secret")
    assert config.api.curve_allow_dir == "/etc/robotd/clients"
    assert config.api.curve


@pytest.mark.parametrize("api, words", [
    ({"cmd_endpoint": "tcp://0.0.0.0:7001"}, "robotd.yaml: api.cmd_endpoint tcp://0.0.0.0:7001 is reachable from "
                                             "other machines: set api.curve_secret_key_file and api.curve_allow_dir"),
    ({"pub_endpoint": "tcp://eth0:7002"}, "api.pub_endpoint tcp://eth0:7002 is reachable"),
    ({"curve_secret_key_file": "s.key_secret"}, "api.curve_secret_key_file is set but api.curve_allow_dir is not"),
    ({"curve_allow_dir": "clients"}, "api.curve_allow_dir is set but api.curve_secret_key_file is not"),
    ({"cmd_endpoint": "tcp://127.0.0.1"}, "api.cmd_endpoint must be tcp://HOST:PORT"),
    ({"pub_endpoint": "inproc://x"}, "api.pub_endpoint must be tcp://HOST:PORT or ipc://PATH"),
    ({"pose_decimation": 0}, "api.pose_decimation must be > 0"),
    ({"max_message_bytes": 10}, "api.max_message_bytes must be >= 256"),
    ({"status_rate_hz": "fast"}, "api.status_rate_hz must be a finite number"),
    ({"sndhwm": 5}, "unknown key api.sndhwm"),
])
def test_bad_api_settings_name_the_key(api, words, config_with_api):
    with pytest.raises(ConfigError) as caught:
        config_from_dict(config_with_api(**api), "robotd.yaml")
    assert words in str(caught.value)


def test_check_security_is_also_applied_to_a_section_built_in_code():
    with pytest.raises(ConfigError, match="api.pub_endpoint tcp://0.0.0.0:1 is reachable"):
        ApiSection(pub_endpoint="tcp://0.0.0.0:1", cmd_endpoint=wire.default_endpoint("cmd")).check_security()
