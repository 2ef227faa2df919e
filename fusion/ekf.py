"""The visual measurement: model, Bayesian validity test and the Kalman update (no clocks, no I/O).

Vision measures ``z = [yaw_rad, lateral_m]`` with covariance ``R`` (2x2). Because the vanishing
points of +x and -x coincide, it reports yaw modulo 180 deg and the lateral position as if the
robot faced +x. With the state ``x`` of :mod:`fusion.model`, the measurement model is therefore

    facing +x  (cos yaw >= 0):  h(x) = [yaw,            y],  H = [e_yaw,  e_y]
    facing -x  (cos yaw <  0):  h(x) = [wrap(yaw - pi), -y], H = [e_yaw, -e_y]

and the branch is chosen from the prior. The innovation ``nu = z - h(x)`` has its yaw wrapped to
[-pi, pi), and ``S = H P H^T + R``. A measurement without a lateral position (NaN) uses the yaw
row alone.

Bayesian test (method notes section 5): H0, the measurement is valid, ``nu ~ N(0, S)`` with prior
probability ``p0``; H1, an outlier, uniform over a validation volume ``V`` (yaw range x lateral
range; the yaw range alone for a yaw-only measurement).
``P(H0 | z) = p0 N(nu; 0, S) / (p0 N(nu; 0, S) + (1 - p0) / V)``; the update is applied
when it exceeds the acceptance threshold. That is a Mahalanobis gate whose threshold adapts to |S|.

The update uses the Joseph form, ``P = (I - K H) P (I - K H)^T + K R K^T``, which keeps P
symmetric positive definite under round-off.

Correlated vision errors (``GateParams.scene_share`` s > 0): the filter's state then has the scene
error ``b`` (:mod:`fusion.model`, unitless, stationary variance 1) and the measurement is
``z = h(x) + M b + w`` with ``M = sqrt(s) chol(R)``: the scene's share of this frame's covariance,
held over the frames that see it, and ``w`` the frame's own error, covariance ``(1 - s) R`` in the
test and ``(update_scale - s) R`` in the update. H gains the columns M and the prediction ``M b``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robotd.vision.jit import njit_cached

from .model import B_YAW, FILTER_SIZE, STATE_SIZE, YAW, Y
from .model import wrap_angle as wrap

_njit = njit_cached()


@dataclass(frozen=True)
class GateParams:
    """Settings of the Bayesian validity test.

    Attributes
    ----------
    valid_probability : float
        Prior probability p0 that a visual estimate is valid, in (0, 1).
    accept_probability : float
        Posterior P(H0 | z) above which the measurement is applied, in (0, 1).
    yaw_range_rad, lateral_range_m : float
        Extent of the outlier hypothesis in each measured component; the validation volume V is
        their product (only the yaw range for a yaw-only measurement).
    update_covariance_scale : float
        Factor (>= 1) on R in the update only, not in the test: a frame is tested against its own
        error, but weighed by the information it adds to a stream whose errors are correlated.
    scene_share : float
        Share (in [0, 1)) of each frame's covariance R that is the scene's error, held over frames
        (the filter's scene-error states); the rest is white. 0: independent errors.
    """

    valid_probability: float = 0.9
    accept_probability: float = 0.5
    yaw_range_rad: float = math.pi
    lateral_range_m: float = 2.0
    update_covariance_scale: float = 1.0
    scene_share: float = 0.0

    def volume(self, with_lateral: bool) -> float:
        """V for a [yaw, lateral] measurement, or a yaw-only one."""
        return self.yaw_range_rad * (self.lateral_range_m if with_lateral else 1.0)


@dataclass(frozen=True)
class UpdateResult:
    """What the test decided for one measurement.

    Attributes
    ----------
    accepted : bool
        Whether the update was applied.
    probability : float
        P(H0 | z), the posterior probability that the measurement is valid.
    innovation : ndarray, shape (2,)
        ``[yaw_rad, lateral_m]``, the measurement minus its prediction (yaw wrapped).
    facing_back : bool
        Whether the prior had the robot facing -x (the folded branch).
    """

    accepted: bool
    probability: float
    innovation: np.ndarray
    facing_back: bool


def is_facing_back(yaw_rad: float) -> bool:
    """True when a robot at this yaw faces down the corridor's -x axis (|yaw| > 90 deg)."""
    return math.cos(yaw_rad) < 0.0


def fold(state: np.ndarray, cov: np.ndarray) -> tuple[float, float, np.ndarray]:
    """The state's yaw and lateral position as vision measures them, with their covariance.

    Parameters
    ----------
    state : ndarray, shape (6,)
    cov : ndarray, shape (6, 6)

    Returns
    -------
    yaw_rad, lateral_m : float
        Yaw relative to the +x axis modulo 180 deg, in [-pi/2, pi/2]; lateral position as if
        facing +x (``-y`` when facing back).
    cov : ndarray, shape (2, 2)
        ``[yaw, lateral]`` covariance, rad^2 / m^2.
    """
    back = is_facing_back(state[YAW])
    H = measurement_jacobian(back)
    z = measurement_prediction(state, back)
    return z[0], z[1], H @ cov @ H.T


def measurement_prediction(state: np.ndarray, facing_back: bool) -> np.ndarray:
    """h(x) for the chosen branch, shape (2,)."""
    if facing_back:
        return np.array([wrap(state[YAW] - math.pi), -state[Y]])
    return np.array([state[YAW], state[Y]])


def measurement_jacobian(facing_back: bool) -> np.ndarray:
    """H = dh/dx for the chosen branch, shape (2, 6)."""
    H = np.zeros((2, STATE_SIZE))
    H[0, YAW] = 1.0
    H[1, Y] = -1.0 if facing_back else 1.0
    return H


@_njit
def _cholesky_solve(S, n, b0, b1):
    """(x, log det S) for S x = b with S (n, n), n in {1, 2}, symmetric positive definite.

    Through the Cholesky factor: stable for tiny or huge S (no determinant formed).
    """
    l11 = math.sqrt(S[0, 0])
    if n == 1:
        return b0 / S[0, 0], 0.0, 2.0 * math.log(l11)
    l21 = S[1, 0] / l11
    l22 = math.sqrt(S[1, 1] - l21 * l21)
    y0 = b0 / l11                       # forward substitution, L y = b
    y1 = (b1 - l21 * y0) / l22
    x1 = y1 / l22                       # back substitution, L^T x = y
    x0 = (y0 - l21 * x1) / l11
    return x0, x1, 2.0 * (math.log(l11) + math.log(l22))


@_njit
def validity_probability(innovation, S, valid_probability, outlier_volume):
    """P(H0 | z) for an innovation ``nu`` (n,) with covariance ``S`` (n, n), n in {1, 2}; in logs.

    ``outlier_volume`` is V in the units of the measurement (rad, or rad * m).
    """
    n = innovation.shape[0]
    nu1 = innovation[1] if n == 2 else 0.0
    x0, x1, log_det = _cholesky_solve(S, n, innovation[0], nu1)
    d2 = innovation[0] * x0 + nu1 * x1
    log_valid = (math.log(valid_probability) - 0.5 * d2 - 0.5 * n * math.log(2.0 * math.pi)
                 - 0.5 * log_det)
    log_outlier = math.log(1.0 - valid_probability) - math.log(outlier_volume)
    # p = 1 / (1 + exp(log_outlier - log_valid)), written so neither branch overflows
    diff = log_outlier - log_valid
    if diff > 0.0:
        e = math.exp(-diff)
        return e / (1.0 + e)
    return 1.0 / (1.0 + math.exp(diff))


@_njit
def _scene_columns(R, n, share):
    """Columns of H on the scene error (n, 2): sqrt(share) x the Cholesky factor of R (lower).

    The scene error is unitless (unit stationary variance), so this turns it into the measured
    units of this frame: ``share`` of the frame's covariance R is the scene's, held over frames.
    """
    M = np.zeros((n, 2))
    root = math.sqrt(share)
    l11 = math.sqrt(R[0, 0])
    M[0, 0] = root * l11
    if n == 2:
        l21 = R[1, 0] / l11
        M[1, 0] = root * l21
        M[1, 1] = root * math.sqrt(R[1, 1] - l21 * l21)
    return M


@_njit
def _innovation_covariance(cov, R_white, n, signs, M, share):
    """S = H P H^T + R_white (n, n) for H = [e_yaw; +-e_y] on the pose and M on the scene error."""
    columns = (YAW, Y)
    S = np.empty((n, n))
    for a in range(n):
        for b in range(n):
            S[a, b] = signs[a] * signs[b] * cov[columns[a], columns[b]] + R_white[a, b]
    if share > 0.0:
        for a in range(n):
            for b in range(n):
                acc = 0.0
                for j in range(2):
                    acc += signs[a] * cov[columns[a], B_YAW + j] * M[b, j]
                    acc += M[a, j] * cov[B_YAW + j, columns[b]] * signs[b]
                    for k in range(2):
                        acc += M[a, j] * cov[B_YAW + j, B_YAW + k] * M[b, k]
                S[a, b] += acc
    return S


@_njit
def _gated_update(state, cov, z, R, valid_probability, accept_probability, volume_with_lateral,
                  volume_yaw_only, innovation, update_scale, share):
    """The compiled body of :func:`gated_update`; writes ``innovation`` (2,), returns
    (accepted, probability, facing_back). H has one nonzero per row on the pose (yaw; +-y), so
    H P H^T and P H^T are entries and columns of P, plus the scene-error columns M (share > 0).
    The test uses R, the update ``update_scale`` x R; of each, ``share`` x R is the scene's."""
    size = state.shape[0]
    back = math.cos(state[YAW]) < 0.0
    sign = -1.0 if back else 1.0
    innovation[0] = wrap(z[0] - (wrap(state[YAW] - math.pi) if back else state[YAW]))
    innovation[1] = z[1] - sign * state[Y]
    n = 1 if math.isnan(z[1]) else 2
    columns = (YAW, Y)
    signs = (1.0, sign)
    M = _scene_columns(R, n, share)
    if share > 0.0:       # the prediction includes the scene error the filter has learnt
        for a in range(n):
            innovation[a] -= M[a, 0] * state[B_YAW] + M[a, 1] * state[B_YAW + 1]
    S = _innovation_covariance(cov, R * (1.0 - share) if share > 0.0 else R, n, signs, M, share)
    nu = innovation[:n]
    probability = validity_probability(nu, S, valid_probability,
                                       volume_with_lateral if n == 2 else volume_yaw_only)
    if not probability > accept_probability:
        return False, probability, back
    if update_scale != 1.0 or share > 0.0:
        R = R * (update_scale - share)      # the white part; the scene's share x R stays in M
        S = _innovation_covariance(cov, R, n, signs, M, share)
    # K = P H^T S^-1, row by row (S symmetric)
    K = np.zeros((size, 2))
    for i in range(size):
        p0 = cov[i, YAW]
        p1 = sign * cov[i, Y] if n == 2 else 0.0
        if share > 0.0:
            for j in range(2):
                p0 += cov[i, B_YAW + j] * M[0, j]
                if n == 2:
                    p1 += cov[i, B_YAW + j] * M[1, j]
        K[i, 0], K[i, 1], _ = _cholesky_solve(S, n, p0, p1)
    for i in range(size):
        state[i] += K[i, 0] * nu[0] + (K[i, 1] * nu[1] if n == 2 else 0.0)
    state[YAW] = wrap(state[YAW])
    # Joseph form: P = (I - K H) P (I - K H)^T + K R K^T
    A = np.eye(size)
    for i in range(size):
        A[i, columns[0]] -= K[i, 0]
        if n == 2:
            A[i, columns[1]] -= sign * K[i, 1]
        if share > 0.0:
            for j in range(2):
                for a in range(n):
                    A[i, B_YAW + j] -= K[i, a] * M[a, j]
    AP = np.zeros((size, size))       # loops: numba's matmul would need scipy's BLAS
    for i in range(size):
        for k in range(size):
            for j in range(size):
                AP[i, j] += A[i, k] * cov[k, j]
    new_cov = np.zeros((size, size))
    for i in range(size):
        for j in range(size):
            acc = 0.0
            for k in range(size):
                acc += AP[i, k] * A[j, k]
            for a in range(n):
                for b in range(n):
                    acc += K[i, a] * R[a, b] * K[j, b]
            new_cov[i, j] = acc
    for i in range(size):
        for j in range(size):
            cov[i, j] = 0.5 * (new_cov[i, j] + new_cov[j, i])
    return True, probability, back


def gated_update(state: np.ndarray, cov: np.ndarray, z: np.ndarray, R: np.ndarray,
                 gate: GateParams) -> UpdateResult:
    """Test a visual measurement and, if valid, apply it to ``state`` and ``cov`` in place.

    Parameters
    ----------
    state : ndarray, shape (n,)
        The filter's state (n = FILTER_SIZE), or the published one (n = STATE_SIZE) when
        ``gate.scene_share`` is 0.
    cov : ndarray, shape (n, n)
    z : ndarray, shape (2,)
        Measured ``[yaw_rad, lateral_m]`` (folded, as vision reports it); a NaN lateral makes it a
        yaw-only measurement.
    R : ndarray, shape (2, 2)
        Its covariance, symmetric positive definite (only ``R[0, 0]`` is used when yaw-only).
    gate : GateParams
    """
    if gate.scene_share > 0.0 and state.shape[0] < FILTER_SIZE:
        raise ValueError(f"a scene share needs the filter's {FILTER_SIZE}-element state, got {state.shape[0]}")
    innovation = np.empty(2)
    accepted, probability, back = _gated_update(
        state, cov, z, R, gate.valid_probability, gate.accept_probability, gate.volume(True),
        gate.volume(False), innovation, gate.update_covariance_scale, gate.scene_share)
    return UpdateResult(accepted, probability, innovation, back)
