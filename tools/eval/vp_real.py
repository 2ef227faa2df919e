"""Vanishing-point accuracy on real photographs (York Urban training half), no prior given.

For each image the corridor VP reported by robotd (``VisionPipeline(camera, None, None)``, i.e.
what ``robotd-vision`` prints) is scored against the ground-truth scene directions as the data's
README says: d = K^-1 [u, v, 1] normalised, error = degrees(arccos |d . g|). Side by side, in the
same run, a reference detector built from stock OpenCV: LSD segments and a simple RANSAC vanishing
point (sequential, three directions, the most forward kept).

Figures printed:
  * all images: median error to the nearest ground-truth direction and share within 3 deg;
  * forward images (a ground-truth direction within 25 deg of the optical axis): share whose VP is
    that direction within 2 deg;
  * corridor-like images: share (and list) within 2 deg of the corridor direction;
  * whether the reported yaw uncertainty covers the real error (robotd's pipeline only): for each
    accepted image, z = (yaw of the VP - yaw of the matched true direction) / reported yaw std,
    with 0.1 deg added in quadrature for the hand-labelled ground truth; the yaw of a direction d
    is its horizontal angle atan2(d_x, hypot(d_y, d_z)), the yaw the pipeline reports for its VP,
    and the matched true direction is the one nearest the VP. Median |z|, shares beyond 3 and 5
    sigma and the maximum, for all images, for the two halves of the list (even and odd
    positions in images.json: tune on one, check on the other), for the forward and the sideways
    images and for the corridor-like ones, and the confidently wrong images
    (off by > 2 deg, reported std < 0.5 deg: :mod:`robotd.tools.eval.consistency`); per half, the
    least-squares slope e of yaw error = e sin(yaw) cos(yaw), the focal-length error the errors
    imply (``--focal-rel-std`` sets the one the pipeline assumes: give it one half's slope and read
    the other half's |z|); per group, the median share of each term of the yaw variance.

Usage::

    python -m robotd.tools.eval.vp_real [--data DIR] [--direct] [--verbose]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from robotd.tools.eval.consistency import confidently_wrong, z_stats
from robotd.vision.camera_model import CalibrationError, CameraModel
from robotd.vision.hough import detect_segments
from robotd.vision.uncertainty import DEFAULT_UNCERTAINTY, UncertaintyParams
from robotd.vision.vanishing import VanishingPoint, find_vanishing_point

# tools/eval/vp_real.py -> the folder beside the repository
DEFAULT_DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "yud-train"
FORWARD_LIMIT_DEG = 25.0
NEAREST_TARGET_DEG = 3.0
FORWARD_TARGET_DEG = 2.0
# the ground truth's own uncertainty (hand-labelled lines), added to the reported yaw std for z
HAND_LABEL_STD_RAD = math.radians(0.1)


@dataclass(frozen=True)
class Scene:
    name: str
    image: np.ndarray            # (480, 640) uint8 grey
    directions: np.ndarray       # (3, 3) unit ground-truth directions, rows, z >= 0
    corridor_like: bool


@dataclass(frozen=True)
class Detection:
    point_px: np.ndarray | None  # VP, undistorted pixels (None: no VP)
    yaw_std_rad: float = math.nan  # reported yaw std of an accepted measurement (nan: not accepted)
    yaw_var_terms: dict[str, float] = field(default_factory=dict)   # its sources (VisionMeasurement)


@dataclass(frozen=True)
class Score:
    nearest_deg: float           # to the nearest ground-truth direction (inf: no VP)
    forward_deg: float           # to the ground-truth direction nearest the optical axis
    seconds: float
    yaw_error_rad: float = math.nan   # horizontal angle to the nearest true direction (nan: no VP)
    true_yaw_rad: float = math.nan    # horizontal angle of that true direction
    yaw_std_rad: float = math.nan     # reported, accepted measurements only
    yaw_var_terms: dict[str, float] = field(default_factory=dict)

    @property
    def accepted(self) -> bool:
        return math.isfinite(self.yaw_std_rad)

    @property
    def yaw_z(self) -> float:
        """Yaw error over the reported std (hand-label std in quadrature); nan when not accepted."""
        return self.yaw_error_rad / math.hypot(self.yaw_std_rad, HAND_LABEL_STD_RAD)


def load_scenes(data_dir: Path) -> tuple[CameraModel, list[Scene]]:
    """The camera and the annotated images of a yud-train folder."""
    camera = CameraModel.from_camera_info(data_dir / "camera_info.yaml")
    truth = json.loads((data_dir / "ground_truth.json").read_text())
    names = json.loads((data_dir / "images.json").read_text())
    scenes = []
    for name in names:
        stem = Path(name).stem
        path = data_dir / "images" / f"{stem}.jpg"
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise FileNotFoundError(f"{path}: cannot read image")
        entry = truth[stem]
        scenes.append(Scene(stem, image, np.asarray(entry["vp_dirs"], dtype=np.float64),
                            bool(entry["corridor_like"])))
    return camera, scenes


def angular_errors_deg(camera: CameraModel, point_px: np.ndarray | None,
                       directions: np.ndarray) -> np.ndarray:
    """Sign-free angle between a VP's direction and each ground-truth direction, shape (3,)."""
    if point_px is None or not np.all(np.isfinite(point_px)):
        return np.full(len(directions), math.inf)
    ray = np.linalg.solve(camera.K, np.array([point_px[0], point_px[1], 1.0]))
    ray /= np.linalg.norm(ray)
    return np.degrees(np.arccos(np.clip(np.abs(directions @ ray), 0.0, 1.0)))


