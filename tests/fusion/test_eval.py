"""The simulated fusion trial meets the estimator's targets (a short version of tools/eval/fusion.py)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from robotd.drivers.sim.fusion_trial import (
    CONFIDENT_YAW_STD_RAD,
    CONFIDENTLY_WRONG_YAW_RAD,
    REALISTIC_CORRELATED_SHARE,
    REALISTIC_CORRELATION_S,
    REALISTIC_T_DOF,
    REALISTIC_T_SCALE,
    REALISTIC_YAW_STD_RAD,
    STRESS_YAW_STD_RAD,
    RunSpec,
    SceneError,
    chi2_quantile,
    nees_summary,
    realistic_filter_scales,
    reported_covariance,
    scene_filter_config,
    simulate,
    stream_covariance_scale,
    vision_measurement,
    with_vision_error,
    yaw_limit_z,
)
from robotd.fusion.estimator import CAMERA_VISION_ERROR
from robotd.tools.eval import consistency, vision_correlation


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


def test_scene_error_has_the_fitted_tail_and_the_measured_correlation():
    # the realistic vision error: Student-t marginal (York Urban's tail) and share x exp(-dt / tau)
    scene = SceneError(np.random.default_rng(0))
    frame_s = 1.0 / 15.0
    z = np.array([scene.at(k * frame_s)[0] for k in range(60_000)])
    abs_z = np.abs(z)
    assert 0.78 <= np.median(abs_z) <= 0.86          # the fit's median |z| is 0.82 (a Gaussian 0.67)
    assert 0.055 <= np.mean(abs_z > 3.0) <= 0.08      # 6.8 % beyond 3
    assert 0.012 <= np.mean(abs_z > 5.0) <= 0.026     # 1.9 % beyond 5
    centred = z - z.mean()
    for lag in (1, 15, 45):
        rho = np.mean(centred[:-lag] * centred[lag:]) / np.var(z)
        expected = REALISTIC_CORRELATED_SHARE * math.exp(-lag * frame_s / REALISTIC_CORRELATION_S)
        assert abs(rho - expected) < 0.06


def test_stream_scales_keep_the_filter_from_overconfidence_on_realistic_vision():
    # trusting each frame's reported covariance on realistic vision makes the filter overconfident;
    # the per-frame variance and the stream factor (update only) bring it back (the nine-run
    # average of tools/eval/fusion.py --compare is in its band; two runs vary too much for that)
    base = [RunSpec(seed=1, encoder_rate_hz=500.0, vision_rate_hz=15.0, vision_model="realistic"),
            RunSpec(seed=5, encoder_rate_hz=200.0, vision_rate_hz=30.0, vision_model="realistic")]
    as_is = [simulate(spec) for spec in base]
    assert nees_summary(as_is)[0] > 3 * nees_summary(as_is)[2]
    assert max(r.normalised_sq[1] for r in as_is) > 5.0            # the lateral position
    scaled = [simulate(replace(spec, vision_covariance_scale=realistic_filter_scales(spec.vision_rate_hz)[0],
                               vision_update_scale=realistic_filter_scales(spec.vision_rate_hz)[1]))
              for spec in base]
    assert nees_summary(scaled)[0] <= nees_summary(scaled)[2]
    for r in scaled:
        assert r.normalised_sq[1] < 2.0 and r.normalised_sq[2] < 2.0     # lateral, yaw
        assert r.lateral_rms_m <= 0.03 and abs(r.base_error) <= 0.03
        assert r.gross_accepted <= 0.05 * r.gross_rejected        # the test copes with the heavy tail


def test_camera_defaults_keep_the_filter_consistent_on_realistic_vision():
    # the daemon's default (scene-error states, CAMERA_VISION_ERROR) on the realistic model: not
    # overconfident as the filter as-is is, and the lateral / yaw targets hold on these two runs
    base = [RunSpec(seed=1, encoder_rate_hz=500.0, vision_rate_hz=15.0, vision_model="realistic"),
            RunSpec(seed=5, encoder_rate_hz=200.0, vision_rate_hz=30.0, vision_model="realistic")]
    camera = [simulate(with_vision_error(spec, CAMERA_VISION_ERROR)) for spec in base]
    mean_nees, low, high, _ = nees_summary(camera)
    assert low <= mean_nees <= high
    for r in camera:
        assert r.lateral_rms_m <= 0.02 and r.yaw_rms_rad <= math.radians(0.3)
        assert r.gross_accepted == 0


def test_camera_defaults_are_the_moment_matched_realistic_model():
    # CAMERA_VISION_ERROR is scene_filter_config() to two digits, so the daemon runs what the model derives
    derived = scene_filter_config()
    assert set(derived) == set(CAMERA_VISION_ERROR)
    for key, value in CAMERA_VISION_ERROR.items():
        assert abs(value - derived[key]) <= 0.03 * derived[key], key     # two digits


def test_stream_covariance_scale_is_the_variance_of_a_correlated_average():
    # independent frames (no correlated share) need no scale; a fully correlated stream ~ 2 tau rate
    assert stream_covariance_scale(15.0, 2.0, correlated_share=0.0) == 2.0
    assert abs(stream_covariance_scale(15.0, 1.0, 1.0, 2.0) / (2 * 2.0 * 15.0) - 1.0) < 0.01
    # what the test lets through has less variance than the whole Student-t, more than its scale
    assert REALISTIC_T_SCALE**2 < SceneError.accepted_variance() < SceneError.variance()


def test_correlation_fit_recovers_the_scene_model():
    # tools/eval/vision_correlation's estimators, on the realistic model's own errors
    scene = SceneError(np.random.default_rng(1))
    frame_s = 1.0 / 15.0
    errors = [np.array([scene.at(k * frame_s)[1] for k in range(30_000)])]
    rho = {lag: vision_correlation.autocorrelation(errors, lag) for lag in vision_correlation.LAGS_FRAMES}
    share, tau_s = vision_correlation.fit_correlated_share(rho, frame_s)
    assert abs(share - REALISTIC_CORRELATED_SHARE) < 0.08
    assert 0.6 * REALISTIC_CORRELATION_S < tau_s < 1.6 * REALISTIC_CORRELATION_S
    # the Student-t the model uses is the fit of the York Urban figures
    (dof, scale), _ = vision_correlation.fit_student_t(*vision_correlation.YUD_FIGURES)
    assert (dof, round(scale, 2)) == (REALISTIC_T_DOF, REALISTIC_T_SCALE)


def test_correlation_tool_measures_rendered_frames(capsys):
    assert vision_correlation.main(["--seeds", "1", "--duration-s", "3", "--fps", "10"]) == 0
    out = capsys.readouterr().out
    assert "yaw: " in out and "lateral: " in out and "autocorrelation by lag" in out
    assert "fitted by z = 1.07 x Student-t with 3 dof" in out


def test_the_robot_stands_until_the_filter_accepts_an_image():
    # as the daemon's localisation guard holds a goal until then; the run is scored on the driving time
    spec = RunSpec(seed=1, encoder_rate_hz=500.0, vision_rate_hz=15.0, duration_s=20.0)
    waiting, at_once = simulate(spec), simulate(replace(spec, wait_localised=False))
    assert at_once.standing_s == 0.0
    # the first frame is exposed at 1/15 s and arrives 60-80 ms later (unless it is lost or rejected)
    assert 1.0 / 15.0 + 0.06 <= waiting.standing_s <= 0.5
    assert waiting.nees.size == at_once.nees.size == 200          # 20 s of driving at 10 Hz either way
    # driving at once, the first 0.1 s is scored on the 2 deg prior (this seed: 1.7 deg off)
    assert waiting.yaw_rms_rad < at_once.yaw_rms_rad


def test_stress_model_is_the_realistic_error_on_all_images_reported_std():
    # the same normalised errors, reported (and drawn) with all York Urban images' yaw std
    assert reported_covariance("stress")[0, 0] == STRESS_YAW_STD_RAD**2 > reported_covariance("realistic")[0, 0]
    assert reported_covariance("stress")[1, 1] == reported_covariance("realistic")[1, 1]
    pose = (0.0, 0.1, 0.02)
    errors = {}
    for std in (REALISTIC_YAW_STD_RAD, STRESS_YAW_STD_RAD):
        scene = SceneError(np.random.default_rng(4))
        errors[std] = [vision_measurement(pose, np.random.default_rng(k), scene, k / 15.0, std) for k in range(40)]
    for a, b in zip(errors[REALISTIC_YAW_STD_RAD], errors[STRESS_YAW_STD_RAD]):
        if a is not None and abs(a[0] - pose[2]) < 0.01:       # not an outlier
            assert math.isclose((b[0] - pose[2]) / (a[0] - pose[2]), STRESS_YAW_STD_RAD / REALISTIC_YAW_STD_RAD)
            assert b[1] == a[1]


def test_realistic_yaw_errors_stop_where_vision_would_be_confidently_wrong():
    # vision never reports an accepted yaw off by > 2 deg with a std < 0.5 deg (the evaluations' rule)
    assert (CONFIDENTLY_WRONG_YAW_RAD, CONFIDENT_YAW_STD_RAD) == (consistency.WRONG_YAW_RAD,
                                                                 consistency.CONFIDENT_YAW_STD_RAD)
    assert yaw_limit_z(REALISTIC_YAW_STD_RAD) == CONFIDENTLY_WRONG_YAW_RAD / REALISTIC_YAW_STD_RAD   # 8 std devs
    assert yaw_limit_z(math.radians(0.5)) == math.inf
    limit = yaw_limit_z(REALISTIC_YAW_STD_RAD)
    scene = SceneError(np.random.default_rng(2), yaw_limit_z=limit)
    z = np.array([scene.at(k / 30.0) for k in range(60_000)])
    assert np.abs(z[:, 0]).max() <= limit
    assert np.abs(z[:, 1]).max() > limit            # the lateral error keeps the whole tail
    assert 0.78 <= np.median(np.abs(z[:, 0])) <= 0.86 and 0.055 <= np.mean(np.abs(z[:, 0]) > 3.0) <= 0.08
