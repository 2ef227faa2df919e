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
too and fall in the same quadrants, but each puts the camera somewhere else. Baseboard tops are
modelled: a line along both walls at one unknown height b, so a baseboard-top row
y_c + b r_y / r_z = y_i + h r_y / r_z is linear in (y_c, b) too. Hypotheses are grown from every
candidate and every left/right pair of lower lines: the consensus (y_c, b) of all candidates within
a gate, scored by the corners and baseboard sides that agree, the segments explained, their
chi-square and the prior. A winner needs lines that check each other (lines on both walls with a
degree of freedom left, a baseboard pair of plausible height, or one wall's floor corner with the
baseboard top above it while no through-VP segment reaches past the VP, which no corridor line can,
and the corner reaches farther along the corridor than a doorway, whose recessed leaf's foot looks alike;
a wall whose only such lines are pieces of floor line no longer than a doorway - a recessed leaf's foot,
a floor seam's piece - checks no other wall's), no
rival of nearly the same score elsewhere whose own lines check each other (any rival, when the
winner rests on one wall), and, with corners on two rays, a camera height solved freely from them
that agrees with the mount. A rival too near to make the frame ambiguous widens the lateral variance
by its offset at its odds, even within the lines' own model error when it puts other lines in place
of some of the winner's. A baseboard shows the same edges on both walls (one band of one
material: a hypothesis that puts a lower line longer than a doorway on a wall inside that band is
contradicted, a recessed leaf's foot imaging there spans one doorway), and a segment above the
camera no longer than a door head or light fitting is no ceiling corner. A lower segment that a
floor line across the corridor crosses in the image is on the floor itself (the floor inside the
corridor images to one side of a wall's foot and baseboard top).
Corners on the two walls that a small VP error keeps apart (the matching gate leaves the VP's error
out; a pitch error moves the walls' camera y in opposite senses) are matched again at the VP shift
they and the VP covariance support, when only one such pair of lines longer than a doorway joins.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .camera_model import CameraModel
from .corridor_kernels import (
    candidate_geometry,
    crossed_by_floor_lines,
    floor_seam_ends,
    grow_hypotheses,
    hypothesis_seeds,
    inner_floor_rows,
    inside_baseboard_band,
    lateral_at_vps,
    line_noise_variance,
    propagate_vp_cov,
    rank_hypotheses,
    seams_outside,
    solve_height,
    solve_rows,
)
from .geometry import CORNERS, CameraMount, Corridor, rotation_corridor_from_camera, yaw_pitch_from_vanishing_point
from .line_classes import THROUGH_VP, TRANSVERSE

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
        Model error added in quadrature to each candidate's lateral estimate when matching (its
        weight and gate), metres (edge bias, the corridor's true width against its nominal one).
    lateral_model_std_m : float
        The same model error in the reported covariance, per line (it averages over lines like
        independent noise), metres: the real corridor's cross-section and corner edges against
        the nominal ones; also what keeps the [yaw, lateral] covariance from being nearly singular.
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
    baseboard_height_range_m : (float, float)
        Heights a baseboard top (a line along both walls at one unknown height, below the camera)
        may have, metres.
    baseboard_side_score : float
        Share of ``corner_score`` a wall's baseboard top earns (its height is fitted, so it says less).
    max_baseboard_seeds_per_side : int
        Best-fitting lower lines per side paired into baseboard hypotheses.
    accept_two_with_prior : bool
        Accept a corner and one baseboard top (an exact, unchecked fit) when a prior is given.
        Off: on a degraded 320x240 frame this let through a VP 2.8 deg off.
    prior_gate_sigmas : float
        Lines that do not check each other (one wall's) are accepted when they agree with a prior to
        within this many combined standard deviations...
    max_unchecked_error_m : float
        ...and that gate, in metres, is no wider than this: only then does agreeing with the prior
        rule out an impostor that puts the camera far off (a converged filter's prior, not a guess).
    max_unchecked_yaw_error_rad : float
        Such a fit also needs the VP's yaw to agree with the prior's within ``prior_gate_sigmas``,
        a gate no wider than this (one line cannot reveal a VP a few degrees off; checked by
        :class:`vision.pipeline.VisionPipeline`, which has the prior's yaw).
    seam_outside_score : float
        Penalty for each transverse floor segment a hypothesis puts partly beyond a wall, and for
        each lower line longer than a doorway it puts on a wall inside the baseboard's band.
    seam_end_error_px : float
        Pixel error of a transverse segment's end, for the tolerance of that test.
    seam_tolerance_m : float
        Least tolerance of that test, metres.
    max_recess_m : float
        How far a floor line may reach beyond a wall plane into a recessed doorway, metres; only a
        transverse segment reaching farther contradicts a hypothesis (a door's foot line lies wholly
        inside its recess and must not count against the true camera position).
    check_std_m : float
        A corner or baseboard side checks a hypothesis only if one of its lines gives the camera's
        y to within this standard deviation, metres.
    seed_resolution_m : float
        Seeds closer than this (camera y and baseboard height) start one hypothesis.
    min_wall_clearance_m : float
        Hypotheses that put the camera closer than this to a wall are impossible (the robot's body).
    segment_score : float
        Score of each segment a hypothesis explains (at most ``max_segments_per_line`` per corner or
        baseboard), so the hypothesis that explains more of the image wins a tie.
    max_segments_per_line : int
        Pieces of one broken line that count separately.
    accept_baseboard_pair : bool
        Accept the two baseboard tops alone: the fit is exact (the baseboard height absorbs any
        error) and only the height's plausible range checks it. (A corner with one baseboard top
        is not accepted: the pair is nearly parallel in the image and hides a VP error.)
    max_fitting_length_m : float
        Longest a door head, poster edge or ceiling light fitting can seem along the corridor when
        taken for a ceiling corner, metres: a door leaf and its frame ~1.1 m, stretched by
        (H - h) / (z - h) <= ~1.7 when its head at z ~2 m is put at the ceiling's height H;
        fluorescent fittings 0.6-1.5 m. A segment above the camera spanning no more is not taken
        for a ceiling corner (a corner runs the whole corridor).
    max_doorway_m : float
        Widest a doorway can be along the corridor, metres (a single leaf 0.8-1.0 m, an accessible
        opening 1.2 m). A door leaf's foot behind the wall plane, in its recess, is a floor line
        against an upright surface as a wall's floor corner is, and runs only across the doorway:
        one wall's corner and baseboard top, checked by nothing else, need a floor corner of that wall
        reaching farther along the corridor than this, and a wall whose only well-measured lines are
        floor corner pieces spanning no more checks no other wall's lines (a floor seam's piece passes
        for a corner as well).
    """

    pixel_noise_floor_px: float = 0.5
    support_correlation: float = 4.0
    lateral_floor_m: float = 0.015
    lateral_model_std_m: float = 0.015
    gate_sigmas: float = 3.0
    min_elevation_rad: float = math.radians(2.0)
    corner_score: float = 10.0
    ambiguity_score: float = 6.0
    ambiguity_distance_m: float = 0.10
    height_tolerance_m: float = 0.05
    baseboard_height_range_m: tuple[float, float] = (0.04, 0.20)
    baseboard_side_score: float = 0.7
    max_baseboard_seeds_per_side: int = 8
    accept_two_with_prior: bool = False
    prior_gate_sigmas: float = 2.5
    max_unchecked_error_m: float = 0.12
    max_unchecked_yaw_error_rad: float = math.radians(1.5)
    seam_outside_score: float = 5.0
    seam_end_error_px: float = 3.0
    seam_tolerance_m: float = 0.05
    max_recess_m: float = 0.30
    check_std_m: float = 0.04
    seed_resolution_m: float = 0.005
    min_wall_clearance_m: float = 0.08
    segment_score: float = 1.0
    max_segments_per_line: int = 3
    accept_baseboard_pair: bool = True
    max_fitting_length_m: float = 2.0
    max_doorway_m: float = 1.2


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
        Corners used, in :data:`vision.geometry.CORNERS` order (baseboard tops are not corners;
        see ``baseboard_lines``).
    line_corner : ndarray, shape (N,), int8
        Index into :data:`CORNER_NAMES` of the corner each input line was matched to, -1 if none.
    baseboard_lines : ndarray, shape (K,), int
        Indices of the input lines used as baseboard tops.
    baseboard_height_m : float or None
        Fitted baseboard height when baseboard tops were used.
    chi2 : float
        Chi-square of the lines about the fitted lateral position.
    height_from_corners_m : float or None
        Camera height solved from the corners alone (None with a single corner ray direction).
    relies_on_prior : bool
        The lines do not check each other (one wall's); they were accepted because they agree with
        a tight prior, and the yaw must agree with it too.
    """

    lateral_m: float
    camera_lateral_m: float
    cov: np.ndarray
    corners: tuple[str, ...]
    line_corner: np.ndarray
    baseboard_lines: np.ndarray
    baseboard_height_m: float | None
    chi2: float
    height_from_corners_m: float | None
    relies_on_prior: bool = False


@dataclass(frozen=True)
class NoCornerFit:
    """No trustworthy lateral measurement; ``reason`` says why."""

    reason: str


class _TooFewChecks(NoCornerFit):
    """The best hypothesis's lines agree but too few of them check each other (one wall's lines)."""


@dataclass(frozen=True)
class _Candidates:
    """Through-VP segments that could be corners (or baseboard tops), with their geometry."""

    index: np.ndarray          # (M,) index into the input lines
    corner: np.ndarray         # (M,) corner index into CORNER_NAMES (from the quadrant)
    wall_y_m: np.ndarray       # (M,) y of that corner's wall
    corner_z_m: np.ndarray     # (M,) z of that corner
    midpoint_px: np.ndarray    # (M, 2)
    cot: np.ndarray            # (M,) r_y / r_z of the cross-section ray
    cot_std: np.ndarray        # (M,) its standard deviation
    along_m: np.ndarray        # (M, 2) distance along the corridor of its near and far end, at its corner's height
    half_width_m: float        # half the corridor's width
    # a through-VP segment reaches past the VP (its ends on both sides of it): no line along the
    # corridor can (its image ends at the VP), so the VP may rest on a vertical or transverse edge
    vp_straddled: bool

    @property
    def lower(self) -> np.ndarray:
        """Segments below the horizon: floor corners, or the tops of baseboards."""
        return self.corner_z_m == 0.0

    def without(self, dropped: np.ndarray) -> _Candidates:
        """These candidates but those where ``dropped`` (M,) bool is set."""
        kept = ~dropped
        return _Candidates(self.index[kept], self.corner[kept], self.wall_y_m[kept], self.corner_z_m[kept],
                           self.midpoint_px[kept], self.cot[kept], self.cot_std[kept], self.along_m[kept], self.half_width_m,
                           self.vp_straddled)

    def corner_std(self, height_m: float, floor_m: float) -> np.ndarray:
        return np.hypot(np.abs(self.corner_z_m - height_m) * self.cot_std, floor_m)

    def baseboard_std(self, height_m: float, baseboard_m: float, floor_m: float) -> np.ndarray:
        return np.hypot(abs(height_m - baseboard_m) * self.cot_std, floor_m)


def _to_corridor(camera: CameraModel, vp_px: np.ndarray) -> tuple[float, np.ndarray]:
    """Camera yaw and R K^-1, shape (3, 3): pixel [u, v, 1] -> ray (r_x, r_y, r_z) in the corridor frame."""
    yaw, pitch = yaw_pitch_from_vanishing_point(camera, float(vp_px[0]), float(vp_px[1]))
    return yaw, rotation_corridor_from_camera(yaw, pitch) @ camera.K_inv


def _candidates(lines_px: np.ndarray, support: np.ndarray, residual_px: np.ndarray, classes: np.ndarray,
                vp_px: np.ndarray, to_corridor: np.ndarray, corridor: Corridor, height_m: float, params: MatchParams
                ) -> _Candidates:
    """The through-VP segments that can be corners or baseboard tops (``to_corridor``: R K^-1, (3, 3))."""
    index, corner, wall_y, corner_z, mid, cot, cot_std, along, straddled = candidate_geometry(
        lines_px, support, residual_px, np.ascontiguousarray(classes), THROUGH_VP, float(vp_px[0]), float(vp_px[1]),
        to_corridor, corridor.width_m / 2, corridor.height_m, height_m, params.pixel_noise_floor_px,
        params.support_correlation, params.min_elevation_rad, params.max_fitting_length_m, params.seam_end_error_px)
    return _Candidates(index, corner, wall_y, corner_z, mid, cot, cot_std, along, corridor.width_m / 2, bool(straddled))


@dataclass(frozen=True)
class _Hypothesis:
    corners: np.ndarray     # (M,) bool: candidate is its quadrant's corner
    baseboards: np.ndarray  # (M,) bool: candidate is a baseboard top
    camera_y_m: float
    baseboard_m: float | None
    chi2: float
    n_corners: int
    score: float
    relies_on_prior: bool = False
    rival_spread_m: float = 0.0   # offset of a rival too near to make the frame ambiguous, that fits as well


@dataclass(frozen=True)
class _FloorSeams:
    """Ends of transverse segments below the horizon (floor seams, the end wall's foot).

    Such a segment lies on the floor and runs across it, so it cannot reach beyond a wall: a
    hypothesis that puts one of its ends outside the corridor is contradicted by the image.
    """

    offset_m: np.ndarray     # (K, 2) floor y of each end relative to the camera's y
    tolerance_m: np.ndarray  # (K, 2) how far beyond the wall an end may seem to be (pixel error)
    half_width_m: float
    max_recess_m: float      # how far a floor line may reach into a doorway recess
    ambiguity_distance_m: float  # MatchParams.ambiguity_distance_m

    @classmethod
    def from_lines(cls, lines_px: np.ndarray, to_corridor: np.ndarray, vp_cov_px2: np.ndarray, height_m: float,
                   corridor: Corridor, params: MatchParams) -> _FloorSeams | None:
        """From the transverse segments ``lines_px`` (K, 4); ``to_corridor``: R K^-1, (3, 3)."""
        offset, tolerance = floor_seam_ends(np.ascontiguousarray(lines_px), to_corridor[1:3], height_m,
                                            params.seam_end_error_px,
                                            params.gate_sigmas * math.sqrt(max(float(vp_cov_px2[1, 1]), 0.0)),
                                            params.seam_tolerance_m)
        if len(offset) == 0:
            return None
        return cls(offset, tolerance, corridor.width_m / 2, params.max_recess_m, params.ambiguity_distance_m)

    def touch_both_walls(self, camera_y_m: float) -> bool:
        """Whether some segment ends at the left wall and some at the right, camera at ``camera_y_m``.

        Seams running wall to wall confirm the camera's y independently of the corner lines.
        """
        floor_y = camera_y_m + self.offset_m
        # an end placed only to within more than the distance between rival hypotheses tells them
        # apart from none (a far end's floor position grows with the horizon's error)
        sharp = self.tolerance_m <= self.ambiguity_distance_m
        left = sharp & (np.abs(floor_y - self.half_width_m) <= self.tolerance_m)
        right = sharp & (np.abs(floor_y + self.half_width_m) <= self.tolerance_m)
        return bool(left.any() and right.any())

    def outside(self, camera_y_m: np.ndarray) -> np.ndarray:
        """Per camera y (H,): the number of segments with an end beyond a wall, farther than a
        doorway recess, if the camera were there, shape (H,) int."""
        return seams_outside(np.ascontiguousarray(camera_y_m, dtype=np.float64), self.offset_m, self.tolerance_m,
                             self.half_width_m + self.max_recess_m)


def _best_hypothesis(candidates: _Candidates, corner_std: np.ndarray, height_m: float,
                     prior_camera_y: tuple[float, float] | None, params: MatchParams,
                     floor_seams: _FloorSeams | None = None,
                     vp: tuple[CameraModel, np.ndarray, np.ndarray] | None = None) -> _Hypothesis | NoCornerFit:
    """The best-scoring hypothesis, if its lines check each other and no rival fits almost as well
    elsewhere (``corner_std`` (M,): each candidate's camera-y std taken as its corner, metres; ``vp``:
    the camera, the VP (2,) and its covariance (2, 2), for the baseboard band's test)."""
    low, high = params.baseboard_height_range_m
    seed_y, seed_b = hypothesis_seeds(np.argsort(candidates.cot_std), candidates.wall_y_m, candidates.corner_z_m,
                                      candidates.cot, height_m, params.max_baseboard_seeds_per_side, low, high,
                                      params.seed_resolution_m)
    prior_mean, prior_std = prior_camera_y if prior_camera_y is not None else (math.nan, math.nan)
    valid, corners, boards, camera_y, baseboard, chi2, n_corners, _, score = grow_hypotheses(
        seed_y, seed_b, candidates.wall_y_m, candidates.corner_z_m,
        candidates.corner, candidates.cot, candidates.cot_std, height_m, params.lateral_floor_m, params.gate_sigmas,
        low, high, params.corner_score, params.baseboard_side_score, params.segment_score,
        params.max_segments_per_line, prior_mean, prior_std)
    if floor_seams is not None:
        score = score - params.seam_outside_score * floor_seams.outside(camera_y)
    if vp is not None:
        score = score - params.seam_outside_score * _inside_baseboard_band(candidates, corners | boards, camera_y,
                                                                           baseboard, height_m, vp, params)
    ranked = rank_hypotheses(valid, corners, boards, camera_y, score,
                             candidates.half_width_m - params.min_wall_clearance_m)
    if len(ranked) == 0:
        return NoCornerFit("no consistent corner lines")

    def hypothesis(k: int) -> _Hypothesis:
        return _Hypothesis(corners[k], boards[k], float(camera_y[k]), None if math.isnan(baseboard[k]) else float(baseboard[k]),
                           float(chi2[k]), int(n_corners[k]), float(score[k]))

    best, elements, checks, verdict = _verify(candidates, hypothesis(ranked[0]), corner_std, height_m, prior_camera_y,
                                              params, floor_seams)
    if verdict is not None:
        return _TooFewChecks(verdict)
    spread = 0.0
    near = params.gate_sigmas * params.lateral_floor_m
    # one wall's lines are checked by nothing else: a rival there counts once it is farther than
    # the lines' own model error explains (a seam a few cm inside the corner fits as well)
    distance = near if checks == _ONE_WALL else params.ambiguity_distance_m
    scores, ys = score.tolist(), camera_y.tolist()
    nested = None   # per hypothesis: its lines are a subset or a superset of the best's
    for k in ranked[1:].tolist():
        if scores[k] < best.score - params.ambiguity_score:
            break   # ranked by score: none after it comes nearer
        offset = abs(ys[k] - best.camera_y_m)
        if offset <= near:
            # within the lines' own model error: the same lines found from another seed, unless the
            # rival explains the image with other lines in their place (a recessed leaf's foot for
            # one wall's baseboard top), which fits as well and puts the camera elsewhere
            if nested is None:
                used = corners | boards
                nested = (~np.any(used & ~used[ranked[0]], axis=1) | ~np.any(used[ranked[0]] & ~used, axis=1)).tolist()
            if not nested[k]:
                odds = math.exp(-(best.score - scores[k]) / 2)
                spread = max(spread, offset * math.sqrt(odds / (1 + odds)))
            continue
        rival = hypothesis(k)
        # A rival whose lines do not check each other fits by construction (as many unknowns as
        # lines) and makes the frame ambiguous only against a best that fits as exactly: against one
        # wall's lines (a floor seam taken for the corner, the true corner for the baseboard top),
        # and against a baseboard pair when it has as many elements (a floor corner and the other
        # wall's baseboard top also solve as a pair).
        if checks == _ONE_WALL:
            ambiguous = True
        else:
            _, rival_elements, _, rival_verdict = _verify(candidates, rival, corner_std, height_m, prior_camera_y, params,
                                                          floor_seams)
            ambiguous = rival_verdict is None or (checks == _EXACT_PAIR and rival_elements >= elements)
        if ambiguous and offset <= distance:
            # nearer than makes the frame ambiguous, but it fits almost as well: the score being a
            # log-likelihood on the chi-square scale, the rival's odds are exp(-difference / 2), and
            # its offset with that weight is part of the lateral variance
            odds = math.exp(-(best.score - scores[k]) / 2)
            spread = max(spread, offset * math.sqrt(odds / (1 + odds)))
        elif ambiguous:
            return NoCornerFit(f"ambiguous corner lines: camera y {best.camera_y_m:+.2f} m or "
                               f"{rival.camera_y_m:+.2f} m fit almost equally well")
    return replace(best, rival_spread_m=spread) if spread > 0 else best


def _inside_baseboard_band(candidates: _Candidates, members: np.ndarray, camera_y_m: np.ndarray,
                           baseboard_m: np.ndarray, height_m: float, vp: tuple[CameraModel, np.ndarray, np.ndarray],
                           params: MatchParams) -> np.ndarray:
    """Per hypothesis (H,): the lower lines, not its members and reaching farther along the corridor
    than a doorway, that it puts on a wall inside the baseboard's band, shape (H,) int.

    A baseboard is one band of one material between a wall's foot and its top: no edge runs along
    it. A recessed leaf's foot, behind the wall plane, does image onto that band, but spans one
    doorway. ``members`` (H, M) bool; ``baseboard_m`` (H,), nan without a baseboard; ``vp``: camera,
    VP (2,) and its covariance (2, 2), whose error moves a line's height on the wall too.
    """
    long = candidates.lower & (candidates.along_m[:, 1] - candidates.along_m[:, 0] > params.max_doorway_m)
    if not long.any():
        return np.zeros(len(camera_y_m), dtype=np.int64)

    def inside(cot_std: np.ndarray) -> np.ndarray:
        return inside_baseboard_band(candidates.wall_y_m, candidates.cot, cot_std, long, members, camera_y_m, baseboard_m,
                                     height_m, params.lateral_floor_m, params.gate_sigmas)

    # the VP's error moves every line's height too: taken (it costs two rotations) only where the
    # line's own error leaves some inside
    found = inside(candidates.cot_std)
    if found.any():
        found = inside(np.hypot(candidates.cot_std, _vp_cot_std(candidates.cot, candidates.midpoint_px, *vp)))
    return found


def _verify(candidates: _Candidates, best: _Hypothesis, corner_std: np.ndarray, height_m: float,
            prior_camera_y: tuple[float, float] | None, params: MatchParams, floor_seams: _FloorSeams | None
            ) -> tuple[_Hypothesis, int, int, str | None]:
    """Whether a hypothesis's lines check each other.

    Returns the hypothesis (marked if it rests on the prior), the number of distinct corners and
    baseboard sides its well-measured lines show, how they are checked (:data:`_ONE_WALL`,
    :data:`_EXACT_PAIR` or :data:`_TWO_WALLS`), and None or why it cannot be trusted.
    """
    # only well-measured lines check anything: a short, far segment fits any hypothesis
    board_std = candidates.baseboard_std(height_m, best.baseboard_m or 0.0, params.lateral_floor_m)
    strong = (best.corners & (corner_std <= params.check_std_m)) | (best.baseboards & (board_std <= params.check_std_m))
    strong_corners = len(set(candidates.corner[strong & best.corners].tolist()))
    strong_sides = len(set(candidates.wall_y_m[strong & best.baseboards].tolist()))
    elements = strong_corners + strong_sides
    # a baseboard top on one wall only just fixes the baseboard's height: it says nothing about y
    members = strong & (best.corners if strong_sides < 2 else strong)
    # a wall shown only by floor corner pieces no longer than a doorway may show a recessed leaf's
    # foot or a seam's piece instead (seed 7: a seam 24 cm inside, 0.8 m of it, checked the other
    # wall's baseboard top taken for its corner): it checks nothing
    shown_walls = set(candidates.wall_y_m[members].tolist())
    walls = shown_walls
    if len(walls) == 2:
        for wall in walls - set(candidates.wall_y_m[members & ~(candidates.lower & best.corners)].tolist()):
            if _floor_span_m(candidates, members & (candidates.wall_y_m == wall)) <= params.max_doorway_m:
                walls = walls - {wall}
    # the baseboard's height is an unknown only where a well-measured top must be explained by it:
    # weak tops (short, far) fix it and check nothing, and do not use up a well-measured element
    dof = elements - (2 if best.baseboard_m is not None and strong_sides > 0 else 1)
    # Lines on one wall check little: a baseboard top and a poster edge can stand in for its floor
    # and ceiling corners (the camera then seems ~30% nearer or farther). A baseboard pair alone
    # fits exactly, but only heights in the baseboard range pass, which seams never reach.
    pair_alone = params.accept_baseboard_pair and strong_sides == 2 and best.n_corners == 0
    # one wall's floor corner and the baseboard top above it: the corner gives y from the camera
    # height, the top the baseboard's height, which must lie in its plausible range
    floor_walls = set(candidates.wall_y_m[strong & best.corners & candidates.lower].tolist())
    board_walls = set(candidates.wall_y_m[strong & best.baseboards].tolist())
    # (the two are nearly parallel in the image: they cannot show a VP error along them, nor whether
    # the VP is the corridor's or that of the direction across it, whose lines - a tiled floor's
    # seams, a doorway's edges - pass for them; then the corridor's own lines run "across" and reach
    # beyond the walls: with nothing else to check them, no such contradiction may stand)
    corner_and_top = strong_sides == 1 and board_walls <= floor_walls and not candidates.vp_straddled \
        and (floor_seams is None or floor_seams.outside(np.array([best.camera_y_m]))[0] == 0) \
        and _floor_span_m(candidates, strong & best.corners & candidates.lower
                          & (candidates.wall_y_m == next(iter(board_walls)))) > params.max_doorway_m
    verified = (len(walls) == 2 and dof >= 1) or pair_alone or corner_and_top
    if not verified and prior_camera_y is not None and params.accept_two_with_prior and elements == 2:
        verified = True
    if not verified and prior_camera_y is not None and strong_corners >= 1:
        # one wall's lines with the known camera height still give y; a tight prior that agrees
        # rules out the impostors (a baseboard top or seam taken for the corner moves y by tens of cm)
        prior_mean, prior_std = prior_camera_y
        used = best.corners | best.baseboards
        spread = 1.0 / math.sqrt(float(np.sum(1.0 / np.where(best.baseboards, board_std, corner_std)[used] ** 2)))
        gate = params.prior_gate_sigmas * math.hypot(prior_std, spread)
        verified = gate <= params.max_unchecked_error_m and abs(best.camera_y_m - prior_mean) <= gate
        best = replace(best, relies_on_prior=verified)
    if not verified and floor_seams is not None and floor_seams.outside(np.array([best.camera_y_m]))[0] == 0:
        verified = floor_seams.touch_both_walls(best.camera_y_m)
    if not verified:
        # a loose prior does not make one line trustworthy: with one line, an impostor or a VP a
        # few degrees off (the line's own direction cannot tell) goes unnoticed
        return best, elements, _ONE_WALL, (f"{strong_corners} corner line(s) and {strong_sides} baseboard(s) on {len(shown_walls)} "
                                           "wall(s) agree well enough: too few to check each other")
    checks = _TWO_WALLS if len(walls) == 2 and dof >= 1 else _EXACT_PAIR if pair_alone else _ONE_WALL
    return best, elements, checks, None


def _without_inner_floor_lines(candidates: _Candidates, best: _Hypothesis, weights: np.ndarray, height_m: float,
                               params: MatchParams) -> _Hypothesis:
    """The hypothesis without the floor-corner rows that lie inside the outermost one of their wall.

    A floor seam a few cm inside a wall passes the matching gate (its model error) with the wall's
    foot, but every floor line lies inside the walls: of lines that disagree by more than their own
    model (``lateral_model_std_m`` and their cot's error), the one putting the camera farthest from
    that wall is the foot, and the others are seams. ``weights`` (M,): the rows' matching weights.
    """
    inner = inner_floor_rows(candidates.wall_y_m, candidates.corner_z_m, candidates.cot, candidates.cot_std,
                             best.corners, height_m, params.lateral_model_std_m, params.gate_sigmas)
    if not inner.any():
        return best
    corners = best.corners & ~inner
    camera_y_m, baseboard_m = solve_rows(candidates.wall_y_m, candidates.corner_z_m, candidates.cot, corners,
                                         best.baseboards, weights, height_m)
    row_z = np.where(best.baseboards, baseboard_m if best.baseboards.any() else 0.0, candidates.corner_z_m)
    residual = candidates.wall_y_m + (height_m - row_z) * candidates.cot - camera_y_m
    chi2 = float(np.sum((weights * residual**2)[corners | best.baseboards]))
    return replace(best, corners=corners, camera_y_m=float(camera_y_m),
                   baseboard_m=None if math.isnan(baseboard_m) else float(baseboard_m), chi2=chi2)


def _floor_span_m(candidates: _Candidates, members: np.ndarray) -> float:
    """How far along the corridor the ``members`` (M,) bool among lower candidates reach together, metres.

    A wall's floor corner runs the whole corridor, but a door leaf's foot in its recess (the same
    pair of floor and upright surface, a recess behind the wall plane) spans only the doorway.
    """
    if not members.any():
        return 0.0
    return float(candidates.along_m[members, 1].max() - candidates.along_m[members, 0].min())


def _vp_shift_joining_walls(candidates: _Candidates, corner_std: np.ndarray, camera: CameraModel, vp_px: np.ndarray,
                            vp_cov_px2: np.ndarray, height_m: float, params: MatchParams) -> np.ndarray | None:
    """The VP shift (2,) pixels, within the VP's covariance, that lets a corner on each wall agree, or None.

    Every corner line passes through the VP, so the corners on the two walls constrain it: a VP
    error of a fraction of a degree moves the left and right corners' camera y in opposite senses
    (7-10 cm at 320x240), more than the matching gate, which leaves the VP's error out. Per pair of
    candidates on opposite walls, the least-squares (camera y, VP shift) with the VP covariance as
    the shift's prior; the pair with the least chi-square, if within the gate. The shift spends
    the check the two walls gave, so, as for one wall's corner and baseboard top, each line must
    reach farther along the corridor than a doorway (a door leaf's foot, a floor tile's seam piece
    cannot), and pairs that join at camera y farther apart than rivals are ambiguous.
    """
    long = (corner_std <= params.check_std_m) & (candidates.along_m[:, 1] - candidates.along_m[:, 0] > params.max_doorway_m)
    if len(set(candidates.wall_y_m[long].tolist())) < 2:
        return None
    lever = height_m - candidates.corner_z_m
    step = 0.5
    cots = [_cot_at(camera, vp_px + np.array(d), candidates.midpoint_px) for d in ((0.0, 0.0), (step, 0.0), (0.0, step))]
    y0 = candidates.wall_y_m + lever * cots[0]
    jac = np.stack([(cots[1] - cots[0]) / step, (cots[2] - cots[0]) / step], axis=1) * lever[:, None]
    joins = []   # (chi-square, camera y, VP shift) per pair within the gate
    for a in np.flatnonzero(long & (candidates.wall_y_m > 0)):
        for b in np.flatnonzero(long & (candidates.wall_y_m < 0)):
            g = jac[a] - jac[b]
            var = corner_std[a] ** 2 + corner_std[b] ** 2 + float(g @ vp_cov_px2 @ g)
            d = float(y0[a] - y0[b])
            if d * d / var <= params.gate_sigmas**2:
                shift = -(vp_cov_px2 @ g) * d / var
                joins.append((d * d / var, float(y0[a] + jac[a] @ shift), shift))
    if not joins:
        return None
    _, camera_y, shift = min(joins, key=lambda join: join[0])
    if any(abs(y - camera_y) > params.ambiguity_distance_m for _, y, _ in joins):
        return None
    return shift


def _vp_cot_std(cot: np.ndarray, midpoint_px: np.ndarray, camera: CameraModel, vp_px: np.ndarray,
                vp_cov_px2: np.ndarray) -> np.ndarray:
    """Standard deviation (K,) of the cot (K,) of lines through ``midpoint_px`` (K, 2) that the VP's
    covariance (2, 2) alone gives (first order)."""
    step = 0.5
    jac = np.stack([(_cot_at(camera, vp_px + np.array(d), midpoint_px) - cot) / step for d in ((step, 0.0), (0.0, step))],
                   axis=1)
    return np.sqrt(np.maximum(np.einsum("mi,ij,mj->m", jac, vp_cov_px2, jac), 0.0))


def _cot_at(camera: CameraModel, vp_px: np.ndarray, midpoint_px: np.ndarray) -> np.ndarray:
    """r_y / r_z of each midpoint's (M, 2) ray with the VP at ``vp_px``, shape (M,)."""
    to_corridor = _to_corridor(camera, vp_px)[1]
    ray = midpoint_px @ to_corridor[1:3, :2].T + to_corridor[1:3, 2]
    return ray[:, 0] / ray[:, 1]


#: how a hypothesis's lines are checked: one wall's lines (with the camera height, a baseboard height
#: in range, a tight prior or floor seams), a baseboard pair fitted exactly (its height in range), or
#: lines on both walls with a degree of freedom to spare
_ONE_WALL, _EXACT_PAIR, _TWO_WALLS = 0, 1, 2


def _lateral_with_covariance(candidates: _Candidates, best: _Hypothesis, weights: np.ndarray, vp_px: np.ndarray,
                             vp_cov_px2: np.ndarray, camera: CameraModel, mount: CameraMount, params: MatchParams
                             ) -> tuple[float, np.ndarray]:
    """Robot y of the chosen hypothesis (metres) and the covariance (2, 2) of [yaw_rad, lateral_m].

    ``weights`` (M,) are the inverse variances of the candidates' rows (those of ``best`` used).
    """
    height = mount.height_m
    used = best.corners | best.baseboards
    # The VP moves yaw and every line at once: numerical Jacobian (central, half a pixel). Each
    # line's own error moves only its row: first order through the least-squares gains.
    step = 0.5
    vps = vp_px + np.array([[0.0, 0.0], [step, 0.0], [-step, 0.0], [0.0, step], [0.0, -step]])
    measured = lateral_at_vps(vps, camera.fx, camera.fy, camera.cx, camera.cy, camera.K_inv, candidates.midpoint_px,
                              used, candidates.wall_y_m, candidates.corner_z_m, candidates.cot, best.corners,
                              best.baseboards, weights, height, mount.forward_m, mount.left_m)
    nominal = measured[0]
    cov = propagate_vp_cov(measured, step, vp_cov_px2)
    # the per-line model floor averages down like independent noise
    line_var, chi2 = line_noise_variance(candidates.cot, candidates.cot_std, candidates.wall_y_m, candidates.corner_z_m,
                                         best.corners, best.baseboards, weights,
                                         math.nan if best.baseboard_m is None else best.baseboard_m, height,
                                         params.lateral_model_std_m, best.camera_y_m)
    dof = int(np.count_nonzero(used)) - (2 if best.baseboard_m is not None else 1)
    # rows scattered more than that model says: trust the scatter, for the rows' own part only (their
    # scatter says nothing of the VP's error, which moves them all at once; nor of the yaw)
    cov[1, 1] += line_var * (max(1.0, chi2 / dof) if dof > 0 else 1.0)
    return float(nominal[1]), cov


def fit_corners(lines_px: np.ndarray, support: np.ndarray, residual_px: np.ndarray, classes: np.ndarray,
                vp_px: np.ndarray, vp_cov_px2: np.ndarray, camera: CameraModel, mount: CameraMount,
                corridor: Corridor, prior_lateral: tuple[float, float] | None = None,
                params: MatchParams = MatchParams(), refine_vp: bool = True) -> CornerFit | NoCornerFit:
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
    params : MatchParams
    refine_vp : bool
        When only one wall's lines check each other at ``vp_px`` but a corner of the other wall
        agrees with the VP moved within ``vp_cov_px2``, match again once at that VP (the lateral
        and its covariance are then taken there; the yaw stays the caller's).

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
    yaw, to_corridor = _to_corridor(camera, vp_px)
    transverse = np.ascontiguousarray(lines_px[classes == TRANSVERSE])
    candidates = _candidates(lines_px, support, residual_px, classes, vp_px, to_corridor, corridor, height, params)
    crossed = crossed_by_floor_lines(lines_px, candidates.index, candidates.lower, transverse, to_corridor[1:3],
                                     params.seam_end_error_px)
    if crossed.any():
        candidates = candidates.without(crossed)
    if len(candidates.index) == 0:
        return NoCornerFit("no segments run to the vanishing point away from the horizon and the floor lines")

    prior_camera_y = None
    if prior_lateral is not None:
        offset = mount.forward_m * math.sin(yaw) + mount.left_m * math.cos(yaw)
        prior_camera_y = (prior_lateral[0] + offset, prior_lateral[1])
    floor_seams = _FloorSeams.from_lines(transverse, to_corridor, vp_cov_px2, height, corridor, params)
    corner_std = candidates.corner_std(height, params.lateral_floor_m)
    best = _best_hypothesis(candidates, corner_std, height, prior_camera_y, params, floor_seams, (camera, vp_px, vp_cov_px2))
    if isinstance(best, NoCornerFit):
        # lines on both walls refused as one wall's: matched again at the VP they and its covariance support
        shift = _vp_shift_joining_walls(candidates, corner_std, camera, vp_px, vp_cov_px2, height, params) \
            if refine_vp and isinstance(best, _TooFewChecks) else None
        return NoCornerFit(best.reason) if shift is None else fit_corners(lines_px, support, residual_px, classes,
            vp_px + shift, vp_cov_px2, camera, mount, corridor, prior_lateral, params, refine_vp=False)

    board_std = candidates.baseboard_std(height, best.baseboard_m or 0.0, params.lateral_floor_m)
    weights = 1.0 / np.where(best.baseboards, board_std, corner_std) ** 2
    best = _without_inner_floor_lines(candidates, best, weights, height, params)
    lateral_m, cov = _lateral_with_covariance(candidates, best, weights, vp_px, vp_cov_px2, camera, mount, params)
    cov[1, 1] += best.rival_spread_m**2

    solved_height, height_std = solve_height(candidates.cot, candidates.wall_y_m, candidates.corner_z_m,
                                             candidates.corner, best.corners, weights)
    height_from_corners = None if math.isnan(solved_height) else float(solved_height)
    if height_from_corners is not None:
        if abs(height_from_corners - height) > params.height_tolerance_m + 3 * height_std:
            return NoCornerFit(f"corner lines put the camera at height {height_from_corners:.3f} m, "
                               f"but it is mounted at {height:.3f} m")

    return _corner_fit(candidates, best, len(lines_px), lateral_m, cov, height_from_corners)


def _corner_fit(candidates: _Candidates, best: _Hypothesis, n_lines: int, lateral_m: float, cov: np.ndarray,
                height_from_corners_m: float | None) -> CornerFit:
    """The result of the chosen hypothesis, with each of the ``n_lines`` input lines' corner."""
    line_corner = np.full(n_lines, -1, dtype=np.int8)
    line_corner[candidates.index[best.corners]] = candidates.corner[best.corners]
    used_corners = set(candidates.corner[best.corners].tolist())
    names = tuple(name for k, name in enumerate(CORNER_NAMES) if k in used_corners)
    return CornerFit(lateral_m=lateral_m, camera_lateral_m=best.camera_y_m, cov=cov, corners=names,
                     line_corner=line_corner, baseboard_lines=candidates.index[best.baseboards],
                     baseboard_height_m=best.baseboard_m, chi2=best.chi2,
                     height_from_corners_m=height_from_corners_m, relies_on_prior=best.relies_on_prior)
