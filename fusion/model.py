"""Differential-drive process model with odometry parameters: motion, Jacobians, noise.

State ``x`` (shape (6,)): ``[x_m, y_m, yaw_rad, k_r, k_l, k_b]``; the pose of the wheel-axle
midpoint in the corridor frame plus the right/left wheel scale factors and the wheel-base scale
(all nominally 1). ``P`` (shape (6, 6)) is its covariance. The filter carries two more, unpublished
elements (``FILTER_SIZE`` 8): the scene error of vision ``[b_yaw, b_lateral]`` (:mod:`fusion.ekf`),
unitless (in units of the frame's reported standard deviations), a first-order Gauss-Markov
process over the distance the wheels travel: per encoder sample it decays by
``phi = exp(-travel / L)`` (travel = (|ds_R| + |ds_L|) / 2, so turning in place changes the scene
too) and gains ``1 - phi^2`` of variance, so its stationary variance is 1. The pose does not depend
on it (its rows of F are those of the identity times phi).

For one encoder sample with tick increments ``dL, dR`` and ``m = 2 pi r / N`` metres per tick:

    ds_R = k_r m dR,  ds_L = k_l m dL,  b = k_b b_nominal
    ds = (ds_R + ds_L) / 2,  dyaw = (ds_R - ds_L) / b,  mid = yaw + dyaw / 2
    x += ds cos(mid),  y += ds sin(mid),  yaw += dyaw

Covariance: ``P <- F P F^T + G diag(kappa |ds_R|, kappa |ds_L|) G^T + diag(0, 0, 0, q_s, q_s, q_b)``
with ``F = d f / d x`` and ``G = d f / d (ds_R, ds_L)``; the parameter random walk
``q_s = scale_walk |ds|``, ``q_b = base_walk |ds|`` also grows with distance, so a robot standing
still gains no uncertainty at all.

The kernels are compiled with numba through ``vision.jit`` (the project's one numba set-up, which
puts the on-disk cache in a writable place; fusion uses no other part of vision): a Python version
of the same 6x6 propagation costs about ten times as much and the estimator's budget is 10 us per
encoder sample.

Argument order is left before right everywhere (the state keeps its documented order, k_r before
k_l); ``*_delta_ticks`` are increments between two samples, not cumulative counts.
"""

from __future__ import annotations

import math

import numpy as np

from robotd import angles
from robotd.vision.jit import njit_cached

from . import encoder_step
from .encoder_step import STEP_OK

STATE_SIZE = 6
X, Y, YAW, K_R, K_L, K_B = range(STATE_SIZE)
#: The filter's own state: the published six plus vision's scene error (yaw, lateral), unitless.
FILTER_SIZE = 8
B_YAW, B_LATERAL = STATE_SIZE, STATE_SIZE + 1

# Layout of the constants vector the kernels take (see :func:`motion_constants`).
C_METRES_PER_TICK, C_WHEEL_BASE_M, C_WHEEL_NOISE, C_SCALE_WALK, C_BASE_WALK, C_SCENE_DECAY_PER_M = range(6)

_njit = njit_cached()


def motion_constants(wheel_radius_m: float, ticks_per_rev: int, wheel_base_m: float,
                     wheel_noise_m2_per_m: float, scale_walk_per_m: float,
                     base_walk_per_m: float, scene_decay_per_m: float = 0.0) -> np.ndarray:
    """Pack the model's constants for the kernels, shape (6,).

    Parameters
    ----------
    wheel_radius_m, ticks_per_rev, wheel_base_m : nominal odometry parameters.
    wheel_noise_m2_per_m : variance of each wheel's travel per metre that wheel travels (kappa), m^2/m.
    scale_walk_per_m : variance added to k_r and k_l per metre the robot travels, 1/m.
    base_walk_per_m : variance added to k_b per metre the robot travels, 1/m.
    scene_decay_per_m : 1 / L of vision's scene error, 1/m; 0 leaves the scene-error states alone
        (no correlated vision error modelled: they stay at zero with zero covariance).
    """
    return np.array([2.0 * math.pi * wheel_radius_m / ticks_per_rev, wheel_base_m,
                     wheel_noise_m2_per_m, scale_walk_per_m, base_walk_per_m, scene_decay_per_m],
                    dtype=np.float64)


#: :func:`robotd.angles.wrap_angle` (the project's one angle wrap), compiled for the kernels.
wrap_angle = _njit(angles.wrap_angle)
#: :mod:`fusion.encoder_step`'s rule, compiled for :func:`append_run` (the estimator runs the same
#: functions in Python).
_tick_delta = _njit(encoder_step.tick_delta)
_step_problem = _njit(encoder_step.step_problem)


@_njit
def _move(pose, ds_l, ds_r, base):
    """Apply wheel travels ``ds_l, ds_r`` (m) to ``pose[0:3]`` in place; returns (ds, dyaw, cos, sin) of the step."""
    ds = 0.5 * (ds_r + ds_l)
    dyaw = (ds_r - ds_l) / base
    mid = pose[YAW] + 0.5 * dyaw
    c = math.cos(mid)
    s = math.sin(mid)
    pose[X] += ds * c
    pose[Y] += ds * s
    pose[YAW] = wrap_angle(pose[YAW] + dyaw)
    return ds, dyaw, c, s


