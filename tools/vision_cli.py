"""robotd-vision: yaw, pitch and lateral position from corridor images, one JSON object per image.

    robotd-vision IMAGE [IMAGE ...] --camera CAMERA_INFO.yaml
        [--corridor-width-m W --corridor-height-m H --camera-height-m h] [--camera-pitch-deg P]
        [--prior-yaw-deg Y --prior-lateral-m L] [--config ROBOT.yaml] [--overlay DIR]

Each line of standard output is ``{"image", "ok", "vp", "yaw_deg", "pitch_deg", "lateral_m", "cov",
"corners", "lines", "error"}`` for one image, in input order (see docs/vision-pose.md). A bad image
gives ``"ok": false`` with the reason and the next image is processed; bad flags, calibration or
config give one line on standard error and exit status 2; an overlay or standard output that
cannot be written, exit status 1; a closed standard output (``| head -1``) ends it quietly.
Exit status 0 otherwise (see :mod:`robotd.tools.cli`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

from robotd.tools.cli import ArgumentParser, CliError, refuse_overlap, regular_input, run_main, write_bytes

# The vision modules (OpenCV, numba kernels) take seconds to load on a small board; they are
# imported once the flags are known to be good, so a usage error answers at once.

PROG = "robotd-vision"
# The prior given on the command line is a rough hint for choosing the VP and the corner lines,
# not a filter state: these standard deviations keep it from overruling the image.
PRIOR_YAW_STD_RAD = math.radians(5.0)
PRIOR_LATERAL_STD_M = 0.3


def _parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(prog=PROG, description="Measure camera yaw, pitch and lateral position in corridor images.")
    parser.add_argument("images", nargs="+", metavar="IMAGE", help="image files (PNG, JPEG, ...)")
    parser.add_argument("--camera", metavar="CAMERA_INFO.yaml", help="ROS camera_info calibration")
    parser.add_argument("--corridor-width-m", type=float, metavar="W", help="corridor width, metres")
    parser.add_argument("--corridor-height-m", type=float, metavar="H", help="corridor height, metres")
    parser.add_argument("--camera-height-m", type=float, metavar="h", help="camera height above the floor, metres")
    parser.add_argument("--camera-pitch-deg", type=float, metavar="P", help="camera pitch, degrees, positive down")
    parser.add_argument("--prior-yaw-deg", type=float, metavar="Y", help="expected yaw, degrees")
    parser.add_argument("--prior-lateral-m", type=float, metavar="L", help="expected lateral position, metres")
    parser.add_argument("--config", metavar="ROBOT.yaml", help="robot config; the flags above override it")
    parser.add_argument("--overlay", metavar="DIR", help="write an annotated PNG per image into DIR")
    return parser


def _positive(name: str, value: float | None) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise CliError(f"{name} must be a positive number of metres, got {value:g}")


def _finite(name: str, value: float | None, limit: float | None = None) -> None:
    if value is not None and not (math.isfinite(value) and (limit is None or abs(value) < limit)):
        bound = f" within +-{limit:g}" if limit is not None else ""
        raise CliError(f"{name} must be a finite number{bound}, got {value:g}")


def _load_config(path: str):
    """The robot config, or a CliError naming the file and key."""
    from robotd.config import ConfigError, load_config
    from robotd.vision.camera_model import CalibrationError

    try:
        return load_config(regular_input(Path(path), "config"))
    except (ConfigError, CalibrationError) as exc:
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise CliError(f"{path}: cannot read config: {exc.strerror or exc}") from None


def build_pipeline(args: argparse.Namespace):
    """The (VisionPipeline, Prior or None) the flags and config describe; CliError when they do not fit."""
    for name in ("corridor_width_m", "corridor_height_m", "camera_height_m"):
        _positive("--" + name.replace("_", "-"), getattr(args, name))
    _finite("--camera-pitch-deg", args.camera_pitch_deg, 90.0)
    _finite("--prior-yaw-deg", args.prior_yaw_deg, 90.0)
    _finite("--prior-lateral-m", args.prior_lateral_m)
    if (args.prior_yaw_deg is None) != (args.prior_lateral_m is None):
        raise CliError("--prior-yaw-deg and --prior-lateral-m go together")
    import numpy as np

    from robotd.factory import pipeline_from_parts
    from robotd.vision.camera_model import CalibrationError, CameraModel
    from robotd.vision.geometry import CameraMount, Corridor
    from robotd.vision.pipeline import Prior

    camera, mount, corridor, pitch, vision = None, None, None, None, None
    if args.config is not None:
        config = _load_config(args.config)
        camera, mount, corridor = config.camera.calibration, config.camera.mount, config.corridor
        pitch = mount.pitch_rad
        vision = config.vision
    if args.camera is not None:
        try:
            camera = CameraModel.from_camera_info(regular_input(Path(args.camera), "calibration"))
        except CalibrationError as exc:
            raise CliError(str(exc)) from None
    if camera is None:
        raise CliError("--camera CAMERA_INFO.yaml (or --config with a camera calibration) is required")

    if corridor is not None or args.corridor_width_m is not None or args.corridor_height_m is not None:
        width = args.corridor_width_m if args.corridor_width_m is not None else getattr(corridor, "width_m", None)
        height = args.corridor_height_m if args.corridor_height_m is not None else getattr(corridor, "height_m", None)
        if width is None or height is None:
            raise CliError("--corridor-width-m and --corridor-height-m go together")
        corridor = Corridor(width_m=width, height_m=height)
    if args.camera_height_m is not None:
        mount = (replace(mount, height_m=args.camera_height_m) if mount is not None
                 else CameraMount(height_m=args.camera_height_m))
    if args.camera_pitch_deg is not None:
        pitch = math.radians(args.camera_pitch_deg)
        mount = replace(mount, pitch_rad=pitch) if mount is not None else None
    if (corridor is None) != (mount is None):
        raise CliError("the lateral position needs --corridor-width-m, --corridor-height-m and "
                         "--camera-height-m together")
    if corridor is not None and mount is not None and not mount.height_m < corridor.height_m:
        raise CliError(f"camera height {mount.height_m:g} m is not below the corridor height "
                         f"{corridor.height_m:g} m")
    if corridor is not None and args.prior_lateral_m is not None and not abs(args.prior_lateral_m) < corridor.width_m / 2:
        raise CliError(f"--prior-lateral-m {args.prior_lateral_m:g} is outside the {corridor.width_m:g} m wide "
                       f"corridor (the walls are at +-{corridor.width_m / 2:g} m)")

    pipeline = pipeline_from_parts(camera, mount, corridor, vision, pitch)
    prior = None
    if args.prior_yaw_deg is not None:
        prior = Prior(yaw_rad=math.radians(args.prior_yaw_deg), lateral_m=args.prior_lateral_m,
                      cov=np.diag([PRIOR_YAW_STD_RAD**2, PRIOR_LATERAL_STD_M**2]))
    return pipeline, prior


def read_image(path: str):
    """Decoded image array (unchanged depth and channels), or a message saying why it cannot be read.

    The header's size is checked before any pixel is decoded (decompression bombs: see
    :mod:`robotd.drivers.camera.image_codec`).
    """
    from robotd.drivers.camera.image_codec import ImageError, read_image_file

    try:
        return read_image_file(path, grey=False)
    except ImageError as exc:
        return f"cannot read image: {exc}"


def _number(value: float | None, digits: int | None = None) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return round(float(value), digits) if digits is not None else float(value)


def to_json(image: str, measurement) -> dict:
    """The CLI's JSON object for one VisionMeasurement (degrees for angles; null for what is unknown)."""
    cov = None
    if measurement.cov is not None:
        cov = [[_number(measurement.cov[row, col]) for col in range(2)] for row in range(2)]
    return {
        "image": image,
        "ok": bool(measurement.ok),
        "vp": None if measurement.vp_px is None else [_number(c, 3) for c in measurement.vp_px],
        "yaw_deg": _number(math.degrees(measurement.yaw_rad)),
        "pitch_deg": _number(math.degrees(measurement.pitch_rad)),
        "lateral_m": _number(measurement.lateral_m),
        "cov": cov,
        "corners": list(measurement.corners),
        "lines": [[round(float(c), 2) for c in line] for line in measurement.lines_px],
        "error": measurement.error,
    }