def forward_index(directions: np.ndarray) -> int:
    """Index of the ground-truth direction nearest the optical axis."""
    return int(np.argmax(np.abs(directions[:, 2])))


def is_forward(scene: Scene) -> bool:
    """A ground-truth direction within :data:`FORWARD_LIMIT_DEG` of the optical axis."""
    return bool(np.abs(scene.directions[:, 2]).max() >= math.cos(math.radians(FORWARD_LIMIT_DEG)))


def horizontal_angle_rad(direction: np.ndarray) -> float:
    """Yaw of an optical-frame direction: atan2(d_x, hypot(d_y, d_z)), what the pipeline reports for its VP."""
    return math.atan2(float(direction[0]), math.hypot(float(direction[1]), float(direction[2])))


def matched_yaws_rad(camera: CameraModel, point_px: np.ndarray | None, directions: np.ndarray
                     ) -> tuple[float, float]:
    """Horizontal angles of the VP and of the true direction nearest it (sign aligned), radians (nan: no VP)."""
    if point_px is None or not np.all(np.isfinite(point_px)):
        return math.nan, math.nan
    ray = np.linalg.solve(camera.K, np.array([point_px[0], point_px[1], 1.0]))
    ray /= np.linalg.norm(ray)
    match = directions[int(np.argmax(np.abs(directions @ ray)))]
    match = match * math.copysign(1.0, float(match @ ray))
    return horizontal_angle_rad(ray), horizontal_angle_rad(match)


def focal_scale_slope(scores: list[Score]) -> float:
    """Least-squares e of yaw error = e sin(yaw) cos(yaw) over the scores with a VP: the relative
    focal-length error the errors imply (vision.uncertainty)."""
    pairs = np.array([(s.true_yaw_rad, s.yaw_error_rad) for s in scores if math.isfinite(s.yaw_error_rad)])
    if not len(pairs):
        return math.nan
    x = np.sin(pairs[:, 0]) * np.cos(pairs[:, 0])
    return float(np.sum(x * pairs[:, 1]) / np.sum(x * x))


def score(camera: CameraModel, scene: Scene, found: Detection, seconds: float) -> Score:
    errors = angular_errors_deg(camera, found.point_px, scene.directions)
    vp_yaw, true_yaw = matched_yaws_rad(camera, found.point_px, scene.directions)
    return Score(float(errors.min()), float(errors[forward_index(scene.directions)]), seconds,
                 vp_yaw - true_yaw, true_yaw, found.yaw_std_rad, found.yaw_var_terms)


# --- robotd ------------------------------------------------------------------------------------

