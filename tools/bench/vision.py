"""Vision benchmark: robotd's per-stage times against stock OpenCV line detectors, same frames.

Single thread (``cv2.setNumThreads(1)``, ``NUMBA_NUM_THREADS=1``), at 640x480 and 320x240, on
synthetic corridor frames rendered by :mod:`drivers.sim.render` (poses over lateral -0.6..0.6 m,
yaw -25..25 deg, camera height 0.2-0.5 m, pitch -3..8 deg, sensor noise) and on the York Urban
photographs when ``../shared/data/yud-train`` is present. Every method runs on every frame
``--repeats`` times, interleaved, and the fastest run per frame (per stage for robotd) counts (the
machine may be busy);
the table shows the mean over frames in milliseconds and each time as a ratio to Canny +
HoughLinesP on the same frames.

Every timed call, robotd's and each OpenCV method's, starts with the same cold caches: the
bench first touches every cache line of a buffer several times the core's private L2
(:func:`evict_caches`). That is the daemon's case: between two frames the event loop, the
estimator, the camera and the simulator run on the same cores and the vision thread never finds
its data or code still in L1/L2. (Without it each method ran after a different one: robotd after
LSD, whose 8 ms leave the caches cold, Canny + HoughLinesP after Canny on the same image, which
leaves them warm; rotating the order instead would let the fastest of the repeats pick each
method's warmest position, which the daemon never sees. Measured at 640x480, robotd's total over
Canny + HoughLinesP's with each step before every call, three runs at load 1.5-5: this sweep
0.75-0.76, no step (the old order) 0.74-0.78, 20000 Python dict inserts 0.73-0.75, a simulator
render 0.74-0.81, LSD on another image 0.77-0.82. The sweep adds ~0.1 ms to both; other code run
between calls costs robotd more than OpenCV, whose loop is one small C++ function: the daemon's
loop and estimator are like the dict inserts, the simulator (another process, sim runs only) like
the render.)

robotd's stages come from :class:`vision.pipeline.VisionPipeline` ``timings_s``: on corridor frames
with a prior (the filter's prediction, here the true pose with 2 deg / 10 cm uncertainty: the
daemon's normal case) and on the photographs without one (whole-image VP search). "matching" holds
the line classes and the VP covariance terms as well as the corner fit; "other" is what the total
holds beyond the named stages (grey conversion, blank check, undistortion, segment weights, yaw
variance terms), taken from the same run as each total.

Also printed: numba's first-call compile time with a cold cache (a fresh ``NUMBA_CACHE_DIR`` in a
subprocess) and the import + first call with that cache warm.

Usage::

    python -m robotd.tools.bench.vision [--frames N] [--repeats R] [--data DIR]
"""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")  # before numba is imported anywhere

import argparse
import math
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from robotd.vision.camera_model import CameraModel
from robotd.vision.geometry import CameraMount, Corridor
from robotd.vision.hough import HoughParams

REPO_ROOT = Path(__file__).resolve().parents[2]   # tools/bench/vision.py -> the repository
DEFAULT_DATA = REPO_ROOT.parent / "shared" / "data" / "yud-train"
STAGES = ("edges", "lines", "vp", "matching", "total")
#: bytes :func:`evict_caches` touches: 8x the 2 MiB L2 per core of the machine it was chosen on (64 MiB
#: gave the same times); the last call's data and code leave L1/L2
EVICT_BYTES = 16 * 2**20
_EVICT = np.zeros(EVICT_BYTES, dtype=np.uint8)
#: what ``total`` holds beyond the named stages (grey conversion, blank check, undistortion, segment
#: weights, the yaw variance terms, building the result), per run: total minus the named stages
OTHER = "other (total - stages)"


@dataclass(frozen=True)
class Frame:
    image: np.ndarray
    prior: object | None          # vision.pipeline.Prior or None