def _failure(image: str, reason: str) -> dict:
    return {"image": image, "ok": False, "vp": None, "yaw_deg": None, "pitch_deg": None, "lateral_m": None,
            "cov": None, "corners": [], "lines": [], "error": reason}


def _overlay_path(directory: Path, image: str, used: set[str]) -> Path:
    stem = Path(image).stem or "image"
    name, count = stem, 1
    while name in used:
        count += 1
        name = f"{stem}-{count}"
    used.add(name)
    return directory / f"{name}.png"


def overlay_targets(args: argparse.Namespace) -> list[Path] | None:
    """One overlay PNG path per image (None without ``--overlay``), refused if one is an input."""
    if args.overlay is None:
        return None
    directory, used = Path(args.overlay), set[str]()
    targets = [_overlay_path(directory, image, used) for image in args.images]
    inputs = {f"input image {image}": Path(image) for image in args.images}
    inputs.update({"the calibration": args.camera and Path(args.camera), "the config": args.config and Path(args.config)})
    refuse_overlap(inputs, {f"the overlay of {image}": target for image, target in zip(args.images, targets)})
    if directory.exists() and not directory.is_dir():
        raise CliError(f"--overlay {args.overlay}: exists and is not a directory")
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CliError(f"--overlay {args.overlay}: cannot create directory: {exc.strerror or exc}") from None
    return targets


def run(argv: list[str] | None) -> None:
    """Measure every image the command line names; CliError when the flags do not fit."""
    args = _parser().parse_args(argv)
    pipeline, prior = build_pipeline(args)
    targets = overlay_targets(args)

    import cv2

    from robotd.vision.overlay import draw_overlay

    for index, image_path in enumerate(args.images):
        image = read_image(image_path)
        if isinstance(image, str):
            print(json.dumps(_failure(image_path, image)), flush=True)
            continue
        try:
            measurement = pipeline.measure(image, prior)
        except Exception as exc:  # the promise is one JSON line per image, never a traceback
            print(json.dumps(_failure(image_path, f"internal error: {type(exc).__name__}: {exc}")), flush=True)
            continue
        print(json.dumps(to_json(image_path, measurement)), flush=True)
        if targets is not None:
            picture = draw_overlay(image, measurement, pipeline.camera, pipeline.mount, pipeline.corridor)
            ok, png = cv2.imencode(".png", picture)
            if not ok:
                raise CliError(f"{targets[index]}: cannot encode the overlay as PNG", status=1)
            write_bytes(targets[index], png.tobytes())


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``robotd-vision``; returns the exit status."""
    return run_main(PROG, lambda: run(argv))


if __name__ == "__main__":
    sys.exit(main())
