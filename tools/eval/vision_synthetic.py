"""Accuracy of the vision pipeline on corridors the project renders itself, against the known poses.

    python -m robotd.tools.eval.vision_synthetic [--quick] [--poses N] [--seed S | --seeds A-B]

Sweeps corridor cross-sections, focal lengths, 640x480 and 320x240, ideal and distorted lenses (the
distortion given to the pipeline through a camera_info mapping), and for each rendered pose a
clean and a degraded image (exposure change, optical and motion blur, sensor noise, JPEG). Each
image is measured with no prior, with a noisy prior (2 deg / 10 cm: a filter after a start or a gap)
and with a tracking prior (0.5 deg / 3 cm: a converged filter between frames). Poses: lateral -0.6..0.6 m, yaw -25..25 deg,
camera height 0.2..0.5 m, pitch -3..8 deg, anywhere along the first 35 m of a 60 m corridor.

Prints, per group: frames, acceptance rate, median |yaw error|, median |lateral error|, the share of
all frames that are accepted and within 1 deg and 5 cm, the number of accepted frames off by more
than 3 deg or 15 cm (must be 0), and the mean normalised squared error of the accepted frames
(NEES; 2 for an honest 2x2 covariance). A second table says whether the reported uncertainty
covers the error, per group (also lens x condition and condition x prior): NEES, the |z|
statistics of the yaw and of the lateral position (error over reported std: median, shares beyond
3 and 5 sigma, maximum), and the confidently wrong frames (accepted, off by > 2 deg in yaw,
reported yaw std < 0.5 deg; :mod:`robotd.tools.eval.consistency`). Seeded: the same arguments
print the same figures. ``--seeds 1-6`` runs several seeds, prints the tables over all of them and
then the target figures seed by seed.
"""

from __future__ import annotations

import argparse
import itertools
import math
import statistics
import sys
import time
from dataclasses import dataclass

import numpy as np

from robotd.drivers.sim.calibration import camera_info
from robotd.drivers.sim.render import CorridorRenderer, degrade
from robotd.drivers.sim.world import CorridorWorld
from robotd.tools.cli import ErrorKinds
from robotd.tools.eval.consistency import RENDER_COVARIANCE_NOTE, ZStats, confidently_wrong, rendered_pipeline, z_stats
from robotd.vision.camera_model import CameraModel
from robotd.vision.geometry import CameraMount, Corridor
from robotd.vision.pipeline import Prior, VisionMeasurement

CORRIDORS = (Corridor(2.0, 2.5), Corridor(1.6, 2.4), Corridor(2.6, 3.0))
HFOV_DEG = (55.0, 75.0)
RESOLUTIONS = ((640, 480), (320, 240))
# plumb_bob coefficients of a typical cheap USB camera's barrel distortion
BARREL = (-0.28, 0.09, 0.0008, -0.0005, 0.0)
LENSES = {"ideal": (0.0, 0.0, 0.0, 0.0, 0.0), "barrel": BARREL}
# the camera sits ahead of the wheel axle; the offsets matter for the robot's lateral position
MOUNT_FORWARD_M, MOUNT_LEFT_M = 0.12, -0.02
# priors (standard deviations): "noisy" is what a filter predicts soon after a start or a gap in
# vision, "tracking" what a converged filter predicts between consecutive frames
PRIOR_STDS = {"noisy prior": (math.radians(2.0), 0.10), "tracking prior": (math.radians(0.5), 0.03)}
# accepted frames off by more than this are errors the pipeline should have rejected
GROSS_YAW_DEG, GROSS_LATERAL_M = 3.0, 0.15
GOOD_YAW_DEG, GOOD_LATERAL_M = 1.0, 0.05


@dataclass(frozen=True)
class Pose:
    x_m: float
    y_m: float
    yaw_rad: float
    mount: CameraMount


def random_pose(rng: np.random.Generator, corridor: Corridor) -> Pose:
    """A pose from the evaluation's ranges, kept 15 cm from the walls."""
    limit = min(0.6, corridor.width_m / 2 - 0.15)
    mount = CameraMount(height_m=float(rng.uniform(0.2, 0.5)), pitch_rad=math.radians(float(rng.uniform(-3, 8))),
                        forward_m=MOUNT_FORWARD_M, left_m=MOUNT_LEFT_M)
    return Pose(float(rng.uniform(0.0, 35.0)), float(rng.uniform(-limit, limit)),
                math.radians(float(rng.uniform(-25, 25))), mount)


