"""The safety arbiter's rules, on an explicit clock (pure logic: no daemon needed)."""

from __future__ import annotations

import pytest

from robotd.config import SafetySection
from robotd.safety import MotionRefused, Safety, StopCause

SECTION = SafetySection(max_linear_mps=0.5, max_angular_radps=1.0, max_accel_mps2=1.0, odometry_stale_s=0.25,
                        health_bound_s=0.5, max_lateral_std_m=0.1, max_yaw_std_deg=5.0, max_blind_distance_m=3.0)
A, B = b"client-a", b"client-b"


def _safety() -> Safety:
    safety = Safety(SECTION, wheel_base_m=0.3)
    safety.set_health(0.0, None, None)
    safety.tick(0.0)
    return safety


def _causes(safety: Safety) -> list[StopCause]:
    return [event.cause for event in safety.take_events()]


def test_ttl_lapse_stops_at_the_first_tick_after_it():
    safety = _safety()
    safety.velocity(A, 0.2, 0.0, 0.5, now_s=0.0)
    assert safety.tick(0.4) != (0.0, 0.0)
    assert safety.tick(0.49) != (0.0, 0.0)
    assert safety.tick(0.5) == (0.0, 0.0)
    assert _causes(safety) == [StopCause.TTL_LAPSED]
    assert safety.status(0.5)["stop_cause"] == "teleop_ttl_lapsed"


def test_first_holder_keeps_control_until_ttl_or_stop():
    safety = _safety()
    safety.velocity(A, 0.2, 0.0, 1.0, now_s=0.0)
    with pytest.raises(MotionRefused, match="held by another client"):
        safety.velocity(B, -0.2, 0.0, 1.0, now_s=0.5)
    safety.velocity(A, 0.1, 0.0, 1.0, now_s=0.6)           # the holder renews
    safety.velocity(B, -0.2, 0.0, 1.0, now_s=1.7)           # A's TTL lapsed
    with pytest.raises(MotionRefused):
        safety.velocity(A, 0.2, 0.0, 1.0, now_s=1.8)
    safety.stop(1.9)                                        # any client's stop releases
    safety.velocity(A, 0.2, 0.0, 1.0, now_s=2.0)


def test_speed_and_acceleration_limits():
    safety = _safety()
    applied = safety.velocity(A, 3.0, -5.0, 1.0, now_s=0.0)
    assert (applied["linear_mps"], applied["angular_radps"], applied["clipped"]) == (0.5, -1.0, True)
    left, right = safety.tick(0.1)                          # 1 m/s^2 for 0.1 s: at most 0.1 m/s per wheel
    assert left == pytest.approx(0.1) and right == pytest.approx(0.1)
    left, right = safety.tick(0.9)                          # target: 0.5 -+ 1.0 * 0.15
    assert left == pytest.approx(0.65) and right == pytest.approx(0.35)


def test_link_and_odometry_problems_stop_and_refuse_until_cleared():
    safety = _safety()
    safety.velocity(A, 0.2, 0.0, 1.0, now_s=0.0)
    safety.tick(0.1)
    safety.set_health(0.2, "MCU link down: unplugged", None)
    assert safety.tick(0.2) == (0.0, 0.0)
    with pytest.raises(MotionRefused, match="unplugged"):
        safety.velocity(A, 0.2, 0.0, 1.0, now_s=0.3)
    safety.set_health(0.4, None, "odometry stale: no encoder sample for 0.30 s")
    with pytest.raises(MotionRefused, match="odometry stale"):
        safety.velocity(A, 0.2, 0.0, 1.0, now_s=0.5)
    safety.set_health(0.6, None, None)
    safety.velocity(A, 0.2, 0.0, 1.0, now_s=0.7)
    safety.tick(0.8)
    safety.set_health(0.9, None, "odometry stale: no encoder sample for 0.30 s")
    assert safety.tick(0.9) == (0.0, 0.0)
    assert _causes(safety) == [StopCause.LINK_DOWN, StopCause.ODOMETRY_STALE]
    assert safety.status(1.0)["stopped_because"].startswith("odometry stale")