def robotd_vp(camera: CameraModel, direct: bool, uncertainty: UncertaintyParams = DEFAULT_UNCERTAINTY):
    """A function image -> :class:`Detection` as robotd reports it (``direct``: VP only, no acceptance)."""
    if direct:
        def detect(image: np.ndarray) -> Detection:
            segments = detect_segments(image)
            ideal, _ = camera.undistort_segments(segments.endpoints_px)
            lengths = np.hypot(ideal[:, 2] - ideal[:, 0], ideal[:, 3] - ideal[:, 1])
            weights = segments.support * lengths**2 / np.maximum(segments.residual_px, 0.3) ** 2
            found = find_vanishing_point(ideal, weights / max(weights.max(initial=0.0), 1e-300), camera)
            return Detection(found.point_px if isinstance(found, VanishingPoint) else None)
        return detect
    from robotd.vision.pipeline import VisionPipeline

    pipeline = VisionPipeline(camera, None, None, uncertainty=uncertainty)

    def measure(image: np.ndarray) -> Detection:
        measurement = pipeline.measure(image)
        std = math.sqrt(measurement.cov[0, 0]) if measurement.ok and measurement.cov is not None else math.nan
        return Detection(measurement.vp_px, std, measurement.yaw_var_terms)
    return measure


# --- OpenCV reference: LSD + RANSAC ------------------------------------------------------------

class LsdRansacReference:
    """Stock OpenCV LSD segments and a simple RANSAC vanishing point (the comparison baseline).

    Sequential RANSAC on homogeneous image lines: two random segments (length-weighted) give a
    candidate point; a segment is an inlier when the angle between it and the ray from its midpoint
    to the point is below ``inlier_deg``; the best candidate is refined by least squares on its
    inliers, which are then removed, three times over. The direction nearest the optical axis with
    at least ``min_inliers`` segments is reported.
    """

    def __init__(self, camera: CameraModel, iterations: int = 500, inlier_deg: float = 2.0,
                 min_length_px: float = 20.0, min_inliers: int = 5, seed: int = 0) -> None:
        self.camera = camera
        self.detector = cv2.createLineSegmentDetector()
        self.iterations = iterations
        self.inlier_rad = math.radians(inlier_deg)
        self.min_length_px = min_length_px
        self.min_inliers = min_inliers
        self.seed = seed

    def __call__(self, image: np.ndarray) -> Detection:
        return Detection(self._point(image))

    def _point(self, image: np.ndarray) -> np.ndarray | None:
        found = self.detector.detect(image)[0]
        if found is None:
            return None
        ends = found.reshape(-1, 4).astype(np.float64)
        lengths = np.hypot(ends[:, 2] - ends[:, 0], ends[:, 3] - ends[:, 1])
        keep = lengths >= self.min_length_px
        ends, lengths = ends[keep], lengths[keep]
        rng = np.random.default_rng(self.seed)
        p1 = np.column_stack([ends[:, :2], np.ones(len(ends))])
        p2 = np.column_stack([ends[:, 2:], np.ones(len(ends))])
        lines = np.cross(p1, p2)
        mid = 0.5 * (p1 + p2)
        direction = (ends[:, 2:] - ends[:, :2]) / lengths[:, None]
        remaining = np.arange(len(ends))
        points = []
        for _ in range(3):
            if len(remaining) < self.min_inliers:
                break
            best, best_inliers = None, np.zeros(0, dtype=int)
            probability = lengths[remaining] / lengths[remaining].sum()
            for _ in range(self.iterations):
                i, j = rng.choice(remaining, 2, replace=False, p=probability)
                point = np.cross(lines[i], lines[j])
                inliers = remaining[self._agree(point, mid[remaining], direction[remaining])]
                if lengths[inliers].sum() > lengths[best_inliers].sum():
                    best, best_inliers = point, inliers
            if best is None or len(best_inliers) < self.min_inliers:
                break
            # least squares: smallest singular vector of the normalised inlier lines
            normalised = lines[best_inliers] / np.linalg.norm(lines[best_inliers][:, :2], axis=1)[:, None]
            point = np.linalg.svd(normalised * lengths[best_inliers][:, None])[2][-1]
            points.append(point)
            remaining = np.setdiff1d(remaining, best_inliers)
        finite = [p[:2] / p[2] for p in points if abs(p[2]) > 1e-12]
        if not finite:
            return None
        K_inv = np.linalg.inv(self.camera.K)

        def forwardness(point_px: np.ndarray) -> float:
            ray = K_inv @ np.array([point_px[0], point_px[1], 1.0])
            return abs(ray[2]) / np.linalg.norm(ray)
        return max(finite, key=forwardness)

    def _agree(self, point: np.ndarray, mid: np.ndarray, direction: np.ndarray) -> np.ndarray:
        # ray from each midpoint towards the (homogeneous, possibly infinite) point
        ray = point[None, :2] - mid[:, :2] * point[2]
        norm = np.linalg.norm(ray, axis=1)
        sine = np.abs(ray[:, 0] * direction[:, 1] - ray[:, 1] * direction[:, 0]) / np.maximum(norm, 1e-300)
        return (norm > 0) & (sine < math.sin(self.inlier_rad))


