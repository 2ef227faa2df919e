"""The simulator's truth stream carries the motor targets and speeds (what the daemon benchmark's
teleop-kill figure is measured on), consistent with the commands the real link sends."""

from __future__ import annotations

import pytest
from polling import WAIT_S, wait_until

from robotd.drivers.mcu.link import LinkConfig, LinkState, McuLink
from robotd.drivers.sim.simulator import Simulator, SimulatorConfig
from robotd.drivers.sim.truth import TruthSample, TruthSubscriber


@pytest.fixture
def simulator():
    with Simulator(SimulatorConfig(camera_enabled=False, camera_endpoint="tcp://127.0.0.1:*")) as sim:
        yield sim


def _next(truth: TruthSubscriber, predicate) -> TruthSample | None:
    """The first truth sample satisfying ``predicate`` within the polling deadline."""
    found: list[TruthSample] = []

    def check() -> bool:
        sample = truth.receive(0.1)
        if sample is not None and predicate(sample):
            found.append(sample)
        return bool(found)
    return found[0] if wait_until(check, WAIT_S) else None


def test_truth_follows_the_commanded_wheels_and_the_stop(simulator):
    truth = TruthSubscriber(simulator.camera_endpoint)
    link = McuLink(simulator.mcu_path, LinkConfig())
    with link:
        assert wait_until(lambda: link.state is LinkState.UP), link.reason
        resting = _next(truth, lambda s: True)
        assert resting is not None and (resting.left_cmd_mps, resting.right_cmd_mps) == (0.0, 0.0)
        link.set_velocity(0.2, -0.1)     # the link ramps its commands up at its acceleration limit
        commanded = _next(truth, lambda s: (s.left_cmd_mps, s.right_cmd_mps) == pytest.approx((0.2, -0.1)))
        assert commanded is not None
        moving = _next(truth, lambda s: s.left_mps > 0.1)
        assert moving is not None and moving.right_mps < 0.0
        link.set_velocity(0.0, 0.0)
        stopped = _next(truth, lambda s: s.left_cmd_mps == 0.0)
        assert stopped is not None and stopped.right_cmd_mps == 0.0
        assert _next(truth, lambda s: (s.left_mps, s.right_mps) == (0.0, 0.0)) is not None
    truth.close()
