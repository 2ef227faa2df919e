"""The filter's scene-error states (vision's error held while the same scene is in view).

Checked against the textbook augmented Kalman filter written out with numpy, for the decay over
the wheels' travel and for the update; and that a share of 0 is the plain 6-state filter bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from robotd.fusion.ekf import GateParams, gated_update
from robotd.fusion.estimator import Estimator, FusionConfig
from robotd.fusion.model import B_LATERAL, B_YAW, FILTER_SIZE, STATE_SIZE, YAW, Y, motion_constants, propagate

WHEEL_RADIUS_M, TICKS, BASE_M = 0.05, 2048, 0.30
M_PER_TICK = 2 * math.pi * WHEEL_RADIUS_M / TICKS


def random_filter(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A filter state (8,) and a symmetric positive definite covariance (8, 8) with cross terms."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(FILTER_SIZE, FILTER_SIZE))
    P = A @ A.T * 1e-4 + np.eye(FILTER_SIZE) * 1e-5
    P[B_YAW:, B_YAW:] += np.array([[0.8, 0.1], [0.1, 0.9]])
    return np.array([0.1, 0.2, 0.01, 1.01, 0.99, 1.02, 0.3, -0.2]), P


def test_update_is_the_augmented_kalman_filter():
    state, P = random_filter(1)
    R = np.array([[1e-5, 2e-6], [2e-6, 2e-4]])
    z = np.array([0.012, 0.21])
    share, update_scale = 0.3, 1.5
    s, cov = state.copy(), P.copy()
    result = gated_update(s, cov, z, R, GateParams(update_covariance_scale=update_scale, scene_share=share))
    assert result.accepted
    # z = h(x) + sqrt(share) chol(R) b + w, w ~ N(0, (update_scale - share) R) in the update
    H = np.zeros((2, FILTER_SIZE))
    H[0, YAW], H[1, Y] = 1.0, 1.0
    H[:, B_YAW:] = math.sqrt(share) * np.linalg.cholesky(R)
    R_white = (update_scale - share) * R
    nu = z - np.array([state[YAW], state[Y]]) - H[:, B_YAW:] @ state[B_YAW:]
    np.testing.assert_allclose(result.innovation, nu, rtol=1e-12)
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R_white)
    A = np.eye(FILTER_SIZE) - K @ H
    np.testing.assert_allclose(s, state + K @ nu, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(cov, A @ P @ A.T + K @ R_white @ K.T, rtol=1e-10, atol=1e-15)


def test_scene_error_decays_over_the_wheels_travel():
    state, P = random_filter(2)
    length_m = 0.45
    consts = motion_constants(WHEEL_RADIUS_M, TICKS, BASE_M, 0.0, 0.0, 0.0, 1.0 / length_m)
    right, left = 900, -300                         # travel (|ds_R| + |ds_L|) / 2 with the scales k_r, k_l
    travel_m = 0.5 * (state[3] * right + state[4] * abs(left)) * M_PER_TICK
    phi = math.exp(-travel_m / length_m)
    states, covs = np.array([state, np.zeros(FILTER_SIZE)]), np.array([P, np.zeros_like(P)])
    propagate(states, covs, np.array([[0.0, 0.0], [left, right]]), 1, 2, consts)
    np.testing.assert_allclose(states[1, B_YAW:], phi * state[B_YAW:], rtol=1e-14)
    expected = phi**2 * P[B_YAW:, B_YAW:] + (1.0 - phi**2) * np.eye(2)
    np.testing.assert_allclose(covs[1, B_YAW:, B_YAW:], expected, rtol=1e-12)
    # the pose rows: the motion's Jacobian times the cross terms, times phi (the same as without the scene)
    plain = motion_constants(WHEEL_RADIUS_M, TICKS, BASE_M, 0.0, 0.0, 0.0)
    states6, covs6 = np.array([state[:STATE_SIZE], np.zeros(STATE_SIZE)]), np.array([P[:6, :6], np.zeros((6, 6))])
    propagate(states6, covs6, np.array([[0.0, 0.0], [left, right]]), 1, 2, plain)
    np.testing.assert_array_equal(covs[1, :STATE_SIZE, :STATE_SIZE], covs6[1])
    # at rest nothing decays: the same scene stays in view
    still = np.array([states[1], np.zeros(FILTER_SIZE)]), np.array([covs[1], np.zeros_like(P)])
    propagate(still[0], still[1], np.array([[0.0, 0.0], [0.0, 0.0]]), 1, 2, consts)
    np.testing.assert_array_equal(still[1][1][B_YAW:, B_YAW:], covs[1][B_YAW:, B_YAW:])


def feed(config: FusionConfig, frames: int) -> np.ndarray:
    """The published covariance after standing still with ``frames`` identical measurements."""
    estimator = Estimator(config)
    estimator.add_encoder(0.0, 0, 0)
    R = np.diag([math.radians(0.3) ** 2, 0.015**2])
    for k in range(1, frames + 1):
        estimator.add_encoder(0.01 * k, 0, 0)
        estimator.add_vision(0.01 * k, 0.0, 0.0, R)
    return estimator.estimate.cov


def test_frames_of_one_scene_count_as_one_scene():
    # at rest the scene in view does not change: a hundred frames of it leave the yaw as uncertain
    # as the scene's error, where independent frames would average it down by ten
    share = 0.46
    scene = FusionConfig(vision_correlated_share=share)
    independent = FusionConfig()
    yaw_var_one = feed(scene, 1)[YAW, YAW]
    yaw_var_many = feed(scene, 100)[YAW, YAW]
    assert yaw_var_many > 0.95 * share * math.radians(0.3) ** 2
    assert yaw_var_many < yaw_var_one
    assert feed(independent, 100)[YAW, YAW] < 0.02 * math.radians(0.3) ** 2


def test_no_share_is_the_plain_filter_bit_for_bit():
    # the scene states stay zero with zero covariance: the published state is computed by the same
    # operations as the 6-state kernels (checked against them directly)
    state, P = random_filter(3)
    R = np.array([[2e-5, 0.0], [0.0, 3e-4]])
    z = np.array([0.02, 0.19])
    s8, c8 = state.copy(), P.copy()
    c8[B_YAW:, :] = 0.0
    c8[:, B_YAW:] = 0.0
    s8[B_YAW:] = 0.0
    s6, c6 = s8[:STATE_SIZE].copy(), c8[:STATE_SIZE, :STATE_SIZE].copy()
    gate = GateParams(update_covariance_scale=1.7)
    r8, r6 = gated_update(s8, c8, z, R, gate), gated_update(s6, c6, z, R, gate)
    assert r8.accepted and r6.accepted and r8.probability == r6.probability
    np.testing.assert_array_equal(s8[:STATE_SIZE], s6)
    np.testing.assert_array_equal(c8[:STATE_SIZE, :STATE_SIZE], c6)
    assert not np.any(s8[B_YAW:]) and not np.any(c8[B_YAW:, :]) and not np.any(c8[:, B_LATERAL])