# --- report ------------------------------------------------------------------------------------

def summarise(scenes: list[Scene], scores: list[Score]) -> dict[str, float]:
    nearest = np.array([s.nearest_deg for s in scores])
    forward_mask = np.array([is_forward(sc) for sc in scenes])
    corridor_mask = np.array([sc.corridor_like for sc in scenes])
    forward = np.array([s.forward_deg for s in scores])
    return {
        "images": len(scores),
        "median_deg": float(np.median(nearest)),
        "within_3deg": float(np.mean(nearest <= NEAREST_TARGET_DEG)),
        "forward_images": int(forward_mask.sum()),
        "forward_within_2deg": float(np.mean(forward[forward_mask] <= FORWARD_TARGET_DEG)) if forward_mask.any() else math.nan,
        "corridor_images": int(corridor_mask.sum()),
        "corridor_within_2deg": float(np.mean(forward[corridor_mask] <= FORWARD_TARGET_DEG)) if corridor_mask.any() else math.nan,
        "ms_per_image": 1e3 * float(np.mean([s.seconds for s in scores])),
        "accepted": sum(s.accepted for s in scores),
        "confidently_wrong": int(confidently_wrong([s.yaw_error_rad for s in scores if s.accepted],
                                                   [s.yaw_std_rad for s in scores if s.accepted]).sum()),
    }


#: the groups of images the uncertainty is reported for: (name, test of (position in images.json, scene))
Z_GROUPS = (("all", lambda k, scene: True), ("even half", lambda k, scene: k % 2 == 0),
            ("odd half", lambda k, scene: k % 2 == 1), ("forward", lambda k, scene: is_forward(scene)),
            ("sideways", lambda k, scene: not is_forward(scene)), ("corridor", lambda k, scene: scene.corridor_like))


def variance_shares(scores: list[Score]) -> str:
    """Median share of each term in the accepted images' yaw variance ("none accepted" when none)."""
    accepted = [s for s in scores if s.accepted]
    if not accepted:
        return "none accepted"
    return ", ".join(f"{name} {100 * float(np.median([s.yaw_var_terms[name] / sum(s.yaw_var_terms.values()) for s in accepted])):.0f}%"
                     for name in accepted[0].yaw_var_terms)


def uncertainty_report(scenes: list[Scene], scores: list[Score]) -> list[str]:
    """Lines: per group of images (:data:`Z_GROUPS`), the yaw |z| statistics of the accepted ones, the
    focal-scale slope and the median share of each term of the yaw variance; then the confidently
    wrong images. (The photographs have no lateral ground truth: the lateral |z| is the renders'.)"""
    lines = []
    for name, keep in Z_GROUPS:
        chosen = [s for k, (scene, s) in enumerate(zip(scenes, scores)) if keep(k, scene)]
        stats = z_stats([s.yaw_z for s in chosen if s.accepted])
        lines.append(f"yaw z, {name:9s} (accepted {stats.count:2d}/{len(chosen):2d}): {stats.row()}  "
                     f"focal-scale slope {100 * focal_scale_slope(chosen):+.2f} %\n"
                     f"{'':36s}median share of the yaw variance: {variance_shares(chosen)}")
    wrong = [f"{sc.name} ({math.degrees(s.yaw_error_rad):+.2f} deg, std {math.degrees(s.yaw_std_rad):.2f})"
             for sc, s in zip(scenes, scores)
             if s.accepted and confidently_wrong([s.yaw_error_rad], [s.yaw_std_rad])[0]]
    lines.append("confidently wrong (accepted, off > 2 deg, std < 0.5 deg): " + (", ".join(wrong) if wrong else "none"))
    return lines


