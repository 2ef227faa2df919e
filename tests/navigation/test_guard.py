"""The localisation guard's rules: not localised, uncertain, vision absent, and what resets them."""

from __future__ import annotations

import math

import numpy as np

from robotd.navigation.guard import LocalisationGuard

GOOD = np.diag([0.5 ** 2, 0.02 ** 2, math.radians(1.0) ** 2])   # x is unobservable: its std may be large


def guard(vision_enabled: bool = True, blind_m: float | None = 3.0) -> LocalisationGuard:
    return LocalisationGuard(max_lateral_std_m=0.10, max_yaw_std_rad=math.radians(5.0), max_blind_distance_m=blind_m,
                             max_vision_rejections=3, vision_enabled=vision_enabled)


def drive(g: LocalisationGuard, x0_m: float, x1_m: float, cov=GOOD, step_m: float = 0.01) -> None:
    for x in np.arange(x0_m, x1_m + 1e-9, step_m):
        g.on_pose(float(x), 0.0, cov)


def cause(g: LocalisationGuard) -> str | None:
    problem = g.problem()
    return None if problem is None else problem[0]


def test_not_localised_until_an_image_is_accepted_and_again_after_a_reset():
    g = guard()
    g.on_pose(0.0, 0.0, GOOD)
    assert cause(g) == "not_localised"
    g.on_vision(None)             # no fix in the image: still nothing accepted
    g.on_vision(False)
    assert cause(g) == "not_localised"
    g.on_vision(True)
    assert g.problem() is None
    g.reset()                     # set_pose / filter restart
    assert cause(g) == "not_localised"
    g.on_vision(True)
    assert g.problem() is None


def test_rejections_in_a_row_mean_not_localised_and_an_acceptance_or_none_between_them_differ():
    g = guard()
    g.on_pose(0.0, 0.0, GOOD)
    g.on_vision(True)
    g.on_vision(False)
    g.on_vision(False)
    g.on_vision(None)             # an image without a fix neither counts nor breaks the run
    assert g.problem() is None
    g.on_vision(False)
    assert g.problem() == ("not_localised", "the last 3 vision measurements in a row were rejected by the filter's gate "
                           "(the pose disagrees with what the camera sees)")
    g.on_vision(True)
    assert g.problem() is None


def test_lateral_or_yaw_std_beyond_the_limit_is_uncertain_whatever_x_std():
    g = guard()
    g.on_vision(True)
    g.on_pose(0.0, 0.0, np.diag([100.0, 0.099 ** 2, math.radians(4.9) ** 2]))
    assert g.problem() is None
    g.on_pose(0.0, 0.0, np.diag([0.0, 0.101 ** 2, 0.0]))
    assert g.problem() == ("localisation_uncertain", "lateral std 0.101 m is beyond safety.max_lateral_std_m 0.100")
    g.on_pose(0.0, 0.0, np.diag([0.0, 0.0, math.radians(5.1) ** 2]))
    assert g.problem() == ("localisation_uncertain", "yaw std 5.10 deg is beyond safety.max_yaw_std_deg 5.00")
    g.on_pose(0.0, 0.0, np.diag([0.0, math.nan, 0.0]))       # a broken covariance bounds nothing
    assert cause(g) == "localisation_uncertain"


def test_blind_distance_counts_travel_since_the_last_accepted_image():
    g = guard()
    g.on_vision(True)
    drive(g, 0.0, 2.9)
    assert g.problem() is None
    g.on_vision(False)            # a rejected image is not vision seen
    g.on_vision(None)
    drive(g, 2.9, 3.1)
    problem = g.problem()
    assert problem is not None and problem[0] == "vision_absent"
    assert problem[1].startswith("driven 3.10 m since the last accepted image, beyond safety.max_blind_distance_m 3.00")
    g.on_vision(True)
    assert g.problem() is None
    for _ in range(1000):          # standing (or turning in place) drives no distance
        g.on_pose(3.1, 0.0, GOOD)
    assert g.problem() is None
    drive(g, -3.1, -0.05)          # the first pose jumps 6.2 m: a jump counts as travel too
    assert cause(g) == "vision_absent"


def test_no_blind_limit_and_vision_disabled():
    g = guard(blind_m=None)
    g.on_vision(True)
    drive(g, 0.0, 50.0, step_m=0.1)
    assert g.problem() is None
    odometry_only = guard(vision_enabled=False)
    odometry_only.on_pose(0.0, 0.0, GOOD)
    assert odometry_only.problem() is None         # no image is expected
    drive(odometry_only, 0.0, 10.0)
    assert odometry_only.problem() is None         # blind by choice: that rule is off
    odometry_only.on_pose(10.0, 0.0, np.diag([1.0, 0.2 ** 2, 0.0]))
    assert cause(odometry_only) == "localisation_uncertain"    # the uncertainty rule still holds


def test_status_reports_the_problem_and_the_figures():
    g = guard()
    drive(g, 0.0, 1.0, step_m=0.5)
    status = g.status()
    assert status["problem"] == "not_localised"
    assert status["blind_distance_m"] == 1.0
    assert status["lateral_std_m"] == 0.02
