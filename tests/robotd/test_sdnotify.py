"""robotd.sdnotify against real AF_UNIX datagram sockets, as systemd's end of NOTIFY_SOCKET."""

import os
import subprocess
import sys
import threading
import time

import pytest
from notify_listener import NotifyListener, notify_listener  # noqa: F401 (a fixture)
from polling import wait_until

from robotd.sdnotify import Notifier, NotifyError


@pytest.fixture(params=["path", "abstract"])
def listener(request, tmp_path):
    """The listener on a socket file and on an abstract name (``@...``)."""
    result = NotifyListener(tmp_path if request.param == "path" else None)
    yield result
    result.close()


def test_each_notification_arrives_as_one_datagram(listener):
    notifier = Notifier({"NOTIFY_SOCKET": listener.address})
    assert notifier.enabled
    notifier.ready("link up, camera 30 fps")
    notifier.status("localising")
    notifier.watchdog()
    notifier.extend_timeout(90.5)
    notifier.stopping()
    listener.wait_for("STOPPING")
    assert [message.fields for message in listener.received] == [
        {"READY": "1", "STATUS": "link up, camera 30 fps"},
        {"STATUS": "localising"},
        {"WATCHDOG": "1"},
        {"EXTEND_TIMEOUT_USEC": "90500000"},
        {"STOPPING": "1"},
    ]
    assert all(message.pid == os.getpid() for message in listener.received)
    assert notifier.send_errors == 0


def test_a_status_with_newlines_stays_one_assignment(listener):
    notifier = Notifier({"NOTIFY_SOCKET": listener.address})
    notifier.status("degraded:\ncamera stalled\nREADY=1")
    message = listener.wait_for("STATUS")
    assert message.fields == {"STATUS": "degraded: camera stalled READY=1"}


def test_without_notify_socket_every_call_is_a_no_op():
    notifier = Notifier({})
    assert not notifier.enabled
    assert notifier.watchdog_interval_s is None
    notifier.ready("x")
    notifier.status("x")
    notifier.watchdog()
    notifier.extend_timeout(1.0)
    notifier.stopping()
    assert notifier.send_errors == 0
    assert not Notifier({"NOTIFY_SOCKET": ""}).enabled


def test_a_vanished_listener_is_counted_not_raised(tmp_path):
    listener = NotifyListener(tmp_path)
    notifier = Notifier({"NOTIFY_SOCKET": listener.address})
    listener.close()
    notifier.watchdog()
    notifier.status("still running")
    assert notifier.send_errors == 2


def test_a_full_receive_queue_never_blocks_the_caller(listener):
    """systemd busy and not reading: the pings are dropped and counted, the loop goes on."""
    notifier = Notifier({"NOTIFY_SOCKET": listener.address})
    worker = threading.Thread(target=lambda: [notifier.watchdog() for _ in range(20_000)], daemon=True)
    worker.start()
    worker.join(timeout=60)
    assert not worker.is_alive(), "watchdog() blocked on a full notify socket"
    assert notifier.send_errors > 0


@pytest.mark.parametrize(("environ", "expected_s"), [
    ({"WATCHDOG_USEC": "2000000"}, 2.0),
    ({"WATCHDOG_USEC": "500000", "WATCHDOG_PID": str(os.getpid())}, 0.5),
    ({"WATCHDOG_USEC": "500000", "WATCHDOG_PID": str(os.getpid() + 1)}, None),  # another process's
    ({"WATCHDOG_USEC": ""}, None),
    ({}, None),
])
def test_watchdog_interval_from_the_environment(environ, expected_s):
    assert Notifier(environ).watchdog_interval_s == expected_s


@pytest.mark.parametrize(("environ", "named"), [
    ({"NOTIFY_SOCKET": "run/notify"}, "NOTIFY_SOCKET"),
    ({"NOTIFY_SOCKET": "vsock:2:1234"}, "NOTIFY_SOCKET"),
    ({"NOTIFY_SOCKET": "/" + "x" * 120}, "NOTIFY_SOCKET"),
    ({"WATCHDOG_USEC": "2s"}, "WATCHDOG_USEC"),
    ({"WATCHDOG_USEC": "-5"}, "WATCHDOG_USEC"),
    ({"WATCHDOG_USEC": "100", "WATCHDOG_PID": "me"}, "WATCHDOG_PID"),
])
def test_a_malformed_environment_is_an_error_naming_the_variable(environ, named):
    with pytest.raises(NotifyError, match=named):
        Notifier(environ)


@pytest.mark.parametrize("seconds", [0.0, -1.0, float("nan"), float("inf")])
def test_extend_timeout_refuses_a_meaningless_duration(listener, seconds):
    with pytest.raises(ValueError, match="extend_timeout"):
        Notifier({"NOTIFY_SOCKET": listener.address}).extend_timeout(seconds)


def test_listener_fixture_sees_a_child_process_and_its_pid(notify_listener):  # noqa: F811
    """The helper for the daemon's tests: a message from a child carries the child's pid."""
    code = "from robotd.sdnotify import Notifier; Notifier().ready('child up')"
    child = subprocess.Popen([sys.executable, "-c", code], env=notify_listener.environ())
    assert child.wait(timeout=120) == 0
    message = notify_listener.wait_for("READY")
    assert message.fields["STATUS"] == "child up"
    assert message.pid == child.pid


def test_after_close_calls_are_no_ops(listener):
    notifier = Notifier({"NOTIFY_SOCKET": listener.address})
    notifier.close()
    notifier.watchdog()
    assert not notifier.enabled
    assert notifier.send_errors == 0
    assert listener.poll() == []


def test_listener_measures_how_long_the_pings_stopped(listener):
    """What the daemon's event-loop-stall test asserts with: the longest gap between WATCHDOG=1."""
    notifier = Notifier({"NOTIFY_SOCKET": listener.address})
    start_s = time.monotonic()
    notifier.watchdog()
    listener.wait_for("WATCHDOG")
    time.sleep(0.3)       # a stalled loop: no pings
    notifier.watchdog()
    assert wait_until(lambda: listener.poll() is not None and len(listener.messages("WATCHDOG")) == 2)
    gap_s = listener.longest_gap_s("WATCHDOG", since_s=start_s)
    assert 0.3 <= gap_s < 30.0
