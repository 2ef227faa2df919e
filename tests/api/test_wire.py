"""robotd.wire: the envelope, per-command argument checks, and where the sockets live by default."""

import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robotd import wire
from robotd.wire import WireError

GOOD_VELOCITY = {"linear_mps": 0.2, "angular_radps": -0.5, "ttl_s": 0.5}


def frame(body) -> bytes:
    return msgpack.packb(body, use_bin_type=True)


def request(cmd="velocity", args=None, **envelope) -> bytes:
    body = {"v": 1, "id": 7, "cmd": cmd, "args": GOOD_VELOCITY if args is None else args}
    body.update(envelope)
    return frame(body)


def test_pack_round_trip_and_numpy_values_become_plain():
    body = {"x_m": np.float64(1.5), "cov": np.eye(2), "name": "pose", "raw": b"\x00\xff"}
    assert wire.unpack(wire.pack(body)) == {"x_m": 1.5, "cov": [[1.0, 0.0], [0.0, 1.0]], "name": "pose",
                                             "raw": b"\x00\xff"}
    with pytest.raises(WireError, match="cannot encode"):
        wire.pack({"bad": object()})


@pytest.mark.parametrize("data", [b"\xc1", b"\x01\x02", b"\x92\x01", b"\x91" * 5000 + b"\x01",
                                  b"\xd4\x05\x00", b""])
def test_garbage_is_a_wire_error_not_a_crash(data):
    with pytest.raises(WireError) as caught:
        wire.parse_request(data, b"c")
    assert caught.value.reason == "garbage"


def test_good_request_is_checked_and_converted():
    parsed = wire.parse_request(request(args={"linear_mps": 1, "angular_radps": 0, "ttl_s": 1}), b"client-1")
    assert parsed == wire.Request(7, "velocity", {"linear_mps": 1.0, "angular_radps": 0.0, "ttl_s": 1.0}, b"client-1")
    assert all(isinstance(value, float) for value in parsed.args.values())
    assert wire.parse_request(frame({"v": 1, "id": "a", "cmd": "status"}), b"c").args == {}  # args may be left out
    pose = wire.parse_request(request("set_pose", {"x_m": 1.0, "y_m": 0.1, "yaw_rad": 0.2, "y_std_m": 0.5}), b"c")
    assert pose.args == {"x_m": 1.0, "y_m": 0.1, "yaw_rad": 0.2, "y_std_m": 0.5}


@pytest.mark.parametrize("data, reason, words", [
    (frame([1, "velocity"]), "envelope", "request must be a map"),
    (frame("status"), "envelope", "request must be a map"),
    (request(v=2), "version", "v must be 1, got 2"),
    (request(v=True), "version", "v must be 1"),
    (frame({"id": 7, "cmd": "status", "args": {}}), "version", "v must be 1, got None"),
    (request(cmd=5), "envelope", "cmd must be a string"),
    (request(args=[1, 2]), "envelope", "args must be a map"),
    (request(extra=1), "envelope", "unknown request field 'extra'"),
    (request("fly"), "unknown_command", "unknown command 'fly'"),
    (request(args={**GOOD_VELOCITY, "speed": 1}), "args", "velocity: unknown argument args.speed"),
    (request(args={"linear_mps": 0.1, "angular_radps": 0.0}), "args", "velocity: args.ttl_s is required"),
    (request(args={**GOOD_VELOCITY, "linear_mps": math.nan}), "args", "args.linear_mps must be finite"),
    (request(args={**GOOD_VELOCITY, "angular_radps": -math.inf}), "args", "args.angular_radps must be finite"),
    (request(args={**GOOD_VELOCITY, "linear_mps": "fast"}), "args", "args.linear_mps must be a number"),
    (request(args={**GOOD_VELOCITY, "linear_mps": True}), "args", "args.linear_mps must be a number"),
    (request(args={**GOOD_VELOCITY, "linear_mps": 2**63}), "args", "args.linear_mps is out of range"),
    (request(args={**GOOD_VELOCITY, "ttl_s": 0}), "args", "args.ttl_s must be > 0 and <= 1, got 0"),
    (request(args={**GOOD_VELOCITY, "ttl_s": 1.5}), "args", "args.ttl_s must be > 0 and <= 1, got 1.5"),
    (request("estop", {"engage": 1}), "args", "estop: args.engage must be true or false"),
    (request("set_pose", {"x_m": 0, "y_m": 0, "yaw_rad": 0, "x_std_m": -1}), "args", "args.x_std_m must be > 0"),
    (request("stop", {"now": True}), "args", "stop: unknown argument args.now (arguments: none)"),
    (request("cancel", {"goal_id": 7}), "args", "cancel: args.goal_id must be a string of 1 to 64 characters"),
    (request("cancel", {"goal_id": ""}), "args", "cancel: args.goal_id must be a string"),
    (request("cancel", {"goal_id": "g" * 65}), "args", "cancel: args.goal_id must be a string"),
    (request("cancel", {"id": "g1"}), "args", "cancel: unknown argument args.id (arguments: goal_id)"),
    (request("goal", [{"task": "wait"}]), "envelope", "args must be a map"),
])
def test_bad_requests_name_the_field(data, reason, words):
    with pytest.raises(WireError) as caught:
        wire.parse_request(data, b"c")
    assert caught.value.reason == reason
    assert words in str(caught.value)
    # the reply carries the id whenever the body was a map with a readable id
    assert caught.value.request_id == (None if words == "request must be a map" else 7)


