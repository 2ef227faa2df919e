"""Match corridor-parallel lines to the four corner lines and measure the lateral position.

Method (see ``docs/vision-pose.md`` and method-notes section 4). With yaw and pitch from the
vanishing point, the rotation R from the optical to the corridor frame is known. A segment that runs
to the vanishing point is re-drawn through the VP and its midpoint m; the plane it back-projects to
contains the corridor axis, so its trace in the corridor's cross-section (the y-z plane) is the ray
from the camera (y_c, z_c) along (r_y, r_z), the y and z components of r = R K^-1 [m, 1]. A corner
line at (y_i, z_i) lies on that ray:

    n_y (y_i - y_c) + n_z (z_i - z_c) = 0,   n = (-r_z, r_y)

which is the linear plane equation n = R K^T l of the method notes, written for a line through the
VP. The quadrant of (r_y, r_z) names the only corner a segment can be (left/right, floor/ceiling).
With the camera height z_c = h known, each candidate gives its own y_c = y_i - (z_i - h) r_y / r_z.

Impostors (baseboard and door tops, poster edges, ceiling lights, floor tile seams) run to the VP
too and fall in the same quadrants, but each puts the camera somewhere else. Hypotheses are grown
from every candidate: the consensus y_c of all candidates (at most the four corners' worth) within
a gate, scored by the number of corners that agree, their chi-square and the prior. A winner needs
two corners that agree (one is enough when a prior confirms it), no rival hypothesis of nearly the
same score elsewhere, and, with corners on two rays, a camera height solved freely from them that
agrees with the mount.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .camera_model import CameraModel
from .geometry import CORNERS, CameraMount, Corridor, rotation_corridor_from_camera, yaw_pitch_from_vanishing_point
from .line_classes import THROUGH_VP

CORNER_NAMES: tuple[str, ...] = tuple(CORNERS)


@dataclass(frozen=True)
class MatchParams:
    """Tuning of :func:`fit_corners`; every figure has its unit in the name.

    Attributes
    ----------
    pixel_noise_floor_px : float
        Smallest edge-position noise assumed for a segment, pixels (the Hough residual of a
        rendered edge can be near zero while its position still has aliasing error).
    support_correlation : float
        Neighbouring supporting pixels are not independent; the effective number of samples of a
        segment is ``support / support_correlation``.
    lateral_floor_m : float
        Model error added in quadrature to each candidate's lateral estimate, metres
        (edge bias, the corridor's true width against its nominal one).
    gate_sigmas : float
        A candidate agrees with a hypothesis within this many standard deviations.
    min_elevation_rad : float
        Candidates whose cross-section ray is flatter than this are ignored: a line at the
        horizon says nothing about lateral position.
    corner_score : float
        Score of each corner that agrees with a hypothesis (a chi-square unit scale).
    ambiguity_score : float
        A rival hypothesis this close in score that puts the camera elsewhere makes the frame ambiguous.
    ambiguity_distance_m : float
        How far apart two hypotheses must be to count as rivals, metres.
    height_tolerance_m : float
        Allowed difference, beyond three standard deviations, between the camera height solved
        from the corners and the mount's height, metres.
    min_corners_without_prior : int
        Corners that must agree when no prior confirms the hypothesis.
    """

    pixel_noise_floor_px: float = 0.5
    support_correlation: float = 4.0
    lateral_floor_m: float = 0.01
    gate_sigmas: float = 3.0
    min_elevation_rad: float = math.radians(2.0)
    corner_score: float = 10.0
    ambiguity_score: float = 6.0
    ambiguity_distance_m: float = 0.10
    height_tolerance_m: float = 0.05
    min_corners_without_prior: int = 2


@dataclass(frozen=True)
class CornerFit:
    """A lateral measurement from matched corner lines.

    Attributes
    ----------
    lateral_m : float
        Robot (wheel-axle midpoint) y in the corridor frame, left positive, metres.
    camera_lateral_m : float
        The camera's own y, metres.
    cov : ndarray, shape (2, 2)
        Covariance of [yaw_rad, lateral_m], from the VP covariance and each line's uncertainty.
    corners : tuple of str
        Corners used, in :data:`vision.geometry.CORNERS` order.
    line_corner : ndarray, shape (N,), int8
        Index into :data:`CORNER_NAMES` of the corner each input line was matched to, -1 if none.
    chi2 : float
        Chi-square of the lines about the fitted lateral position.
    height_from_corners_m : float or None
        Camera height solved from the corners alone (None with a single corner ray direction).
    """

    lateral_m: float
    camera_lateral_m: float
    cov: np.ndarray
    corners: tuple[str, ...]
    line_corner: np.ndarray
    chi2: float
    height_from_corners_m: float | None


@dataclass(frozen=True)
class NoCornerFit:
    """No trustworthy lateral measurement; ``reason`` says why."""

    reason: str


@dataclass(frozen=True)
class _Candidates:
    """Through-VP segments that could be corners, with their own lateral estimates."""

    index: np.ndarray          # (M,) index into the input lines
    corner: np.ndarray         # (M,) corner index into CORNER_NAMES
    midpoint_px: np.ndarray    # (M, 2)
    normal_px: np.ndarray      # (M, 2) unit normal of the line through the VP and the midpoint
    offset_std_px: np.ndarray  # (M,) std of the midpoint across the line, pixels
    camera_y_m: np.ndarray     # (M,) camera y if this segment were its corner
    gate_std_m: np.ndarray     # (M,) std of camera_y_m, model floor included


def _cross_section_rays(camera: CameraModel, vp_px: np.ndarray, points_px: np.ndarray) -> tuple[float, np.ndarray]:
    """Camera yaw and the (r_y, r_z) cross-section directions of rays through ``points_px``, shape (M, 2)."""
    yaw, pitch = yaw_pitch_from_vanishing_point(camera, float(vp_px[0]), float(vp_px[1]))
    R = rotation_corridor_from_camera(yaw, pitch)
    homogeneous = np.column_stack([points_px, np.ones(len(points_px))])
    rays = (R @ np.linalg.solve(camera.K, homogeneous.T)).T
    return yaw, rays[:, 1:3]


def _camera_y_from_rays(rays: np.ndarray, corner: np.ndarray, corridor: Corridor, height_m: float) -> np.ndarray:
    """Camera y that puts each corner on its ray, given the camera height, metres, shape (M,)."""
    corner_yz = np.array([corridor.corner(CORNER_NAMES[k]) for k in corner]).reshape(-1, 2)
    return corner_yz[:, 0] - (corner_yz[:, 1] - height_m) * rays[:, 0] / rays[:, 1]


def _candidates(lines_px: np.ndarray, support: np.ndarray, residual_px: np.ndarray, classes: np.ndarray,
                vp_px: np.ndarray, camera: CameraModel, corridor: Corridor, height_m: float,
                params: MatchParams) -> _Candidates:
    index = np.flatnonzero(classes == THROUGH_VP)
    lines = lines_px[index]
    mid = (lines[:, :2] + lines[:, 2:]) / 2
    towards = mid - vp_px
    distance = np.linalg.norm(towards, axis=1)
    keep = distance > 1.0
    index, lines, mid, towards, distance = index[keep], lines[keep], mid[keep], towards[keep], distance[keep]
    normal = np.column_stack([-towards[:, 1], towards[:, 0]]) / distance[:, None]
    length = np.hypot(lines[:, 2] - lines[:, 0], lines[:, 3] - lines[:, 1])
    noise_px = np.maximum(residual_px[index], params.pixel_noise_floor_px)
    samples = np.maximum(support[index] / params.support_correlation, 2.0)
    # angle about the VP of a line fitted through it: sigma / (sqrt(n) * rms distance from the VP)
    angle_std = noise_px / (np.sqrt(samples) * np.sqrt(distance**2 + length**2 / 12))
    offset_std = angle_std * distance
    _, rays = _cross_section_rays(camera, vp_px, mid)
    elevation = np.arctan2(np.abs(rays[:, 1]), np.abs(rays[:, 0]))
    corner = np.array([CORNER_NAMES.index(name) for name in
                       (_corner_of_quadrant(ry, rz) for ry, rz in rays)], dtype=np.int64).reshape(-1)
    keep = elevation >= params.min_elevation_rad
    index, corner, mid, normal, offset_std, rays = (index[keep], corner[keep], mid[keep], normal[keep],
                                                     offset_std[keep], rays[keep])
    camera_y = _camera_y_from_rays(rays, corner, corridor, height_m)
    _, shifted = _cross_section_rays(camera, vp_px, mid + normal * offset_std[:, None])
    line_std = np.abs(_camera_y_from_rays(shifted, corner, corridor, height_m) - camera_y)
    gate_std = np.hypot(line_std, params.lateral_floor_m)
    return _Candidates(index, corner, mid, normal, offset_std, camera_y, gate_std)


def _corner_of_quadrant(ray_y: float, ray_z: float) -> str:
    side = "left" if ray_y > 0 else "right"
    level = "ceiling" if ray_z > 0 else "floor"
    return f"{level}_{side}"


@dataclass(frozen=True)
class _Hypothesis:
    members: np.ndarray   # (M,) bool over the candidates
    camera_y_m: float
    chi2: float
    n_corners: int
    score: float


def _grow(candidates: _Candidates, seed: int, prior_camera_y: tuple[float, float] | None,
          params: MatchParams) -> _Hypothesis | None:
    """Consensus of the candidates that agree with the one at ``seed`` (None if the seed drops out)."""
    weights = 1.0 / candidates.gate_std_m**2
    camera_y = candidates.camera_y_m[seed]
    members = np.zeros(len(weights), dtype=bool)
    for _ in range(10):
        new_members = np.abs(candidates.camera_y_m - camera_y) <= params.gate_sigmas * candidates.gate_std_m
        if not new_members[seed]:
            return None
        camera_y = float(np.sum(weights[new_members] * candidates.camera_y_m[new_members])
                         / np.sum(weights[new_members]))
        if np.array_equal(new_members, members):
            break
        members = new_members
    chi2 = float(np.sum(weights[members] * (candidates.camera_y_m[members] - camera_y) ** 2))
    n_corners = len(np.unique(candidates.corner[members]))
    score = params.corner_score * n_corners - chi2
    if prior_camera_y is not None:
        prior_mean, prior_std = prior_camera_y
        spread = 1.0 / math.sqrt(np.sum(weights[members]))
        score -= (camera_y - prior_mean) ** 2 / (prior_std**2 + spread**2)
    return _Hypothesis(members, camera_y, chi2, n_corners, score)


def _best_hypothesis(candidates: _Candidates, prior_camera_y: tuple[float, float] | None,
                     params: MatchParams) -> _Hypothesis | NoCornerFit:
    hypotheses: dict[bytes, _Hypothesis] = {}
    for seed in np.argsort(candidates.gate_std_m):
        if any(h.members[seed] for h in hypotheses.values()):
            continue  # already explained: growing from it again would give the same consensus
        grown = _grow(candidates, int(seed), prior_camera_y, params)
        if grown is not None:
            hypotheses.setdefault(grown.members.tobytes(), grown)
    if not hypotheses:
        return NoCornerFit("no corner line candidates")
    ranked = sorted(hypotheses.values(), key=lambda h: h.score, reverse=True)
    best = ranked[0]
    needed = 1 if prior_camera_y is not None else params.min_corners_without_prior
    if best.n_corners < needed:
        return NoCornerFit(f"only {best.n_corners} corner line(s) agree and no prior confirms them")
    for rival in ranked[1:]:
        if (rival.score >= best.score - params.ambiguity_score
                and abs(rival.camera_y_m - best.camera_y_m) > params.ambiguity_distance_m):
            return NoCornerFit(f"ambiguous corner lines: camera y {best.camera_y_m:+.2f} m or "
                               f"{rival.camera_y_m:+.2f} m fit almost equally well")
    return best


def _height_from_rays(rays: np.ndarray, corner: np.ndarray, weights: np.ndarray, corridor: Corridor
                      ) -> tuple[float, float] | None:
    """Camera (y, z) solved freely from the corner rays; returns (z_m, z_std_m) or None if degenerate.

    ``weights`` are inverse variances of each line's lateral estimate; across the ray the same error
    is that lateral error times |sin(elevation)|.
    """
    normal = np.column_stack([-rays[:, 1], rays[:, 0]]) / np.linalg.norm(rays, axis=1, keepdims=True)
    corner_yz = np.array([corridor.corner(CORNER_NAMES[k]) for k in corner]).reshape(-1, 2)
    w = weights / np.maximum(normal[:, 0] ** 2, 1e-12)
    A = normal * np.sqrt(w)[:, None]
    b = np.sum(normal * corner_yz, axis=1) * np.sqrt(w)
    normal_matrix = A.T @ A
    if len(np.unique(corner)) < 2 or np.linalg.cond(normal_matrix) > 1e8:
        return None
    solution = np.linalg.solve(normal_matrix, A.T @ b)
    cov = np.linalg.inv(normal_matrix)
    return float(solution[1]), float(math.sqrt(cov[1, 1]))


def fit_corners(lines_px: np.ndarray, support: np.ndarray, residual_px: np.ndarray, classes: np.ndarray,
                vp_px: np.ndarray, vp_cov_px2: np.ndarray, camera: CameraModel, mount: CameraMount,
                corridor: Corridor, prior_lateral: tuple[float, float] | None = None,
                params: MatchParams = MatchParams()) -> CornerFit | NoCornerFit:
    """Match segments to the corner lines and measure the robot's lateral position.

    Parameters
    ----------
    lines_px : ndarray, shape (N, 4)
        Undistorted segment end points, pixels of K.
    support : ndarray, shape (N,)
        Supporting edge pixels per segment.
    residual_px : ndarray, shape (N,)
        RMS residual of each segment's supporting pixels, pixels.
    classes : ndarray, shape (N,), int8
        From :func:`vision.line_classes.classify_lines`; only ``THROUGH_VP`` segments are candidates.
    vp_px : ndarray, shape (2,)
        Corridor vanishing point, undistorted pixels of K.
    vp_cov_px2 : ndarray, shape (2, 2)
        Its covariance.
    camera, mount, corridor
        Calibration, camera placement on the robot, corridor cross-section.
    prior_lateral : (mean_m, std_m), optional
        Predicted robot y; used only to choose between hypotheses, never mixed into the result.

    Returns
    -------
    CornerFit or NoCornerFit
    """
    lines_px = np.asarray(lines_px, dtype=np.float64).reshape(-1, 4)
    support = np.asarray(support, dtype=np.float64)
    residual_px = np.asarray(residual_px, dtype=np.float64)
    vp_px = np.asarray(vp_px, dtype=np.float64)
    height = mount.height_m
    if not 0.0 < height < corridor.height_m:
        return NoCornerFit(f"camera height {height:.3f} m is not inside the corridor (0..{corridor.height_m} m)")
    candidates = _candidates(lines_px, support, residual_px, classes, vp_px, camera, corridor, height, params)
    if len(candidates.index) == 0:
        return NoCornerFit("no segments run to the vanishing point away from the horizon")

    yaw_guess, _ = yaw_pitch_from_vanishing_point(camera, float(vp_px[0]), float(vp_px[1]))
    prior_camera_y = None
    if prior_lateral is not None:
        offset = mount.forward_m * math.sin(yaw_guess) + mount.left_m * math.cos(yaw_guess)
        prior_camera_y = (prior_lateral[0] + offset, prior_lateral[1])
    best = _best_hypothesis(candidates, prior_camera_y, params)
    if isinstance(best, NoCornerFit):
        return best

    members = best.members
    corner = candidates.corner[members]
    weights = 1.0 / candidates.gate_std_m[members] ** 2
    mid = candidates.midpoint_px[members]
    normal = candidates.normal_px[members]

    def measure(vp: np.ndarray, shift_px: np.ndarray) -> np.ndarray:
        yaw, rays = _cross_section_rays(camera, vp, mid + normal * shift_px[:, None])
        camera_y = float(np.sum(weights * _camera_y_from_rays(rays, corner, corridor, height)) / np.sum(weights))
        robot_y = camera_y - mount.forward_m * math.sin(yaw) - mount.left_m * math.cos(yaw)
        return np.array([yaw, robot_y])

    zero = np.zeros(len(mid))
    nominal = measure(vp_px, zero)
    # numerical Jacobian of [yaw, y] with respect to the VP and each line's offset across itself
    sigmas = np.concatenate([[1.0, 1.0], candidates.offset_std_px[members]])
    jacobian = np.empty((2, len(sigmas)))
    for column in range(len(sigmas)):
        step = np.zeros(len(sigmas))
        step[column] = 0.5 * sigmas[column]
        plus = measure(vp_px + step[:2], step[2:])
        minus = measure(vp_px - step[:2], -step[2:])
        jacobian[:, column] = (plus - minus) / (2 * step[column])
    input_cov = np.zeros((len(sigmas), len(sigmas)))
    input_cov[:2, :2] = vp_cov_px2
    input_cov[2:, 2:] = np.diag(candidates.offset_std_px[members] ** 2)
    cov = jacobian @ input_cov @ jacobian.T
    # the per-line model floor averages down like independent noise
    cov[1, 1] += float(np.sum(weights**2 * params.lateral_floor_m**2) / np.sum(weights) ** 2)
    dof = len(weights) - 1
    if dof > 0 and best.chi2 > dof:
        cov = cov * (best.chi2 / dof)  # scatter larger than modelled: trust the scatter

    _, rays = _cross_section_rays(camera, vp_px, mid)
    height_fit = _height_from_rays(rays, corner, weights, corridor)
    height_from_corners = None
    if height_fit is not None:
        height_from_corners, height_std = height_fit
        if abs(height_from_corners - height) > params.height_tolerance_m + 3 * height_std:
            return NoCornerFit(f"corner lines put the camera at height {height_from_corners:.3f} m, "
                               f"but it is mounted at {height:.3f} m")

    line_corner = np.full(len(lines_px), -1, dtype=np.int8)
    line_corner[candidates.index[members]] = corner
    used = tuple(name for k, name in enumerate(CORNER_NAMES) if k in set(corner.tolist()))
    return CornerFit(lateral_m=float(nominal[1]), camera_lateral_m=best.camera_y_m, cov=cov, corners=used,
                     line_corner=line_corner, chi2=best.chi2, height_from_corners_m=height_from_corners)