def evaluate(camera: CameraModel, scenes: list[Scene], detector) -> list[Score]:
    scores = []
    for scene in scenes:
        start = time.perf_counter()
        found = detector(scene.image)
        scores.append(score(camera, scene, found, time.perf_counter() - start))
    return scores


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA,
                        help="yud-train folder (default: ../shared/data/yud-train beside the repository)")
    parser.add_argument("--direct", action="store_true",
                        help="call vision.hough + vision.vanishing directly instead of the full pipeline")
    parser.add_argument("--verbose", action="store_true", help="print every image's errors")
    parser.add_argument("--focal-rel-std", type=float, default=DEFAULT_UNCERTAINTY.focal_length_rel_std,
                        help="relative focal-length std the pipeline assumes (default %(default)g): "
                             "e.g. one half's slope, to check it on the other")
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    try:
        camera, scenes = load_scenes(args.data)
    except (OSError, CalibrationError, KeyError, ValueError) as exc:
        print(f"eval_vp_real: cannot load {args.data}: {exc}", file=sys.stderr)
        return 2
    if not 0.0 <= args.focal_rel_std < 1.0:
        parser.error("--focal-rel-std must be in [0, 1)")
    uncertainty = replace(DEFAULT_UNCERTAINTY, focal_length_rel_std=args.focal_rel_std)
    ours_detector = robotd_vp(camera, args.direct, uncertainty)
    ours_detector(scenes[0].image)  # compile / load the numba kernels outside the timing
    ours = evaluate(camera, scenes, ours_detector)
    reference = evaluate(camera, scenes, LsdRansacReference(camera))
    if args.verbose:
        print(f"{'image':10s} {'corridor':8s} {'robotd near/fwd deg':>20s} {'yaw err/std deg':>16s}"
              f" {'LSD+RANSAC near/fwd deg':>26s}")
        for scene, a, b in zip(scenes, ours, reference):
            print(f"{scene.name:10s} {str(scene.corridor_like):8s} {a.nearest_deg:9.2f} {a.forward_deg:9.2f}"
                  f" {math.degrees(a.yaw_error_rad):+7.2f} {math.degrees(a.yaw_std_rad):7.3f}"
                  f" {b.nearest_deg:12.2f} {b.forward_deg:12.2f}")
    summary_ours, summary_ref = summarise(scenes, ours), summarise(scenes, reference)
    label = "robotd (hough+vanishing)" if args.direct else "robotd (VisionPipeline)"
    print(f"{'metric':28s} {label:>26s} {'OpenCV LSD + RANSAC':>22s}")
    rows = [("images", "images", "{:.0f}"), ("median error to nearest, deg", "median_deg", "{:.2f}"),
            (f"within {NEAREST_TARGET_DEG:g} deg (all)", "within_3deg", "{:.0%}"),
            (f"forward images (<= {FORWARD_LIMIT_DEG:g} deg)", "forward_images", "{:.0f}"),
            (f"forward within {FORWARD_TARGET_DEG:g} deg", "forward_within_2deg", "{:.0%}"),
            ("corridor-like images", "corridor_images", "{:.0f}"),
            (f"corridor within {FORWARD_TARGET_DEG:g} deg", "corridor_within_2deg", "{:.0%}"),
            ("time per image, ms", "ms_per_image", "{:.1f}")]
    for title, key, fmt in rows:
        print(f"{title:28s} {fmt.format(summary_ours[key]):>26s} {fmt.format(summary_ref[key]):>22s}")
    missed = [sc.name for sc, s in zip(scenes, ours) if sc.corridor_like and s.forward_deg > FORWARD_TARGET_DEG]
    print("corridor-like images off by more than 2 deg:", ", ".join(missed) if missed else "none")
    if not args.direct:
        print("\n".join(uncertainty_report(scenes, ours)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