@pytest.mark.parametrize("bad_id, words", [([1, 2], "id must be nil, a number"), ("x" * 300, "at most 256"),
                                           (math.inf, "id must be finite")])
def test_request_id_is_a_small_scalar(bad_id, words):
    with pytest.raises(WireError, match=words) as caught:
        wire.parse_request(request(id=bad_id), b"c")
    assert caught.value.request_id is None


def test_goal_args_pass_unchecked_to_the_handler_and_cancel_takes_an_optional_id():
    """The wire checks only the envelope of ``goal`` (robotd.navigation.parse_goal checks the task)."""
    mission = {"mission": [{"task": "follow", "lateral_m": 0.3, "to_x_m": "far"}, {"task": "fly"}]}
    assert wire.parse_request(request("goal", mission), b"c").args == mission
    assert wire.parse_request(request("cancel", {}), b"c").args == {}
    assert wire.parse_request(request("cancel", {"goal_id": "g3"}), b"c").args == {"goal_id": "g3"}


def test_replies_and_request_bodies():
    assert wire.reply_ok(3, {"a": 1}) == {"v": 1, "id": 3, "ok": True, "result": {"a": 1}}
    assert wire.reply_error(None, "no") == {"v": 1, "id": None, "ok": False, "error": "no"}
    body = wire.request_body("q", "estop", {"engage": True})
    assert wire.parse_request(wire.pack(body), b"c").args == {"engage": True}


def test_runtime_directory_and_default_endpoints():
    assert str(wire.runtime_directory({"RUNTIME_DIRECTORY": "/run/robotd:/run/other"})) == "/run/robotd"
    assert str(wire.runtime_directory({"XDG_RUNTIME_DIR": "/run/user/1000"})) == "/run/user/1000/robotd"
    assert wire.runtime_directory({}).name.startswith("robotd-")
    assert wire.default_endpoint("cmd", {"RUNTIME_DIRECTORY": "/run/robotd"}) == "ipc:///run/robotd/cmd.sock"
    assert wire.default_endpoint("pub", {"XDG_RUNTIME_DIR": "/r"}) == "ipc:///r/robotd/pub.sock"


@pytest.mark.parametrize("endpoint, loopback", [
    ("ipc:///run/robotd/cmd.sock", True), ("tcp://127.0.0.1:5555", True), ("tcp://127.1.2.3:*", True),
    ("tcp://localhost:5555", True), ("tcp://[::1]:5555", True), ("tcp://0.0.0.0:5555", False),
    ("tcp://*:5555", False), ("tcp://eth0:5555", False), ("tcp://192.168.1.5:5555", False),
    ("tcp://[::]:5555", False), ("pgm://eth0;239.192.1.1:5555", False)])
def test_loopback_endpoints(endpoint, loopback):
    assert wire.is_loopback_endpoint(endpoint) is loopback


@pytest.mark.parametrize("endpoint, problem", [
    ("tcp://127.0.0.1:5555", None), ("tcp://127.0.0.1:*", None), ("ipc:///run/x.sock", None),
    ("ipc://@robotd", None), ("ipc://relative.sock", "ABSOLUTE_PATH"), ("tcp://127.0.0.1", "HOST:PORT"),
    ("tcp://:5555", "HOST:PORT"), ("tcp://h:70000", "HOST:PORT"), ("inproc://x", "tcp://HOST:PORT or ipc://PATH")])
def test_endpoint_syntax(endpoint, problem):
    found = wire.endpoint_problem(endpoint)
    assert (found is None) if problem is None else (problem in found)


@pytest.mark.parametrize("data", [b"\x81\x91\x01\x02", b"\x81\x80\x01", b"\x81\x01\x02"])
def test_map_keys_that_are_not_strings_are_garbage(data):
    with pytest.raises(WireError) as caught:
        wire.parse_request(data, b"c")
    assert caught.value.reason == "garbage"


_plain_values = st.recursive(st.none() | st.booleans() | st.integers(-2**63, 2**64 - 1) | st.floats()
                             | st.text(max_size=8) | st.binary(max_size=8),
                             lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                                         max_size=4), max_leaves=12)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=64))
def test_any_bytes_give_a_request_or_a_wire_error(data):
    try:
        wire.parse_request(data, b"c")
    except WireError:
        pass


@settings(max_examples=300, deadline=None)
@given(st.fixed_dictionaries({}, optional={"v": _plain_values | st.just(1), "id": _plain_values,
                                           "cmd": st.sampled_from(sorted(wire.COMMANDS)) | _plain_values,
                                           "args": st.dictionaries(st.sampled_from(["linear_mps", "angular_radps", "ttl_s",
                                                                                    "engage", "x_m", "y_m", "yaw_rad"]),
                                                                   _plain_values, max_size=4) | _plain_values}))
def test_any_request_shaped_map_gives_a_checked_request_or_a_wire_error(body):
    try:
        request = wire.parse_request(msgpack.packb(body, use_bin_type=True), b"c")
    except WireError as exc:
        assert str(exc)
        return
    if wire.COMMANDS[request.cmd] is wire.FREE_FORM:
        assert isinstance(request.args, dict)
        return
    spec = {arg.name: arg for arg in wire.COMMANDS[request.cmd]}
    assert set(request.args) <= set(spec)
    assert all(math.isfinite(value) for value in request.args.values() if isinstance(value, float))
