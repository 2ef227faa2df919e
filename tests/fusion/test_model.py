"""Process model: motion, its Jacobians (against finite differences), noise, and the visual gate."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robotd.fusion.ekf import GateParams, fold, gated_update, validity_probability
from robotd.fusion.model import motion_constants, propagate

WHEEL_RADIUS_M, TICKS, BASE_M = 0.05, 2048, 0.30
M_PER_TICK = 2 * math.pi * WHEEL_RADIUS_M / TICKS


def step(state, cov, left, right, consts):
    """One prediction through the compiled kernel (tick increments left, right); returns the new state and covariance."""
    states = np.array([state, np.zeros(6)], dtype=float)
    covs = np.array([cov, np.zeros((6, 6))], dtype=float)
    increments = np.array([[0.0, 0.0], [left, right]])
    propagate(states, covs, increments, 1, 2, consts)
    return states[1], covs[1]


def test_straight_and_turning_motion():
    consts = motion_constants(WHEEL_RADIUS_M, TICKS, BASE_M, 0.0, 0.0, 0.0)
    state, _ = step([1.0, 2.0, 0.0, 1.0, 1.0, 1.0], np.eye(6), 1000, 1000, consts)
    np.testing.assert_allclose(state, [1.0 + 1000 * M_PER_TICK, 2.0, 0.0, 1, 1, 1], atol=1e-15)
    # spin in place by pi/2: wheels travel +-(b/2)(pi/2)
    ticks = (BASE_M / 2) * (math.pi / 2) / M_PER_TICK
    state, _ = step([0.0, 0.0, 0.0, 1.0, 1.0, 1.0], np.eye(6), -ticks, ticks, consts)
    np.testing.assert_allclose(state[:3], [0.0, 0.0, math.pi / 2], atol=1e-12)
    # a wheel-base scale of 2 halves the turn; a right scale of 1.1 lengthens the right wheel's arc
    state, _ = step([0.0, 0.0, 0.0, 1.0, 1.0, 2.0], np.eye(6), -ticks, ticks, consts)
    assert state[2] == pytest.approx(math.pi / 4)
    state, _ = step([0.0, 0.0, 0.0, 1.1, 1.0, 1.0], np.eye(6), 1000, 1000, consts)
    assert state[2] == pytest.approx(0.1 * 1000 * M_PER_TICK / BASE_M)


def test_yaw_wraps_into_minus_pi_pi():
    consts = motion_constants(WHEEL_RADIUS_M, TICKS, BASE_M, 0.0, 0.0, 0.0)
    ticks = (BASE_M / 2) * 0.2 / M_PER_TICK
    state, _ = step([0.0, 0.0, math.pi - 0.1, 1.0, 1.0, 1.0], np.eye(6), -ticks, ticks, consts)
    assert state[2] == pytest.approx(-math.pi + 0.1)


def numeric_jacobian(fn, x, eps=1e-6):
    x = np.asarray(x, dtype=float)
    columns = []
    for j in range(x.size):
        dx = np.zeros_like(x)
        dx[j] = eps
        columns.append((fn(x + dx) - fn(x - dx)) / (2 * eps))
    return np.column_stack(columns)


def test_covariance_propagation_matches_finite_difference_jacobians():
    rng = np.random.default_rng(7)
    state = np.array([0.3, -0.2, 0.7, 1.02, 0.98, 1.03])
    right, left = 900.0, 600.0
    A = rng.normal(size=(6, 6))
    P = A @ A.T * 1e-3 + np.eye(6) * 1e-4
    no_noise = motion_constants(WHEEL_RADIUS_M, TICKS, BASE_M, 0.0, 0.0, 0.0)
    F = numeric_jacobian(lambda x: step(x, P, left, right, no_noise)[0], state)
    _, P_next = step(state, P, left, right, no_noise)
    np.testing.assert_allclose(P_next, F @ P @ F.T, rtol=1e-7, atol=1e-12)

    kappa, walk_s, walk_b = 1e-3, 1e-5, 2e-5
    noisy = motion_constants(WHEEL_RADIUS_M, TICKS, BASE_M, kappa, walk_s, walk_b)
    _, Q = step(state, np.zeros((6, 6)), left, right, noisy)
    # G: derivative with respect to each wheel's travel = tick derivative / (k * metres per tick)
    G = numeric_jacobian(lambda u: step(state, P, u[1], u[0], no_noise)[0], [right, left], eps=1e-2)  # columns: right, left
    G = G / (np.array([state[3], state[4]]) * M_PER_TICK)
    ds_r, ds_l = state[3] * right * M_PER_TICK, state[4] * left * M_PER_TICK
    expected = G @ np.diag([kappa * ds_r, kappa * ds_l]) @ G.T
    travel = (ds_r + ds_l) / 2
    expected += np.diag([0, 0, 0, walk_s * travel, walk_s * travel, walk_b * travel])
    np.testing.assert_allclose(Q, expected, rtol=1e-6, atol=1e-15)


def test_backwards_driving_gains_the_same_noise_as_forwards():
    consts = motion_constants(WHEEL_RADIUS_M, TICKS, BASE_M, 1e-4, 1e-6, 1e-6)
    state = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]
    _, forward = step(state, np.zeros((6, 6)), 500, 500, consts)
    _, backward = step(state, np.zeros((6, 6)), -500, -500, consts)
    np.testing.assert_allclose(np.diag(backward), np.diag(forward), rtol=1e-12)
    assert forward[0, 0] > 0 and forward[3, 3] > 0


GATE = GateParams(valid_probability=0.9, accept_probability=0.5, yaw_range_rad=math.pi, lateral_range_m=2.0)
R = np.diag([0.005**2, 0.015**2])


def test_validity_probability_is_bayes_rule():
    nu = np.array([0.004, -0.01])
    S = np.diag([0.006**2, 0.02**2])
    density = math.exp(-0.5 * (0.004**2 / 0.006**2 + 0.01**2 / 0.02**2)) / (2 * math.pi * 0.006 * 0.02)
    expected = 0.9 * density / (0.9 * density + 0.1 / (2 * math.pi))
    assert validity_probability(nu, S, 0.9, 2 * math.pi) == pytest.approx(expected, rel=1e-12)
    # far in the tail it falls to zero without overflow
    assert validity_probability(np.array([10.0, 10.0]), S, 0.9, 2 * math.pi) == 0.0


def test_gate_threshold_adapts_to_uncertainty():
    """The same innovation is an outlier for a confident filter and valid for an uncertain one."""
    z = np.array([0.0, 0.1])
    confident_cov = np.diag([1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 1e-4])
    state = np.zeros(6)
    state[3:] = 1.0
    result = gated_update(state.copy(), confident_cov.copy(), z, R, GATE)
    assert not result.accepted and result.probability < 0.5
    uncertain_cov = np.diag([1e-2, 0.1**2, 1e-2, 1e-4, 1e-4, 1e-4])
    s, P = state.copy(), uncertain_cov.copy()
    result = gated_update(s, P, z, R, GATE)
    assert result.accepted and result.probability > 0.5
    assert 0.0 < s[1] < 0.1 and P[1, 1] < uncertain_cov[1, 1]
    assert np.all(np.linalg.eigvalsh(P) > 0)


def test_yaw_innovation_wraps_across_pi():
    state = np.array([0.0, 0.0, math.pi - 0.01, 1.0, 1.0, 1.0])   # facing back
    cov = np.diag([1e-2, 1e-2, 1e-3, 1e-4, 1e-4, 1e-4])
    # vision reports yaw mod 180 deg: wrap(yaw - pi) = -0.01; it measures -0.01 + 0.02 = +0.01,
    # i.e. the robot is at pi + 0.01 = -pi + 0.01
    result = gated_update(state, cov, np.array([0.01, 0.0]), R, GATE)
    assert result.accepted and result.facing_back
    assert result.innovation[0] == pytest.approx(0.02)
    assert abs(state[2]) > math.pi - 0.02           # stayed near +-pi, not pulled through zero


def test_facing_back_measures_minus_y():
    state = np.array([5.0, 0.3, math.pi, 1.0, 1.0, 1.0])
    cov = np.diag([1e-2, 1e-2, 1e-3, 1e-4, 1e-4, 1e-4])
    yaw, lateral, cov2 = fold(state, cov)
    assert yaw == pytest.approx(0.0, abs=1e-12) and lateral == pytest.approx(-0.3)
    # vision says lateral -0.35 as if facing +x: the robot is at y = +0.35
    s = state.copy()
    result = gated_update(s, cov.copy(), np.array([0.0, -0.35]), R, GATE)
    assert result.accepted and s[1] > 0.33


def test_fold_covariance_sign_of_the_correlation_flips_when_facing_back():
    cov = np.diag([1e-2, 1e-2, 1e-3, 1e-4, 1e-4, 1e-4])
    cov[1, 2] = cov[2, 1] = 2e-3
    forward = fold(np.array([0, 0, 0.1, 1, 1, 1.0]), cov)[2]
    back = fold(np.array([0, 0, math.pi - 0.1, 1, 1, 1.0]), cov)[2]
    assert forward[0, 1] == pytest.approx(2e-3) and back[0, 1] == pytest.approx(-2e-3)
    assert back[0, 0] == forward[0, 0] and back[1, 1] == forward[1, 1]


def test_yaw_only_measurement_leaves_lateral_alone():
    state = np.array([0.0, 0.1, 0.02, 1.0, 1.0, 1.0])
    cov = np.diag([1e-2, 1e-2, 1e-3, 1e-4, 1e-4, 1e-4])
    result = gated_update(state, cov, np.array([0.0, np.nan]), R, GATE)
    assert result.accepted and state[2] < 0.002 and state[1] == 0.1


def test_compiled_wrap_angle_gives_the_bits_of_the_python_and_numpy_one():
    # fusion compiles robotd.angles.wrap_angle; tools call it in Python and on arrays: one rule, same bits
    from robotd.angles import wrap_angle
    from robotd.fusion.model import wrap_angle as compiled

    rng = np.random.default_rng(3)
    angles = np.concatenate([rng.uniform(-50.0, 50.0, 2000), [0.0, -0.0, math.pi, -math.pi, 3 * math.pi,
                                                              np.nextafter(math.pi, 0.0), 1e-300, -1e-300]])
    on_array = wrap_angle(angles)
    for angle, expected in zip(angles, on_array):
        assert compiled(float(angle)).hex() == wrap_angle(float(angle)).hex() == float(expected).hex()
        assert -math.pi <= expected <= math.pi