def corridor_frames(camera: CameraModel, count: int, seed: int = 7) -> tuple[list[Frame], list]:
    """Rendered corridor frames at random poses, with the true pose as the prior, and their
    per-frame pipelines (the mount differs from frame to frame)."""
    from robotd.drivers.sim.render import CorridorRenderer, degrade
    from robotd.drivers.sim.world import CorridorWorld
    from robotd.vision.pipeline import Prior, VisionPipeline

    rng = np.random.default_rng(seed)
    corridor = Corridor(width_m=2.0, height_m=2.6)
    renderer = CorridorRenderer(CorridorWorld.generate(corridor, 60.0, seed=seed), camera)
    frames, pipelines = [], []
    for _ in range(count):
        yaw = math.radians(rng.uniform(-25, 25))
        lateral = rng.uniform(-0.6, 0.6)
        mount = CameraMount(height_m=rng.uniform(0.2, 0.5), pitch_rad=math.radians(rng.uniform(-3, 8)))
        image = renderer.render(rng.uniform(2.0, 40.0), lateral, yaw, mount)
        image = degrade(image, rng, noise_std=2.0)
        prior = Prior(yaw_rad=yaw, lateral_m=lateral,
                      cov=np.diag([math.radians(2.0) ** 2, 0.10**2]))
        frames.append(Frame(image, prior))
        pipelines.append(VisionPipeline(camera, mount, corridor, expected_pitch_rad=mount.pitch_rad))
    return frames, pipelines


def photo_frames(data_dir: Path, size: tuple[int, int]) -> tuple[CameraModel, list[Frame]] | None:
    if not (data_dir / "camera_info.yaml").is_file():
        return None
    camera = CameraModel.from_camera_info(data_dir / "camera_info.yaml")
    frames = []
    for path in sorted((data_dir / "images").glob("*.jpg")):
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is not None:
            if image.shape[::-1] != size:
                image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
            frames.append(Frame(image, None))
    return camera.scaled(*size), frames


def opencv_methods(hough: HoughParams) -> dict:
    """The stock OpenCV detectors compared against, with the same Canny thresholds as robotd."""
    lsd = cv2.createLineSegmentDetector()
    low, high = hough.canny_low, hough.canny_high
    return {
        "Canny": lambda image: cv2.Canny(image, low, high),
        "Canny+HoughLinesP": lambda image: cv2.HoughLinesP(
            cv2.Canny(image, low, high), 1, math.pi / 180, 50, minLineLength=30, maxLineGap=5),
        "Canny+HoughLines": lambda image: cv2.HoughLines(cv2.Canny(image, low, high), 1, math.pi / 180, 100),
        "LSD": lambda image: lsd.detect(image),
    }


def evict_caches() -> None:
    """Push the last call's data and code out of the private caches: one write to every 64-byte
    cache line of :data:`EVICT_BYTES` (ordinary stores, as other work would do)."""
    _EVICT[::64] += 1


def time_frames(frames: list[Frame], pipelines: list, repeats: int) -> tuple[dict, dict]:
    """Mean over frames of the fastest run: robotd stages and the OpenCV methods, seconds, each
    call after :func:`evict_caches`."""
    methods = opencv_methods(pipelines[0].hough)
    ours: dict[str, list[float]] = {stage: [] for stage in (*STAGES, OTHER)}
    theirs: dict[str, list[float]] = {name: [] for name in methods}
    for frame, pipeline in zip(frames, pipelines):
        best_ours = {stage: math.inf for stage in (*STAGES, OTHER)}
        best_theirs = {name: math.inf for name in methods}
        for _ in range(repeats):
            evict_caches()
            result = pipeline.measure(frame.image, frame.prior)
            # per stage, the fastest run: a run the scheduler interrupted inflates only its stage
            for stage in STAGES:
                best_ours[stage] = min(best_ours[stage], result.timings_s[stage])
            # from the same run's times (the fastest stages of different runs do not add up)
            named = sum(result.timings_s[stage] for stage in STAGES if stage != "total")
            best_ours[OTHER] = min(best_ours[OTHER], result.timings_s["total"] - named)
            for name, method in methods.items():
                evict_caches()
                start = time.perf_counter()
                method(frame.image)
                best_theirs[name] = min(best_theirs[name], time.perf_counter() - start)
        for stage in best_ours:
            ours[stage].append(best_ours[stage])
        for name in methods:
            theirs[name].append(best_theirs[name])
    return ({k: float(np.mean(v)) for k, v in ours.items()},
            {k: float(np.mean(v)) for k, v in theirs.items()})