def test_a_problem_while_at_rest_is_shown_but_stops_nothing():
    safety = Safety(SECTION, wheel_base_m=0.3)
    safety.set_health(0.0, "MCU link connecting", None)
    assert safety.tick(0.0) == (0.0, 0.0)
    assert _causes(safety) == []
    status = safety.status(0.1)
    assert status["stopped_because"] == "MCU link connecting" and status["stop_cause"] is None
    safety.set_health(0.2, None, None)
    assert safety.status(0.3)["stopped_because"] == "not commanded yet"


def test_estop_refuses_until_released_and_release_does_not_move():
    safety = _safety()
    safety.velocity(A, 0.2, 0.0, 1.0, now_s=0.0)
    safety.estop(True, 0.1)
    assert safety.tick(0.1) == (0.0, 0.0)
    with pytest.raises(MotionRefused, match="e-stop"):
        safety.velocity(B, 0.2, 0.0, 1.0, now_s=0.2)
    safety.estop(False, 0.3)
    assert safety.tick(0.4) == (0.0, 0.0)
    safety.velocity(B, 0.2, 0.0, 1.0, now_s=0.5)
    assert _causes(safety) == [StopCause.ESTOP]


def test_shutdown_stops_for_good():
    safety = _safety()
    safety.velocity(A, 0.2, 0.0, 1.0, now_s=0.0)
    safety.shutdown(0.1)
    assert safety.tick(0.1) == (0.0, 0.0)
    with pytest.raises(MotionRefused, match="shutting down"):
        safety.velocity(A, 0.2, 0.0, 1.0, now_s=0.2)


def test_goal_commands_reach_the_wheels_through_the_limits_and_ramp():
    safety = _safety()
    assert safety.goal_refusal(0.0) is None
    safety.start_goal()
    assert safety.tick(0.05) == (0.0, 0.0)                  # zero until the navigator commands
    safety.goal_command(3.0, 0.0)                           # clipped to 0.5 m/s, then ramped at 1 m/s^2
    left, right = safety.tick(0.15)
    assert left == pytest.approx(0.1) and right == pytest.approx(0.1)
    assert safety.tick(2.0) == pytest.approx((0.5, 0.5))
    assert safety.status(2.0)["doing"] == "goal"
    safety.end_goal()                                       # reached: zero at once, no stop event
    assert safety.tick(2.1) == (0.0, 0.0)
    safety.goal_command(0.3, 0.0)                           # a late command of a finished goal moves nothing
    assert safety.tick(2.2) == (0.0, 0.0)
    assert _causes(safety) == [] and safety.counters["goals_started"] == 1


def test_goal_refused_while_blocked_or_teleop_held_and_teleop_preempts_it():
    safety = _safety()
    safety.velocity(A, 0.2, 0.0, 0.5, now_s=0.0)
    assert "teleop is held by client" in safety.goal_refusal(0.1)
    assert safety.goal_refusal(0.6) is None                 # its TTL lapsed: the goal takes over without a stop
    safety.start_goal()
    safety.goal_command(0.2, 0.0)
    assert safety.tick(0.7) != (0.0, 0.0) and _causes(safety) == []
    safety.velocity(B, 0.0, 0.5, 0.5, now_s=0.8)            # teleop preempts the goal
    assert not safety.goal_running and safety.status(0.8)["doing"] == "teleop"
    safety.estop(True, 0.9)
    assert "e-stop engaged" in safety.goal_refusal(1.0)
    safety.estop(False, 1.0)
    safety.set_health(1.1, "MCU link down: unplugged", None)
    assert "unplugged" in safety.goal_refusal(1.2)


@pytest.mark.parametrize("stop", [
    lambda s: s.set_health(1.0, "MCU link down: unplugged", None),
    lambda s: s.set_health(1.0, None, "odometry stale: no encoder sample for 0.30 s"),
    lambda s: s.stop(1.0), lambda s: s.estop(True, 1.0), lambda s: s.shutdown(1.0),
    lambda s: s.stop_goal(1.0, StopCause.VISION_ABSENT, "3.1 m driven without an accepted image")])
def test_every_stop_ends_a_goal_with_an_event_even_at_rest(stop):
    safety = _safety()
    safety.start_goal()                                     # e.g. waiting: commanding zero, still a goal
    safety.tick(0.5)
    stop(safety)
    assert not safety.goal_running and safety.tick(1.0) == (0.0, 0.0)
    assert len(_causes(safety)) == 1
    safety.goal_command(0.3, 0.0)                           # nothing moves until a new goal
    assert safety.tick(1.5) == (0.0, 0.0)
