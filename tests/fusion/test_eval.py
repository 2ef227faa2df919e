"""The simulated fusion trial meets the estimator's targets (a short version of tools/eval/fusion.py)."""

from __future__ import annotations

import math

import numpy as np

from robotd.drivers.sim.fusion_trial import RunSpec, chi2_quantile, nees_summary, simulate


def test_chi2_quantile_approximation():
    # reference values of the chi-square distribution
    assert chi2_quantile(0.975, 12) == np.float64(chi2_quantile(0.975, 12))
    assert abs(chi2_quantile(0.975, 12) - 23.337) < 0.05
    assert abs(chi2_quantile(0.025, 36) - 21.336) < 0.05


def test_fused_estimate_meets_targets_where_odometry_drifts():
    # one run turns at 500 Hz with 15 Hz vision, one at 200 Hz with 30 Hz vision
    results = [simulate(RunSpec(seed=1, encoder_rate_hz=500.0, vision_rate_hz=15.0)),
               simulate(RunSpec(seed=5, encoder_rate_hz=200.0, vision_rate_hz=30.0))]
    for r in results:
        assert r.lateral_rms_m <= 0.02
        assert r.yaw_rms_rad <= math.radians(0.3)
        assert r.odom_lateral_rms_m > 5 * r.lateral_rms_m and r.odom_lateral_rms_m > 0.10
        assert r.odom_yaw_rms_rad > math.radians(3.0)
        assert abs(r.base_error) <= 0.01
        assert r.counters["vision_rejected_outlier"] > 0       # the outliers were caught
        assert not math.isnan(r.settle_s["k_b"])
    mean_nees, low, high, inside = nees_summary(results)
    assert low <= mean_nees <= high
    assert inside >= 0.7
