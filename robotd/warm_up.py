"""Compile (or load from numba's disk cache) every kernel the daemon runs, before it says READY.

A numba kernel compiles the first time it is called with new argument types. When that first call
comes from a live frame (the first frame that takes a new path: the first view back down the
corridor, the first view whose vanishing point leaves the image), it holds the vision thread for
seconds on a cold cache, and with it the event loop: in a CI run the daemon published no fused pose
for 4.7 s while a frame compiled the horizon-pair and prior kernels, and a turn in progress failed
as stalled. So start-up runs the code the daemon will run, on inputs that take every path:

- the vision pipeline on views of a simulated corridor rendered through the robot's own calibration
  and mount (:data:`VIEWS`), each without and with a prior, plus a featureless image (and the one
  kernel of a path no view is sure to take, see :func:`warm_up_vision`);
- the filter (through :class:`robotd.localiser.Localiser`, as the daemon drives it) through a run of
  encoder samples, single samples, delayed fixes with and without a lateral position, a bridged
  link gap and an MCU reset.

:func:`robotd.vision.jit.new_kernels` tells what compiled or loaded since a snapshot of
:func:`robotd.vision.jit.compiled_signatures`: the daemon checks it after READY and logs any kernel
the warm-up missed (tests/daemon check that none does, on missions that turn around).

``python -m robotd.warm_up [--config FILE]`` runs the warm-up alone and prints how long it took: to
measure it, or to fill the cache before the first start (run it as the service's user with the
unit's ``NUMBA_CACHE_DIR``, e.g. ``sudo -u robotd NUMBA_CACHE_DIR=/var/cache/robotd/numba``).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from typing import TYPE_CHECKING

import numpy as np

from robotd.fusion.estimator import Estimator, FusionConfig
from robotd.localiser import Localiser
from robotd.vision.jit import compiled_signatures

if TYPE_CHECKING:
    from robotd.vision.geometry import CameraMount
    from robotd.vision.pipeline import Prior, VisionPipeline

VIEWS: tuple[tuple[float, float], ...] = tuple(
    (y_m, math.radians(yaw_deg)) for y_m, yaw_deg in (
        (0.0, 0.0),         # centred, along the corridor: all four corners
        (0.35, 12.0),       # off-centre and turned: one wall nearer
        (-0.3, -25.0),      # the other way
        (0.2, 40.0),        # the VP near the image's side
        (-0.2, -50.0),      # the VP beyond it: the horizon-pair search
        (0.3, 60.0),
        (-0.4, -70.0),      # mostly one wall: the prior-gated retry on the calibrated vertical
        (0.0, 85.0),        # across the corridor: a yaw beyond the pipeline's limit
        (-0.2, 180.0),      # back down the corridor
        (0.4, -150.0),
    ))
"""(y_m, yaw_rad) of the robot in the warm-up views, at :data:`VIEW_X_M` in the warm-up world."""
VIEW_X_M = 4.0
"""Along-corridor position of the warm-up views, metres (the world's near end wall is at -5 m)."""
WORLD_SEED = 0
"""The simulated corridor the warm-up views show (:meth:`CorridorWorld.generate`)."""
PRIOR_STD = (math.radians(1.0), 0.03)
"""Standard deviations (yaw rad, lateral m) of the prior given with each view: a tracking filter's."""


def warm_up(pipeline: VisionPipeline | None, fusion: FusionConfig) -> float:
    """Run the pipeline (when vision is on) and the filter through every path; seconds taken.

    Parameters
    ----------
    pipeline : VisionPipeline or None
        The daemon's own pipeline (its camera, mount and corridor); None with vision off.
    fusion : FusionConfig
        The daemon's filter settings; a throw-away filter is driven, not the daemon's.
    """
    started = time.perf_counter()
    if pipeline is not None:
        warm_up_vision(pipeline)
    warm_up_fusion(fusion)
    return time.perf_counter() - started


def warm_up_vision(pipeline: VisionPipeline) -> None:
    """Measure :func:`warm_up_views`, :func:`posts_image` and a featureless image with ``pipeline``;
    run the horizon-pair step's kernel.

    The horizon-pair step (two lines and the calibrated horizon give the VP) runs only when exactly
    two corridor lines are seen and the prior-gated retry failed: no view is sure to take it, so its
    one kernel (:func:`robotd.vision.uncertainty.through_lines`) is called here on two such lines.
    """
    from robotd.vision.uncertainty import through_lines

    for image, prior in warm_up_views(pipeline):
        pipeline.measure(image, prior)
    pipeline.measure(posts_image(pipeline))
    pipeline.measure(np.full((pipeline.camera.height_px, pipeline.camera.width_px), 128, dtype=np.uint8))
    two_lines_px = np.array([[0.0, 100.0, 300.0, 180.0], [0.0, 380.0, 300.0, 260.0]])
    through_lines(two_lines_px, np.array([300.0, 300.0]), np.array([0.3, 0.3]), np.array([700.0, 230.0]),
                  pipeline.match.pixel_noise_floor_px, pipeline.match.support_correlation)


def warm_up_views(pipeline: VisionPipeline) -> list[tuple[np.ndarray, Prior | None]]:
    """The warm-up frames: each of :data:`VIEWS` rendered for the pipeline's camera, without and
    with the prior a tracking filter would give (folded to the +x axis as the filter folds it).

    Returns
    -------
    list of (ndarray (height_px, width_px) uint8, Prior or None)
    """
    from robotd.drivers.sim.render import CorridorRenderer
    from robotd.drivers.sim.world import CorridorWorld
    from robotd.vision.geometry import Corridor
    from robotd.vision.pipeline import Prior

    mount = _mount(pipeline)
    corridor = pipeline.corridor or Corridor(width_m=2.0, height_m=2.6)
    renderer = CorridorRenderer(CorridorWorld.generate(corridor, seed=WORLD_SEED), pipeline.camera)
    cov = np.diag(np.square(PRIOR_STD))
    views: list[tuple[np.ndarray, Prior | None]] = []
    for y_m, yaw_rad in VIEWS:
        image = renderer.render(VIEW_X_M, y_m, yaw_rad, mount)
        facing_back = math.cos(yaw_rad) < 0.0
        prior = Prior(math.remainder(yaw_rad, math.pi), -y_m if facing_back else y_m, cov)
        views += [(image, None), (image, prior)]
    return views


def posts_image(pipeline: VisionPipeline) -> np.ndarray:
    """A row of dark vertical posts 2.5 m ahead on a grey background, projected through the
    pipeline's camera and mount: the whole-image search finds only the vertical direction, which
    fails the pitch check, so the prior-gated retry runs (with the calibrated pitch as its prior).

    Returns
    -------
    ndarray, shape (height_px, width_px) uint8
    """
    import cv2

    from robotd.vision.geometry import rotation_corridor_from_camera

    camera = pipeline.camera
    mount = _mount(pipeline)
    height_m = mount.height_m
    corridor_from_camera = rotation_corridor_from_camera(0.0, mount.pitch_rad)
    image = np.full((camera.height_px, camera.width_px), 150, dtype=np.uint8)
    z_m = np.linspace(0.0, 2.4, 32)
    for y_m in np.linspace(-1.2, 1.2, 9):
        left = np.column_stack([np.full(32, 2.5), np.full(32, y_m + 0.03), z_m - height_m])
        right = np.column_stack([np.full(32, 2.5), np.full(32, y_m - 0.03), z_m - height_m])[::-1]
        outline_cam = np.vstack([left, right]) @ corridor_from_camera      # rows: R^T p
        cv2.fillPoly(image, [np.round(camera.project(outline_cam)).astype(np.int32)], 30)
    return image


def _mount(pipeline: VisionPipeline) -> CameraMount:
    """The pipeline's camera mount, or (a pipeline without one measures yaw only) a camera 0.3 m up
    at the calibrated pitch: the views need some placement to be rendered from."""
    from robotd.vision.geometry import CameraMount

    return pipeline.mount or CameraMount(height_m=0.3, pitch_rad=pipeline.expected_pitch_rad or 0.0)


def warm_up_fusion(fusion: FusionConfig) -> None:
    """Drive a throw-away filter as the daemon drives its own: runs and single encoder samples,
    the prior at an image's time, delayed fixes (yaw and lateral, yaw only), a link gap, a reset."""
    localiser = Localiser(Estimator(fusion))
    period_s = 0.005
    metres_per_tick = 2.0 * math.pi * fusion.wheel_radius_m / fusion.ticks_per_rev
    step_ticks = max(1, round(0.2 * period_s / metres_per_tick))          # 0.2 m/s
    t_s, left, right = 0.0, 1000, 1000
    modulus = fusion.tick_modulus

    def samples(count: int, d_left: int, d_right: int) -> tuple[list[float], list[int], list[int]]:
        nonlocal t_s, left, right
        times, lefts, rights = [], [], []
        for _ in range(count):
            t_s, left, right = t_s + period_s, (left + d_left) % modulus, (right + d_right) % modulus
            times.append(t_s)
            lefts.append(left)
            rights.append(right)
        return times, lefts, rights

    # the turn in place that takes the heading from +x to -x: both branches of the vision model
    half_turn_samples = math.ceil(math.pi * fusion.wheel_base_m / (2.0 * step_ticks * metres_per_tick)) + 10
    fix_cov = np.diag([math.radians(0.3) ** 2, 0.01 ** 2])
    localiser.add_encoders(*samples(200, step_ticks, step_ticks))           # a compiled run
    for turn_samples in (0, half_turn_samples):                             # facing +x, then -x
        localiser.add_encoders(*samples(turn_samples, -step_ticks, step_ticks))
        for _ in range(3):
            localiser.add_encoders(*samples(1, step_ticks, step_ticks))     # single samples
        exposure_s = t_s - 0.1
        prior = localiser.prior(exposure_s)
        localiser.apply_fix(exposure_s, prior.yaw_rad, prior.lateral_m, fix_cov)   # delayed, re-applied
        localiser.add_encoders(*samples(20, step_ticks, step_ticks))
        localiser.apply_fix(t_s - 0.05, prior.yaw_rad, None, fix_cov)             # yaw only
    for gap_s in (0.02, 1.0):                # link gaps: one sample steps across, one is bridged
        t_s += gap_s
        localiser.apply_event("link_up", {})
        localiser.add_encoders(*samples(5, step_ticks, step_ticks))
    localiser.apply_event("mcu_reset", {})
    left, right = 0, 0
    localiser.add_encoders(*samples(5, step_ticks, step_ticks))


def main(argv: list[str] | None = None) -> int:
    """``python -m robotd.warm_up``: the warm-up of a configuration (default: the simulated robot's),
    timed; exit status 2 for a bad configuration."""
    from robotd import factory
    from robotd.config import config_from_dict, load_config
    from robotd.errors import RobotdError
    from robotd.simchild import default_config

    parser = argparse.ArgumentParser(prog="python -m robotd.warm_up", description=main.__doc__)
    parser.add_argument("--config", help="robot configuration YAML (default: the simulated 640x480 robot)")
    args = parser.parse_args(argv)
    try:
        config = load_config(args.config) if args.config else config_from_dict(default_config(640, 480))
        pipeline = factory.build_pipeline(config) if config.vision.enabled else None
    except RobotdError as exc:      # the config, or the calibration it names
        print(f"robotd.warm_up: {exc}", file=sys.stderr)
        return 2
    seconds = warm_up(pipeline, config.fusion)
    ready = sum(1 for count in compiled_signatures().values() if count)
    print(f"warm-up: {seconds:.1f} s ({'vision and filter' if pipeline is not None else 'filter'}; "
          f"{ready} kernels called from Python compiled or loaded)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