@_njit
def _decay_scene(state, cov, exponent):
    """The scene error's Gauss-Markov step over ``exponent`` = travel / L, in place (nothing at 0)."""
    if exponent == 0.0:
        return
    phi = math.exp(-exponent)
    for b in (B_YAW, B_LATERAL):
        state[b] *= phi
        for i in range(state.shape[0]):
            cov[i, b] *= phi
            cov[b, i] *= phi
        cov[b, b] += 1.0 - phi * phi


@_njit
def _predict_one(state_in, cov_in, left_delta_ticks, right_delta_ticks, consts, state_out, cov_out):
    """One encoder sample: state and covariance from ``*_in`` into ``*_out`` (may not alias).

    The arrays are (n,) and (n, n): n is FILTER_SIZE in the filter, or STATE_SIZE without the
    scene-error states (``consts[C_SCENE_DECAY_PER_M]`` must then be 0).
    """
    size = state_in.shape[0]
    m = consts[C_METRES_PER_TICK]
    k_r, k_l, k_b = state_in[K_R], state_in[K_L], state_in[K_B]
    a_r = m * right_delta_ticks        # d ds_R / d k_r
    a_l = m * left_delta_ticks         # d ds_L / d k_l
    ds_r = k_r * a_r
    ds_l = k_l * a_l
    base = k_b * consts[C_WHEEL_BASE_M]
    for i in range(size):
        state_out[i] = state_in[i]
    ds, dyaw, c, s = _move(state_out, ds_l, ds_r, base)

    # E = F - I, nonzero only in the three pose rows, columns yaw..k_b.
    # d(mid)/dp = 0.5 d(dyaw)/dp, so each column is (d ds cos - ds s d mid, d ds sin + ds c d mid, d dyaw).
    e = np.zeros((3, STATE_SIZE))
    e[0, YAW] = -ds * s
    e[1, YAW] = ds * c
    d_ds = (0.5 * a_r, 0.5 * a_l, 0.0)
    d_dyaw = (a_r / base, -a_l / base, -dyaw / k_b)
    for j in range(3):
        col = K_R + j
        e[0, col] = d_ds[j] * c - ds * s * 0.5 * d_dyaw[j]
        e[1, col] = d_ds[j] * s + ds * c * 0.5 * d_dyaw[j]
        e[2, col] = d_dyaw[j]

    # tmp = F P (only the pose rows change), then P' = tmp F^T (only the pose columns change).
    for i in range(size):
        for k in range(size):
            cov_out[i, k] = cov_in[i, k]
    for i in range(3):
        for k in range(size):
            acc = 0.0
            for j in range(YAW, STATE_SIZE):
                acc += e[i, j] * cov_in[j, k]
            cov_out[i, k] += acc
    for i in range(size):
        row0 = 0.0
        row1 = 0.0
        row2 = 0.0
        for j in range(YAW, STATE_SIZE):
            t = cov_out[i, j]
            row0 += t * e[0, j]
            row1 += t * e[1, j]
            row2 += t * e[2, j]
        cov_out[i, 0] += row0
        cov_out[i, 1] += row1
        cov_out[i, 2] += row2

    # Wheel-travel noise through G = d pose / d (ds_R, ds_L).
    q_r = consts[C_WHEEL_NOISE] * abs(ds_r)
    q_l = consts[C_WHEEL_NOISE] * abs(ds_l)
    half_turn = 0.5 * ds / base
    g_r = (0.5 * c - s * half_turn, 0.5 * s + c * half_turn, 1.0 / base)
    g_l = (0.5 * c + s * half_turn, 0.5 * s - c * half_turn, -1.0 / base)
    for i in range(3):
        for k in range(3):
            cov_out[i, k] += g_r[i] * q_r * g_r[k] + g_l[i] * q_l * g_l[k]
    travel = abs(ds)
    cov_out[K_R, K_R] += consts[C_SCALE_WALK] * travel
    cov_out[K_L, K_L] += consts[C_SCALE_WALK] * travel
    cov_out[K_B, K_B] += consts[C_BASE_WALK] * travel
    _decay_scene(state_out, cov_out, 0.5 * (abs(ds_r) + abs(ds_l)) * consts[C_SCENE_DECAY_PER_M])

    # Keep P exactly symmetric so round-off never accumulates into an asymmetric matrix.
    for i in range(size):
        for k in range(i + 1, size):
            avg = 0.5 * (cov_out[i, k] + cov_out[k, i])
            cov_out[i, k] = avg
            cov_out[k, i] = avg


