"""``robotd --sim`` under a stand-in for systemd's notify socket: what Type=notify and the unit expect.

The unit (systemd/robotd.service) relies on this order: STATUS= and EXTEND_TIMEOUT_USEC= while the
kernels warm up (so a cold compile on a Pi outlasts TimeoutStartSec=), then READY=1 with a STATUS=
line, WATCHDOG=1 pings while healthy, and STOPPING=1 at SIGTERM followed by exit 0; and, for
NotifyAccess=main, every message from the daemon's own process, none from its simulator child.
"""

from __future__ import annotations

import pytest
from daemon.robotd_harness import Robotd
from notify_listener import NotifyListener

pytestmark = pytest.mark.daemon

WATCHDOG_USEC = 2_000_000


def test_notifications_follow_the_life_of_the_daemon(tmp_path):
    listener = NotifyListener(tmp_path)
    robotd = Robotd(tmp_path, env=listener.environ(watchdog_usec=WATCHDOG_USEC))
    try:
        robotd.start()
        ready = listener.wait_for("READY", "1", timeout_s=60)
        assert ready.fields.get("STATUS"), "READY=1 without a STATUS= line"
        before_ready = listener.received[:listener.received.index(ready)]
        assert any("EXTEND_TIMEOUT_USEC" in m.fields for m in before_ready), "no EXTEND_TIMEOUT_USEC= before READY=1"
        assert any("STATUS" in m.fields for m in before_ready), "no STATUS= while starting"
        assert all(int(m.fields["EXTEND_TIMEOUT_USEC"]) > 0 for m in listener.messages("EXTEND_TIMEOUT_USEC"))
        listener.wait_for("WATCHDOG", "1", timeout_s=30)
        assert robotd.stop() == 0
        listener.wait_for("STOPPING", "1", timeout_s=5)
    finally:
        robotd.stop()
        listener.close()
    pids = {m.pid for m in listener.received}
    assert pids == {robotd.process.pid}, f"notifications from {pids}, the daemon is {robotd.process.pid}"
