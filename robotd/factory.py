"""One factory per component, each built from the validated config.

``robotd-vision``, ``robotd-replay`` and the daemon build their vision pipeline, Estimator, MCU
link and camera here, so one config always means one set of components.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from robotd.config import RobotConfig, VisionSection, link_config
from robotd.fusion.estimator import Estimator
from robotd.localiser import Localiser

if TYPE_CHECKING:   # drivers and vision load only for the components a tool builds
    from robotd.drivers.camera.capture import Camera, CameraStatus
    from robotd.drivers.mcu.link import LinkEvent, McuLink
    from robotd.drivers.samples import EncoderSample
    from robotd.vision.camera_model import CameraModel
    from robotd.vision.geometry import CameraMount, Corridor
    from robotd.vision.pipeline import VisionPipeline


def pipeline_from_parts(camera: CameraModel, mount: CameraMount | None, corridor: Corridor | None,
                        vision: VisionSection | None, expected_pitch_rad: float | None) -> VisionPipeline:
    """A vision pipeline from its parts (``robotd-vision`` overrides some of them by flags).

    Parameters
    ----------
    camera : CameraModel
        Calibration at the capture resolution.
    mount, corridor : CameraMount, Corridor or None
        Both needed for the lateral position.
    vision : VisionSection or None
        Line-detection settings; None for the defaults.
    expected_pitch_rad : float or None
        The calibrated camera pitch, rad: vision rejects a VP that implies another tilt.
    """
    from robotd.vision.hough import HoughParams
    from robotd.vision.pipeline import VisionPipeline

    hough = vision.hough_params() if vision is not None else HoughParams()
    return VisionPipeline(camera, mount, corridor, hough=hough, expected_pitch_rad=expected_pitch_rad)


def build_pipeline(config: RobotConfig) -> VisionPipeline:
    """The vision pipeline of a robot: its calibration, mount, corridor and vision settings."""
    mount = config.camera.mount
    return pipeline_from_parts(config.camera.calibration, mount, config.corridor, config.vision, mount.pitch_rad)


def build_localiser(config: RobotConfig) -> Localiser:
    """A localiser over a fresh Estimator for the config's fusion section."""
    return Localiser(Estimator(config.fusion))


def build_link(config: RobotConfig, on_sample: Callable[[EncoderSample], None],
               on_event: Callable[[LinkEvent], None], url: str | None = None) -> McuLink:
    """The (not yet started) MCU link of the config's ``mcu`` section; ``url`` overrides ``mcu.url``."""
    from robotd.drivers.mcu.link import McuLink

    return McuLink(url or config.mcu.url, link_config(config), on_sample=on_sample, on_event=on_event)


def build_camera(config: RobotConfig, on_status: Callable[[CameraStatus], None],
                 source: str | None = None) -> Camera:
    """The (not yet started) camera of the config's ``camera`` section; ``source`` overrides ``camera.source``."""
    from robotd.drivers.camera.source import open_camera

    camera = config.camera
    return open_camera(source or camera.source, width_px=camera.width_px, height_px=camera.height_px,
                       fps=camera.fps, pixel_format=camera.pixel_format, exposure=camera.exposure_ms,
                       on_status=on_status)