@_njit
def propagate(states, covs, increments, start, stop, consts):
    """Predict through buffered encoder samples in place.

    Parameters
    ----------
    states : ndarray, shape (n, FILTER_SIZE) (or (n, STATE_SIZE), see :func:`_predict_one`)
        Row ``i`` becomes the state after sample ``i``, computed from row ``i - 1``.
    covs : ndarray, shape (n, FILTER_SIZE, FILTER_SIZE)
        Likewise for the covariance.
    increments : ndarray, shape (n, 2)
        Tick increments (left, right) of each sample.
    start, stop : int
        Rows ``start .. stop - 1`` are recomputed; ``start >= 1``.
    consts : ndarray, shape (6,)
        From :func:`motion_constants`.
    """
    for i in range(start, stop):
        _predict_one(states[i - 1], covs[i - 1], increments[i, 0], increments[i, 1], consts,
                     states[i], covs[i])


@_njit
def append_step(times, increments, states, covs, index, t_s, left_delta_ticks, right_delta_ticks, consts):
    """Store one encoder sample at row ``index`` and predict into it from row ``index - 1``.

    The single compiled call per sample keeps the estimator within its per-sample budget.
    """
    times[index] = t_s
    increments[index, 0] = left_delta_ticks
    increments[index, 1] = right_delta_ticks
    _predict_one(states[index - 1], covs[index - 1], left_delta_ticks, right_delta_ticks, consts,
                 states[index], covs[index])


@_njit
def dead_reckon(pose, left_delta_ticks, right_delta_ticks, metres_per_tick, wheel_base_m):
    """Odometry-only pose update with nominal parameters, in place; ``pose`` is (x_m, y_m, yaw_rad)."""
    _move(pose, metres_per_tick * left_delta_ticks, metres_per_tick * right_delta_ticks, wheel_base_m)


@_njit
def append_run(times, increments, states, covs, row, row_stop, row_last, t_in, left_in, right_in, start,
               stop, reference, evict_after_s, tick_modulus, max_encoder_gap_s, max_ticks_per_s, slack_ticks,
               consts, odom, odom_out):
    """Store and predict through consecutive encoder samples while each is a plain accepted one.

    The batch form of :func:`append_step` with the estimator's step rule
    (:mod:`fusion.encoder_step`) and :func:`dead_reckon`, for replaying a log: it stops, without
    consuming it, at the first sample that needs the estimator's full per-sample path (one that
    would be rejected) or at row ``row_stop``, and stops after a sample that leaves the history
    something to do (one past ``evict_after_s``, or written to row ``row_last``); every row it
    writes comes from exactly the operations of the per-sample path, bit for bit.

    Parameters
    ----------
    times, increments, states, covs : ndarray
        The history's row arrays; rows ``row .. min(row_stop - 1, row_last)`` may be written, each
        predicted from the one before it.
    t_in : ndarray, shape (n,), float64
        Sample times, seconds.
    left_in, right_in : ndarray, shape (n,), int64
        Cumulative tick counts.
    start, stop : int
        Samples ``start .. stop - 1`` are offered.
    reference : ndarray, shape (3,), float64
        The last accepted sample (t_s, left_ticks, right_ticks) on entry (tick counts below 2**53
        are exact in float64); updated to the last one consumed.
    evict_after_s : float
        A sample later than this is the run's last (the history then evicts rows).
    tick_modulus, max_encoder_gap_s, max_ticks_per_s, slack_ticks
        The fields of :class:`fusion.encoder_step.EncoderLimits` (``tick_modulus`` below 2**53).
    consts : ndarray, shape (6,)
        From :func:`motion_constants`.
    odom : ndarray, shape (3,)
        Odometry-only pose, updated in place.
    odom_out : ndarray, shape (n, 3)
        Row ``i`` receives the odometry-only pose after sample ``i``.

    Returns
    -------
    int
        Number of samples consumed (rows written from ``row`` on).
    """
    metres_per_tick = consts[C_METRES_PER_TICK]
    wheel_base_m = consts[C_WHEEL_BASE_M]
    ref_t = reference[0]
    ref_left = np.int64(reference[1])
    ref_right = np.int64(reference[2])
    i = start
    while i < stop and row < row_stop:
        t_s = t_in[i]
        left = left_in[i]
        right = right_in[i]
        if not math.isfinite(t_s):
            break
        if left < 0 or left >= tick_modulus or right < 0 or right >= tick_modulus:
            break
        d_left = _tick_delta(left, ref_left, tick_modulus)
        d_right = _tick_delta(right, ref_right, tick_modulus)
        if _step_problem(t_s - ref_t, d_left, d_right, max_encoder_gap_s, max_ticks_per_s,
                         slack_ticks) != STEP_OK:
            break
        append_step(times, increments, states, covs, row, t_s, d_left, d_right, consts)
        dead_reckon(odom, d_left, d_right, metres_per_tick, wheel_base_m)
        for k in range(3):
            odom_out[i, k] = odom[k]
        ref_t, ref_left, ref_right = t_s, left, right
        row += 1
        i += 1
        if t_s > evict_after_s or row > row_last:
            break
    reference[0] = ref_t
    reference[1] = ref_left
    reference[2] = ref_right
    return i - start