def print_table(title: str, ours: dict, theirs: dict) -> None:
    reference = theirs["Canny+HoughLinesP"]
    print(f"\n{title}")
    print(f"  {'method / stage':34s} {'ms/frame':>9s} {'x Canny+HoughLinesP':>20s}")
    rows = [(f"robotd {stage}", ours[stage]) for stage in (*STAGES[:-1], OTHER, STAGES[-1])]
    rows.insert(2, ("robotd line extraction (edges+lines)", ours["edges"] + ours["lines"]))
    rows += [(name, value) for name, value in theirs.items()]
    for name, seconds in rows:
        print(f"  {name:34s} {1e3 * seconds:9.2f} {seconds / reference:20.2f}")


COMPILE_PROBE = """
import time
start = time.perf_counter()
import numpy as np
from robotd.vision.hough import detect_segments
from robotd.vision.vanishing import find_vanishing_point, VanishingPrior
from robotd.vision.camera_model import CameraModel
image = np.zeros((240, 320), np.uint8)
image[:, 160:] = 200
image[120:, :] = 90
camera = CameraModel(320, 240, np.array([[250.0, 0, 159.5], [0, 250.0, 119.5], [0, 0, 1]]), np.zeros(5))
segments = detect_segments(image)
lines = np.array([[0, 0, 100, 100], [0, 200, 100, 150], [300, 0, 200, 100], [300, 200, 200, 140.0]])
find_vanishing_point(lines, np.ones(4), camera)
find_vanishing_point(lines, np.ones(4), camera, VanishingPrior(np.array([150.0, 120.0]), np.eye(2) * 100))
print(time.perf_counter() - start)
"""


def compile_times() -> tuple[float, float]:
    """(cold-cache first call, warm-cache import + first call), seconds, in fresh subprocesses."""
    with tempfile.TemporaryDirectory(prefix="robotd-numba-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        times = []
        for _ in range(2):
            done = subprocess.run([sys.executable, "-c", COMPILE_PROBE], env=env, cwd=REPO_ROOT,
                                  capture_output=True, text=True, check=True)
            times.append(float(done.stdout.strip().splitlines()[-1]))
    return times[0], times[1]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=12, help="synthetic frames per resolution")
    parser.add_argument("--repeats", type=int, default=5, help="runs per frame and method (fastest counts)")
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="yud-train folder")
    parser.add_argument("--skip-compile", action="store_true", help="do not measure numba compile times")
    args = parser.parse_args(argv)
    if args.frames < 1 or args.repeats < 1:
        parser.error("--frames and --repeats must be >= 1")
    cv2.setNumThreads(1)
    from robotd.vision.pipeline import VisionPipeline

    print("robotd vision benchmark: one thread, fastest of "
          f"{args.repeats} runs per frame, mean over frames; every call after a "
          f"{EVICT_BYTES >> 20} MiB cache sweep")
    base = CameraModel(640, 480, np.array([[520.0, 0.0, 319.5], [0.0, 520.0, 239.5], [0.0, 0.0, 1.0]]),
                       np.zeros(5), "bench 640x480 f=520")
    for width, height in ((640, 480), (320, 240)):
        camera = base.scaled(width, height)
        frames, pipelines = corridor_frames(camera, args.frames)
        pipelines[0].measure(frames[0].image, frames[0].prior)  # load the compiled kernels
        ours, theirs = time_frames(frames, pipelines, args.repeats)
        print_table(f"synthetic corridor frames {width}x{height} ({len(frames)} frames, prior given)",
                    ours, theirs)
        photos = photo_frames(args.data, (width, height))
        if photos is None:
            print(f"\n(York Urban images not found at {args.data}: photographs skipped)")
            continue
        photo_camera, photo_list = photos
        pipeline = VisionPipeline(photo_camera, None, None)
        ours, theirs = time_frames(photo_list, [pipeline] * len(photo_list), args.repeats)
        print_table(f"York Urban photographs {width}x{height} ({len(photo_list)} frames, no prior: "
                    "whole-image VP search)", ours, theirs)
    if not args.skip_compile:
        cold, warm = compile_times()
        print(f"\nnumba kernels (hough + vanishing), fresh process: first call with a cold cache "
              f"{cold:.1f} s (compiling); import + first call with the cache warm {warm:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