def degraded(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One random draw of a real sensor's imperfections."""
    return degrade(image, rng, noise_std=float(rng.uniform(2.0, 6.0)),
                   motion_blur_px=float(rng.uniform(0.0, 4.0)), motion_blur_angle_rad=float(rng.uniform(0, math.pi)),
                   blur_sigma_px=float(rng.uniform(0.3, 1.0)), jpeg_quality=int(rng.integers(60, 95)))


@dataclass
class Result:
    group: dict[str, str]
    measurement: VisionMeasurement
    yaw_error_deg: float
    lateral_error_m: float

    @property
    def std(self) -> tuple[float, float]:
        """Reported (yaw_rad, lateral_m) standard deviations; nan when the frame gave no covariance."""
        cov = self.measurement.cov
        return (math.nan, math.nan) if cov is None else (math.sqrt(cov[0, 0]), math.sqrt(cov[1, 1]))

    @property
    def yaw_z(self) -> float:
        return math.radians(self.yaw_error_deg) / self.std[0]

    @property
    def lateral_z(self) -> float:
        return self.lateral_error_m / self.std[1]

    @property
    def confidently_wrong(self) -> bool:
        return bool(confidently_wrong([math.radians(self.yaw_error_deg)], [self.std[0]])[0])


def errors(measurement: VisionMeasurement, pose: Pose) -> tuple[float, float]:
    """(yaw error deg, lateral error m); nan where the measurement has none."""
    yaw = math.degrees(measurement.yaw_rad - pose.yaw_rad)
    lateral = measurement.lateral_m - pose.y_m if measurement.lateral_m is not None else math.nan
    return yaw, lateral


def nees(result: Result) -> float:
    error = np.array([math.radians(result.yaw_error_deg), result.lateral_error_m])
    cov = result.measurement.cov
    return math.nan if cov is None else float(error @ np.linalg.solve(cov, error))


def run(poses_per_setting: int, seed: int, log=print) -> list[Result]:
    """Render and measure every setting; returns one Result per (image, prior mode)."""
    rng = np.random.default_rng(seed)
    results: list[Result] = []
    settings = list(itertools.product(range(len(CORRIDORS)), HFOV_DEG, RESOLUTIONS, LENSES))
    for index, (corridor_index, hfov, (width, height), lens) in enumerate(settings):
        corridor = CORRIDORS[corridor_index]
        camera = CameraModel.from_dict(camera_info(width, height, hfov, LENSES[lens]), source=f"{lens} {hfov:g}deg")
        world = CorridorWorld.generate(corridor, length_m=60.0, seed=seed * 1000 + index)
        renderer = CorridorRenderer(world, camera)
        for _ in range(poses_per_setting):
            pose = random_pose(rng, corridor)
            pipeline = rendered_pipeline(camera, pose.mount, corridor)
            exposure = float(rng.uniform(0.6, 1.4))
            clean = renderer.render(pose.x_m, pose.y_m, pose.yaw_rad, pose.mount)
            dirty = degraded(renderer.render(pose.x_m, pose.y_m, pose.yaw_rad, pose.mount, exposure), rng)
            # one draw of the prediction error, scaled to each prior's spread
            yaw_draw, lateral_draw = float(rng.standard_normal()), float(rng.standard_normal())
            priors: dict[str, Prior | None] = {"no prior": None}
            for name, (yaw_std, lateral_std) in PRIOR_STDS.items():
                priors[name] = Prior(yaw_rad=pose.yaw_rad + yaw_std * yaw_draw, lateral_m=pose.y_m + lateral_std * lateral_draw,
                                     cov=np.diag([yaw_std**2, lateral_std**2]))
            for condition, image in (("clean", clean), ("degraded", dirty)):
                for prior_name, prior in priors.items():
                    measurement = pipeline.measure(image, prior)
                    yaw_error, lateral_error = errors(measurement, pose)
                    group = {"condition": condition, "prior": prior_name, "size": f"{width}x{height}",
                             "lens": lens}
                    results.append(Result(group, measurement, yaw_error, lateral_error))
        log(f"  setting {index + 1}/{len(settings)}: corridor {corridor.width_m:g}x{corridor.height_m:g} m, "
            f"hfov {hfov:g} deg, {width}x{height}, {lens} lens", file=sys.stderr)
    return results


@dataclass(frozen=True)
class Summary:
    frames: int
    accepted: int
    median_yaw_deg: float
    median_lateral_m: float
    good_share: float          # accepted and within 1 deg and 5 cm, share of all frames
    gross_accepted: int        # accepted but off by > 3 deg or > 15 cm
    mean_nees: float
    median_total_s: float
    yaw_z: ZStats
    lateral_z: ZStats
    confidently_wrong: int     # accepted, off by > 2 deg, reported yaw std < 0.5 deg

    @property
    def acceptance(self) -> float:
        return self.accepted / self.frames if self.frames else math.nan


def summarise(results: list[Result]) -> Summary:
    accepted = [r for r in results if r.measurement.ok and r.measurement.lateral_m is not None]
    yaw = [abs(r.yaw_error_deg) for r in accepted]
    lateral = [abs(r.lateral_error_m) for r in accepted]
    good = sum(1 for y, lat in zip(yaw, lateral) if y <= GOOD_YAW_DEG and lat <= GOOD_LATERAL_M)
    gross = sum(1 for y, lat in zip(yaw, lateral) if y > GROSS_YAW_DEG or lat > GROSS_LATERAL_M)
    return Summary(
        frames=len(results), accepted=len(accepted),
        median_yaw_deg=statistics.median(yaw) if yaw else math.nan,
        median_lateral_m=statistics.median(lateral) if lateral else math.nan,
        good_share=good / len(results) if results else math.nan, gross_accepted=gross,
        mean_nees=statistics.fmean(nees(r) for r in accepted) if accepted else math.nan,
        median_total_s=statistics.median(r.measurement.timings_s["total"] for r in results) if results else math.nan,
        yaw_z=z_stats([r.yaw_z for r in accepted]), lateral_z=z_stats([r.lateral_z for r in accepted]),
        confidently_wrong=sum(r.confidently_wrong for r in accepted))


def format_row(name: str, summary: Summary) -> str:
    return (f"{name:<40} {summary.frames:>6} {100 * summary.acceptance:>7.1f}% {summary.median_yaw_deg:>9.3f} "
            f"{100 * summary.median_lateral_m:>9.2f} {100 * summary.good_share:>8.1f}% {summary.gross_accepted:>6} "
            f"{summary.mean_nees:>6.2f} {1000 * summary.median_total_s:>7.1f}")


def variance_shares(results: list[Result]) -> str:
    """Median share of each term in the accepted frames' VP yaw variance (VisionMeasurement.yaw_var_terms)."""
    terms = [r.measurement.yaw_var_terms for r in results if r.measurement.ok and r.measurement.yaw_var_terms]
    if not terms:
        return "none accepted"
    return ", ".join(f"{name} {100 * statistics.median(t[name] / sum(t.values()) for t in terms):.0f}%"
                     for name in terms[0])


def groups(results: list[Result]) -> dict[str, list[Result]]:
    """Named subsets: all; by condition, prior, size, lens; lens x condition; condition x prior."""
    named = {"all": results}
    for keys in (("condition",), ("prior",), ("size",), ("lens",), ("lens", "condition"), ("condition", "prior")):
        for values in sorted({tuple(r.group[k] for k in keys) for r in results}):
            name = "  " + " ".join(f"{k}={v}" for k, v in zip(keys, values))
            named[name] = [r for r in results if tuple(r.group[k] for k in keys) == values]
    return named


def barrel_groups(results: list[Result]) -> list[Summary]:
    """Summaries of the barrel-lens groups (all barrel frames, and barrel x clean / x degraded)."""
    return [summarise(subset) for name, subset in groups(results).items() if "lens=barrel" in name]


def report(results: list[Result], results_by_seed: dict[int, list[Result]] | None = None) -> Summary:
    """Print the tables and the targets; the NEES target holds for the pooled groups and each seed's."""
    print(f"{'group':<40} {'frames':>6} {'accepted':>8} {'|yaw| deg':>9} {'|lat| cm':>9} {'1deg+5cm':>9} "
          f"{'gross':>6} {'NEES':>6} {'ms':>7}")
    summaries = {name: summarise(subset) for name, subset in groups(results).items()}
    for name, summary in summaries.items():
        print(format_row(name, summary))
    print(f"\n{'group':<40} {'NEES':>5}  yaw z / lateral z (error over reported std)  confidently wrong")
    for name, summary in summaries.items():
        print(f"{name:<40} {summary.mean_nees:5.2f}  yaw {summary.yaw_z.row()}  wrong {summary.confidently_wrong}\n"
              f"{'':<40} {'':5}  lat {summary.lateral_z.row()}")
    for lens in sorted({r.group["lens"] for r in results}):
        print(f"median share of the yaw variance, lens={lens}: {variance_shares([r for r in results if r.group['lens'] == lens])}")
    print(RENDER_COVARIANCE_NOTE)
    failures = ErrorKinds(examples=1, whole=True)
    for r in results:
        if not r.measurement.ok:
            failures.add(r.measurement.error)
    if failures.total():
        print("rejections (by kind, with the first messages of each):")
        for reason, count in sorted(failures.items(), key=lambda item: -item[1]):
            print(f"  {count:>5}  {reason}")
    overall = summaries["all"]
    barrel = [s for name, s in summaries.items() if "lens=barrel" in name]
    for seed_results in (results_by_seed or {}).values():
        barrel += barrel_groups(seed_results)
    targets = [("median |yaw error| <= 0.1 deg", overall.median_yaw_deg <= 0.1),
               ("median |lateral error| <= 2 cm", overall.median_lateral_m <= 0.02),
               (">= 97% of clean frames with a tracking prior within 1 deg and 5 cm",
                summaries["  condition=clean prior=tracking prior"].good_share >= 0.97),
               (">= 90% of degraded frames without a prior within 1 deg and 5 cm",
                summaries["  condition=degraded prior=no prior"].good_share >= 0.90),
               ("no accepted frame off by > 3 deg or 15 cm", overall.gross_accepted == 0),
               ("no confidently wrong frame (off > 2 deg, yaw std < 0.5 deg)", overall.confidently_wrong == 0),
               ("NEES of the barrel-lens groups within [0.5, 2.0]" + (", pooled and per seed" if results_by_seed else ""),
                all(0.5 <= s.mean_nees <= 2.0 for s in barrel))]
    for name, met in targets:
        print(f"target {'met   ' if met else 'MISSED'} {name}")
    return overall


def parse_seeds(text: str) -> list[int]:
    """Seeds from ``A-B`` (inclusive) or a comma-separated list; ValueError if neither."""
    if "-" in text.strip("-"):
        low, high = (int(part) for part in text.split("-", 1))
        if high < low:
            raise ValueError(f"empty seed range {text!r}")
        return list(range(low, high + 1))
    return [int(part) for part in text.split(",")]


def per_seed_rows(results_by_seed: dict[int, list[Result]]) -> None:
    """The target figures of each seed, one line each."""
    print(f"{'seed':>4} {'clean+tracking':>15} {'degraded+no prior':>18} {'gross':>6} {'conf. wrong':>11} "
          f"{'|yaw| deg':>9} {'|lat| cm':>8} {'barrel NEES':>11} {'clean':>6} {'degr.':>6}")
    for seed, results in results_by_seed.items():
        named = groups(results)
        clean = summarise(named["  condition=clean prior=tracking prior"])
        degraded = summarise(named["  condition=degraded prior=no prior"])
        overall = summarise(results)
        barrel, barrel_clean, barrel_degraded = (summarise(named[f"  lens=barrel{group}"])
                                                 for group in ("", " condition=clean", " condition=degraded"))
        print(f"{seed:>4} {100 * clean.good_share:>14.1f}% {100 * degraded.good_share:>17.1f}% {overall.gross_accepted:>6} "
              f"{overall.confidently_wrong:>11} {overall.median_yaw_deg:>9.3f} {100 * overall.median_lateral_m:>8.2f} "
              f"{barrel.mean_nees:>11.2f} {barrel_clean.mean_nees:>6.2f} {barrel_degraded.mean_nees:>6.2f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one pose per setting (a smoke run)")
    parser.add_argument("--poses", type=int, default=6, help="poses per setting (default 6)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--seeds", help="several seeds, e.g. 1-6 or 1,3,5: tables over all, then per seed")
    args = parser.parse_args(argv)
    poses = 1 if args.quick else args.poses
    if poses < 1:
        parser.error("--poses must be >= 1")
    try:
        seeds = parse_seeds(args.seeds) if args.seeds else [args.seed]
    except ValueError:
        parser.error(f"--seeds must be A-B or a comma-separated list of integers, got {args.seeds!r}")
    start = time.perf_counter()
    results_by_seed = {seed: run(poses, seed) for seed in seeds}
    results = [r for seed_results in results_by_seed.values() for r in seed_results]
    report(results, results_by_seed if len(seeds) > 1 else None)
    if len(seeds) > 1:
        print()
        per_seed_rows(results_by_seed)
    print(f"{len(results)} measurements in {time.perf_counter() - start:.1f} s (seed(s) {', '.join(map(str, seeds))}, "
          f"{poses} pose(s) per setting)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
