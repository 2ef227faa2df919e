"""Who may use the API: loopback/ipc binds by default, CURVE with an allow-list of client keys otherwise."""

import asyncio
import os
import stat

import pytest
import zmq
import zmq.auth
from api_client import ApiClient
from polling import wait_until

from robotd.config import ApiSection, ConfigError
from robotd.server import ApiServer


@pytest.fixture
def keys(tmp_path):
    """Key pairs as `robotctl keygen` writes them (server, laptop, stranger); only laptop is allowed."""
    keys, allowed = tmp_path / "keys", tmp_path / "allowed"
    keys.mkdir()
    allowed.mkdir()
    for name in ("server", "laptop", "stranger"):
        zmq.auth.create_certificates(keys, name)
    (allowed / "laptop.key").write_bytes((keys / "laptop.key").read_bytes())
    return keys, allowed


def pair(keys, name):
    return zmq.auth.load_certificate(keys / f"{name}.key_secret")


def curve_server(api_server, keys, handlers):
    key_dir, allowed = keys
    return api_server(handlers, curve_secret_key_file=str(key_dir / "server.key_secret"),
                      curve_allow_dir=str(allowed), pub_endpoint="tcp://0.0.0.0:*", cmd_endpoint="tcp://0.0.0.0:*")


def test_allowed_key_gets_replies_other_keys_and_plain_clients_get_nothing(api_server, recorder, keys, caplog):
    server = curve_server(api_server, keys, recorder.handlers("status"))
    server_public = pair(keys[0], "server")[0]
    local = server.cmd.replace("0.0.0.0", "127.0.0.1")
    with ApiClient(local, server_key=server_public, client_keys=pair(keys[0], "laptop")) as laptop:
        assert laptop.request("status")["ok"]
    with caplog.at_level("WARNING", logger="robotd.api"):
        with ApiClient(local, server_key=server_public, client_keys=pair(keys[0], "stranger")) as stranger:
            assert stranger.request("status", timeout_s=1.5) is None
        with ApiClient(local) as plain:
            assert plain.request("status", timeout_s=1.5) is None
    assert len(recorder.requests) == 1
    stranger_public = pair(keys[0], "stranger")[0].decode()
    assert any(stranger_public in record.getMessage() and "denied" in record.getMessage() for record in caplog.records)
    counters = server.counters()
    assert counters["denied"] >= 1
    assert wait_until(lambda: server.counters()["handshake_failures"] >= 2)  # the stranger and the plain client


def test_subscribers_need_an_allowed_key_too(api_server, keys):
    server = curve_server(api_server, keys, {})
    server_public = pair(keys[0], "server")[0]
    local = server.pub.replace("0.0.0.0", "127.0.0.1")
    subscribers = {}
    for name in ("laptop", "stranger"):
        sub = zmq.Context.instance().socket(zmq.SUB)
        sub.linger = 0
        sub.curve_serverkey = server_public
        sub.curve_publickey, sub.curve_secretkey = pair(keys[0], name)
        sub.subscribe(b"")
        sub.connect(local)
        subscribers[name] = sub
    publish = lambda: server.server.publish("event", {"t_s": 0.0, "kind": "hello", "detail": ""})  # noqa: E731
    assert wait_until(lambda: server.call(publish) or subscribers["laptop"].poll(0))
    for _ in range(20):
        server.call(publish)
    assert not subscribers["stranger"].poll(500)
    for sub in subscribers.values():
        sub.close()


def test_public_bind_without_curve_is_refused_at_start():
    server = ApiServer(ApiSection(pub_endpoint="tcp://127.0.0.1:*", cmd_endpoint="tcp://*:*"), {})
    with pytest.raises(ConfigError, match=r"api.cmd_endpoint tcp://\*:\* is reachable from other machines"):
        asyncio.run(server.start())


@pytest.mark.parametrize("which, words", [("secret", "api.curve_secret_key_file .*missing.key_secret: no such file"),
                                          ("public", "holds no secret key"),
                                          ("allow", "api.curve_allow_dir .*no-such-dir: no such directory")])
def test_unreadable_curve_files_are_config_errors_naming_the_key(keys, tmp_path, which, words):
    key_dir, allowed = keys
    secret = {"secret": tmp_path / "missing.key_secret", "public": key_dir / "server.key"}.get(
        which, key_dir / "server.key_secret")
    allow = tmp_path / "no-such-dir" if which == "allow" else allowed
    server = ApiServer(ApiSection(pub_endpoint="tcp://127.0.0.1:*", cmd_endpoint="tcp://127.0.0.1:*",
                                  curve_secret_key_file=str(secret), curve_allow_dir=str(allow)), {})

    async def start_and_close():
        try:
            await server.start()
        finally:
            await server.close()

    with pytest.raises(ConfigError, match=words):
        asyncio.run(start_and_close())


def test_ipc_sockets_are_created_in_a_private_directory_and_open_to_the_group(api_server, recorder, tmp_path):
    run = tmp_path / "run" / "robotd"
    server = api_server(recorder.handlers("status"), pub_endpoint=f"ipc://{run}/pub.sock",
                        cmd_endpoint=f"ipc://{run}/cmd.sock")
    assert server.endpoints == (f"ipc://{run}/pub.sock", f"ipc://{run}/cmd.sock")
    assert stat.S_IMODE(os.stat(run / "cmd.sock").st_mode) == 0o660
    with ApiClient(server.cmd) as client:
        assert client.request("status")["ok"]


def test_sim_binds_free_loopback_ports(api_server, recorder):
    server = api_server(recorder.handlers("status"), sim=True, pub_endpoint="ipc:///nonexistent/pub.sock")
    assert all(endpoint.startswith("tcp://127.0.0.1:") for endpoint in server.endpoints)
    with ApiClient(server.cmd) as client:
        assert client.request("status")["ok"]


def _start_and_close(server: ApiServer):
    async def run():
        try:
            return await server.start()
        finally:
            await server.close()
    return asyncio.run(run())


def test_endpoints_that_cannot_be_bound_are_config_errors_naming_the_key(api_server, tmp_path):
    taken = api_server({})
    busy = ApiServer(ApiSection(pub_endpoint="tcp://127.0.0.1:*", cmd_endpoint=taken.cmd), {})
    with pytest.raises(ConfigError, match=rf"api.cmd_endpoint {taken.cmd}: cannot bind: .*another robotd running"):
        _start_and_close(busy)
    too_long = f"ipc://{tmp_path}/{'x' * 120}.sock"
    with pytest.raises(ConfigError, match="api.pub_endpoint ipc://.*: cannot bind"):
        _start_and_close(ApiServer(ApiSection(pub_endpoint=too_long, cmd_endpoint="tcp://127.0.0.1:*"), {}))


def test_ipv6_loopback(api_server, recorder):
    server = api_server(recorder.handlers("status"), cmd_endpoint="tcp://[::1]:*", pub_endpoint="tcp://[::1]:*")
    assert server.cmd.startswith("tcp://[::1]:")
    with ApiClient(server.cmd) as client:
        assert client.request("status")["ok"]


def test_an_empty_allow_list_is_warned_about(api_server, keys, tmp_path, caplog):
    (tmp_path / "empty").mkdir()
    with caplog.at_level("WARNING", logger="robotd.api"):
        api_server({}, curve_secret_key_file=str(keys[0] / "server.key_secret"), curve_allow_dir=str(tmp_path / "empty"))
    assert any("holds no client keys" in record.getMessage() for record in caplog.records)
