"""The robot configuration: one YAML file, validated at start-up, as frozen dataclasses.

Every key has a unit in its name, a type, a range and (unless required) a default; ``docs/
configuration.md`` and ``robotd.example.yaml`` document each. Any problem is a
:class:`ConfigError` whose message names the file and the key, e.g.
``config.yaml: robot.wheel_base_m must be within [0.02, 5], got -0.3``; unknown keys are errors
too, so a typo never silently falls back to a default.

``load_config(path)`` reads a file (and the camera_info it names) through :mod:`robotd.yamlfile`:
size-bounded, UTF-8, plain data only; ``config_from_dict(data, source)`` validates a mapping (the
replay tool reads the config embedded in a log header). ``RobotConfig.to_dict()`` gives back a
mapping ``config_from_dict`` accepts, with the camera calibration inlined so a log header is
self-contained.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from robotd import wire
from robotd.drivers.camera.source import SourceError, parse_source
from robotd.drivers.mcu.link import LinkConfig
from robotd.errors import RobotdError, close_match
from robotd.fusion.estimator import CAMERA_VISION_ERROR, FusionConfig
from robotd.vision.camera_model import MAX_IMAGE_SIDE_PX, MIN_IMAGE_SIDE_PX, CalibrationError, CameraModel, read_camera_info
from robotd.vision.geometry import CameraMount, Corridor
from robotd.yamlfile import YamlFileError, check_plain, load_yaml


class ConfigError(RobotdError, ValueError):
    """A configuration that cannot be used; the message names the file and the key."""


# ---------------------------------------------------------------------------- the schema
_REQUIRED = object()


@dataclass(frozen=True)
class _Key:
    """One key: its type ("float", "int", "str", "bool", "any"), default, and a check returning a
    complaint; ``nullable``: null is accepted (it turns the feature off) although the default is not."""

    kind: str
    default: Any = _REQUIRED
    check: Callable[[Any], str | None] | None = None
    nullable: bool = False


def _positive(value) -> str | None:
    return None if value > 0 else "must be > 0"


def _non_negative(value) -> str | None:
    return None if value >= 0 else "must be >= 0"


def _probability(value) -> str | None:
    return None if 0 < value < 1 else "must be between 0 and 1 (exclusive)"


def _at_least(limit) -> Callable[[Any], str | None]:
    return lambda value: None if value >= limit else f"must be >= {limit}"


def _up_to(high: float) -> Callable[[Any], str | None]:
    """Positive and at most ``high`` (a bound the docs give a reason for)."""
    return lambda value: None if 0 < value <= high else f"must be > 0 and <= {_show(high)}"


def _angle_below_90(value) -> str | None:
    return None if abs(value) < 90 else "must be within +-90 deg"


def _one_of(*choices: str) -> Callable[[Any], str | None]:
    return lambda value: None if value in choices else f"must be one of {', '.join(choices)}"


def _camera_source(value: str) -> str | None:
    try:
        parse_source(value)
    except SourceError:
        return "must be v4l2:DEVICE, files:DIR or sim[:ENDPOINT]"
    return None


def _exposure(value) -> str | None:
    if value == "auto" or (isinstance(value, (int, float)) and not isinstance(value, bool)
                           and math.isfinite(value) and 0 < value <= _MAX_EXPOSURE_MS):
        return None
    return f"must be 'auto' or a positive number of milliseconds up to {_MAX_EXPOSURE_MS:g}"


def _within(low: float, high: float) -> Callable[[Any], str | None]:
    return lambda value: None if low <= value <= high else f"must be within [{_show(low)}, {_show(high)}]"


def _show(value: float) -> str:
    """A bound as written: integers in full (2**64 is not 1.84467e+19), floats shortest."""
    return str(value) if isinstance(value, int) else f"{value:g}"


def _not_empty(value: str) -> str | None:
    return None if value.strip() else "must not be empty"


def _api_endpoint(value: str) -> str | None:
    return wire.endpoint_problem(value)


_DEFAULTS = FusionConfig()
_LINK_DEFAULTS = LinkConfig()     # the mcu section's defaults: LinkConfig is their one source
# Range bounds of the keys (docs/configuration.md gives the reason of each): outside them a value
# is mistyped (a unit slipped: mm as m) or makes the code that uses it overflow or allocate
# without bound (fusion.max_history_samples: 720 bytes each, so 100000 is 72 MB).
_MAX_EXPOSURE_MS = 10_000.0
_MAX_HISTORY_SAMPLES = 100_000
# The Canny thresholds apply to the L1 Sobel magnitude, at most 2 x 4 x 255 for 8-bit images:
# above it nothing is an edge.
_MAX_CANNY = 2040.0

SCHEMA: dict[str, dict[str, _Key]] = {
    "robot": {
        "wheel_radius_m": _Key("float", check=_within(0.005, 1.0)),
        "wheel_base_m": _Key("float", check=_within(0.02, 5.0)),
        "ticks_per_rev": _Key("int", check=_within(1, 2**24)),
        "max_wheel_speed_mps": _Key("float", 1.0, _up_to(10.0)),
        "width_m": _Key("float", 0.36, _within(0.02, 5.0)),
    },
    "camera": {
        "calibration": _Key("any"),
        "height_m": _Key("float", check=_positive),
        "pitch_deg": _Key("float", check=_angle_below_90),
        "forward_m": _Key("float", 0.0, _within(-5.0, 5.0)),
        "left_m": _Key("float", 0.0, _within(-5.0, 5.0)),
        "source": _Key("str", "v4l2:/dev/video0", _camera_source),
        "width_px": _Key("int", None, _within(MIN_IMAGE_SIDE_PX, MAX_IMAGE_SIDE_PX)),
        "height_px": _Key("int", None, _within(MIN_IMAGE_SIDE_PX, MAX_IMAGE_SIDE_PX)),
        "fps": _Key("float", 30.0, _within(0.1, 1000.0)),
        "pixel_format": _Key("str", "MJPG", _one_of("MJPG", "YUYV")),
        "exposure": _Key("any", "auto", _exposure),
    },
    "corridor": {
        "width_m": _Key("float", check=_within(0.3, 100.0)),
        "height_m": _Key("float", check=_within(0.3, 100.0)),
        # the end walls, if the corridor has them (navigation refuses goals beyond them; the
        # simulator builds and renders them)
        "start_x_m": _Key("float", None, _within(-1e6, 1e6)),
        "end_x_m": _Key("float", None, _within(-1e6, 1e6)),
    },
    "initial_pose": {
        "x_m": _Key("float", check=_within(-1e6, 1e6)),
        "y_m": _Key("float"),
        "yaw_deg": _Key("float", check=_within(-360.0, 360.0)),
        "x_std_m": _Key("float", _DEFAULTS.x_std_m, _within(1e-6, 1e4)),
        "y_std_m": _Key("float", _DEFAULTS.y_std_m, _within(1e-6, 1e3)),
        "yaw_std_deg": _Key("float", math.degrees(_DEFAULTS.yaw_std_rad), _within(1e-6, 180.0)),
    },
    "mcu": {
        "url": _Key("str", "/dev/ttyACM0", _not_empty),
        "baudrate": _Key("int", _LINK_DEFAULTS.baudrate, _positive),
        "command_rate_hz": _Key("float", 1.0 / _LINK_DEFAULTS.command_period_s, _within(1.0, 1000.0)),
        "command_timeout_s": _Key("float", _LINK_DEFAULTS.cmd_timeout_s, _within(0.01, 10.0)),
        "stale_after_periods": _Key("float", _LINK_DEFAULTS.stale_after_periods, _within(0.5, 1000.0)),
        "transport_latency_s": _Key("float", _LINK_DEFAULTS.transport_latency_s, _within(0.0, 10.0)),
        "stale_after_s": _Key("float", None, _within(0.001, 60.0)),
    },
    "fusion": {
        "wheel_noise_m2_per_m": _Key("float", _DEFAULTS.wheel_noise_m2_per_m, _within(0.0, 1.0)),
        "wheel_scale_walk_per_m": _Key("float", _DEFAULTS.wheel_scale_walk_per_m, _within(0.0, 1.0)),
        "wheel_base_walk_per_m": _Key("float", _DEFAULTS.wheel_base_walk_per_m, _within(0.0, 1.0)),
        "wheel_scale_std": _Key("float", _DEFAULTS.wheel_scale_std, _up_to(1.0)),
        "wheel_base_scale_std": _Key("float", _DEFAULTS.wheel_base_scale_std, _up_to(1.0)),
        "history_s": _Key("float", _DEFAULTS.history_s, _up_to(60.0)),
        "max_history_samples": _Key("int", _DEFAULTS.max_history_samples, _within(2, _MAX_HISTORY_SAMPLES)),
        "max_encoder_gap_s": _Key("float", _DEFAULTS.max_encoder_gap_s, _up_to(60.0)),
        "tick_modulus": _Key("int", _DEFAULTS.tick_modulus, _within(2, 2**63)),
        "vision_valid_probability": _Key("float", _DEFAULTS.vision_valid_probability, _probability),
        "vision_accept_probability": _Key("float", _DEFAULTS.vision_accept_probability, _probability),
        "outlier_yaw_range_deg": _Key("float", math.degrees(_DEFAULTS.outlier_yaw_range_rad), _up_to(360.0)),
        # the defaults are for vision on a real camera (fusion.estimator.CAMERA_VISION_ERROR), not the
        # library's frame-by-frame trust
        "vision_covariance_scale": _Key("float", CAMERA_VISION_ERROR["vision_covariance_scale"], _within(1.0, 1e6)),
        "vision_update_scale": _Key("float", CAMERA_VISION_ERROR["vision_update_scale"], _within(1.0, 1e6)),
        "vision_correlated_share": _Key("float", CAMERA_VISION_ERROR["vision_correlated_share"], _within(0.0, 0.99)),
        "vision_correlation_m": _Key("float", CAMERA_VISION_ERROR["vision_correlation_m"], _within(0.01, 100.0)),
    },
    "vision": {
        # HoughParams' own limits (vision.hough): 4..128 px tiles, 4..1024 angle bins
        "tile_px": _Key("int", 32, _within(8, 128)),
        "n_theta": _Key("int", 64, _within(8, 1024)),
        "canny_low": _Key("float", 40.0, _up_to(_MAX_CANNY)),
        "canny_high": _Key("float", 100.0, _up_to(_MAX_CANNY)),
        # false: no camera is opened and no kernel compiled; the robot runs on odometry alone
        "enabled": _Key("bool", True),
    },
    # the daemon's recording (robotd.recorder); no directory: nothing is recorded
    "log": {
        "directory": _Key("str", None, _not_empty),
        "max_file_bytes": _Key("int", 256 * 2**20, _within(2**20, 2**40)),
        "keep_files": _Key("int", 20, _within(1, 100_000)),
        "frames_every_n": _Key("int", 10, _within(0, 1_000_000)),
        "frame_encoding": _Key("str", "jpeg", _one_of("jpeg", "png", "mono8")),
        "jpeg_quality": _Key("int", 90, _within(1, 100)),
        "flush_interval_s": _Key("float", 0.5, _within(0.01, 1.0)),
    },
    # the daemon's motion limits and stop conditions (robotd.safety)
    "safety": {
        "max_linear_mps": _Key("float", 0.5, _within(0.001, 10.0)),
        "max_angular_radps": _Key("float", 1.5, _within(0.001, 50.0)),
        "max_accel_mps2": _Key("float", 0.5, _within(0.001, 50.0)),
        "odometry_stale_s": _Key("float", 0.25, _within(0.01, 5.0)),
        "health_bound_s": _Key("float", 0.5, _within(0.05, 10.0)),
        # during a goal: the robot stops and the goal fails beyond these (robotd.navigation)
        "max_lateral_std_m": _Key("float", 0.10, _within(0.001, 100.0)),
        "max_yaw_std_deg": _Key("float", 5.0, _within(0.01, 180.0)),
        "max_blind_distance_m": _Key("float", 3.0, _within(0.01, 1e6), nullable=True),
    },
    # goals and missions (robotd.navigation, docs/navigation.md)
    "navigation": {
        "cruise_mps": _Key("float", 0.4, _within(0.01, 10.0)),
        "turn_radps": _Key("float", 1.0, _within(0.01, 50.0)),
        "angular_accel_radps2": _Key("float", 2.0, _within(0.01, 100.0)),
        "wall_margin_m": _Key("float", 0.10, _within(0.0, 10.0)),
        "position_tolerance_m": _Key("float", 0.02, _within(0.001, 10.0)),
        "yaw_tolerance_deg": _Key("float", 1.0, _within(0.01, 90.0)),
        "progress_rate_hz": _Key("float", 2.0, _within(0.1, 50.0)),
        "max_vision_rejections": _Key("int", 15, _within(1, 1_000_000)),
    },
    # the ZeroMQ API (robotd.server, docs/api.md); null endpoints: ipc:// in the runtime directory
    "api": {
        "pub_endpoint": _Key("str", None, _api_endpoint),
        "cmd_endpoint": _Key("str", None, _api_endpoint),
        "pose_decimation": _Key("int", 1, _positive),
        "status_rate_hz": _Key("float", 1.0, _positive),
        "send_hwm_messages": _Key("int", 1000, _positive),
        "receive_hwm_messages": _Key("int", 1000, _positive),
        "max_message_bytes": _Key("int", 65536, _at_least(256)),
        "curve_secret_key_file": _Key("str", None, _not_empty),
        "curve_allow_dir": _Key("str", None, _not_empty),
    },
}
REQUIRED_SECTIONS = ("robot", "camera", "corridor", "initial_pose")


# ---------------------------------------------------------------------------- the result
@dataclass(frozen=True)
class RobotSection:
    """Nominal odometry of the robot (the filter estimates the corrections)."""

    wheel_radius_m: float
    wheel_base_m: float
    ticks_per_rev: int
    max_wheel_speed_mps: float
    width_m: float


@dataclass(frozen=True)
class CameraSection:
    """The camera: calibration at the capture resolution, its mount, and how to open it.

    ``exposure_ms`` is None for automatic exposure.
    """

    calibration: CameraModel
    mount: CameraMount
    source: str
    width_px: int
    height_px: int
    fps: float
    pixel_format: str
    exposure_ms: float | None


@dataclass(frozen=True)
class InitialPose:
    """Where the robot starts, and how sure that is (large std devs = unknown start)."""

    x_m: float
    y_m: float
    yaw_rad: float
    x_std_m: float
    y_std_m: float
    yaw_std_rad: float


@dataclass(frozen=True)
class McuSection:
    """The microcontroller link."""

    url: str
    baudrate: int
    command_rate_hz: float
    command_timeout_s: float
    stale_after_periods: float
    transport_latency_s: float
    stale_after_s: float | None


def link_config(config: RobotConfig) -> LinkConfig:
    """The MCU link's settings from a robot configuration (its ``mcu`` section and the robot's
    speed limit); the one mapping from config keys to :class:`~drivers.mcu.link.LinkConfig`.

    Raises
    ------
    ConfigError
        When the values do not fit together, naming the file and the keys.
    """
    return _link_config(config.source, config.mcu, config.robot)


def _link_config(source: str, mcu: McuSection, robot: RobotSection) -> LinkConfig:
    command_period_s = 1.0 / mcu.command_rate_hz
    if not command_period_s < mcu.command_timeout_s:
        raise ConfigError(f"{source}: mcu.command_timeout_s ({mcu.command_timeout_s:g} s) must be longer than "
                          f"one command period (1 / mcu.command_rate_hz = {command_period_s:g} s), or the MCU "
                          "stops the motors between commands")
    try:
        return LinkConfig(baudrate=mcu.baudrate, cmd_timeout_s=mcu.command_timeout_s,
                          command_period_s=command_period_s, stale_after_periods=mcu.stale_after_periods,
                          transport_latency_s=mcu.transport_latency_s, stale_after_s=mcu.stale_after_s,
                          max_wheel_speed_mps=robot.max_wheel_speed_mps, config_key="mcu.url")
    except ValueError as exc:          # a combination the checks above do not know of
        raise ConfigError(f"{source}: section mcu: {exc}") from None


@dataclass(frozen=True)
class VisionSection:
    """A few line-detection settings, passed to ``vision.hough.HoughParams`` as plain values."""

    tile_px: int
    n_theta: int
    canny_low: float
    canny_high: float
    enabled: bool

    def hough_params(self):
        """These settings as ``vision.hough.HoughParams`` (its other fields at their defaults)."""
        from robotd.vision.hough import HoughParams  # the line kernels load only for tools that detect lines

        return HoughParams(tile_px=self.tile_px, n_theta=self.n_theta, canny_low=self.canny_low,
                           canny_high=self.canny_high)


@dataclass(frozen=True)
class ApiSection:
    """The ZeroMQ API (docs/api.md): where it binds, rates, queue bounds and CURVE files.

    Endpoints are resolved: a null ``pub_endpoint``/``cmd_endpoint`` in the file becomes
    ``ipc://RUNTIME_DIRECTORY/pub.sock``/``cmd.sock`` (``robotd.wire.runtime_directory``). CURVE
    is on when ``curve_secret_key_file`` (the server's ``*.key_secret``) and ``curve_allow_dir``
    (the allowed clients' ``*.key`` files) are set; paths are resolved against the config file.
    """

    pub_endpoint: str
    cmd_endpoint: str
    pose_decimation: int = 1
    status_rate_hz: float = 1.0
    send_hwm_messages: int = 1000
    receive_hwm_messages: int = 1000
    max_message_bytes: int = 65536
    curve_secret_key_file: str | None = None
    curve_allow_dir: str | None = None

    @property
    def curve(self) -> bool:
        """Whether the sockets use CURVE encryption and the client allow-list."""
        return self.curve_secret_key_file is not None

    def check_security(self, source: str = "config") -> None:
        """Refuse a bind other machines could reach without CURVE, and half a CURVE setup.

        Raises
        ------
        ConfigError
            Naming the key at fault.
        """
        if (self.curve_secret_key_file is None) != (self.curve_allow_dir is None):
            given, missing = (("curve_secret_key_file", "curve_allow_dir") if self.curve_allow_dir is None
                              else ("curve_allow_dir", "curve_secret_key_file"))
            raise ConfigError(f"{source}: api.{given} is set but api.{missing} is not (CURVE needs both)")
        for key in ("pub_endpoint", "cmd_endpoint"):
            endpoint = getattr(self, key)
            if not self.curve and not wire.is_loopback_endpoint(endpoint):
                raise ConfigError(f"{source}: api.{key} {endpoint} is reachable from other machines: set "
                                  "api.curve_secret_key_file and api.curve_allow_dir, or bind to 127.0.0.1 or ipc://")


def _api(source: str, base: Path, values: dict) -> ApiSection:
    def resolved(path: str | None) -> str | None:
        return None if path is None else str(base / path)

    api = ApiSection(
        pub_endpoint=values["pub_endpoint"] or wire.default_endpoint("pub"),
        cmd_endpoint=values["cmd_endpoint"] or wire.default_endpoint("cmd"),
        pose_decimation=values["pose_decimation"], status_rate_hz=values["status_rate_hz"],
        send_hwm_messages=values["send_hwm_messages"], receive_hwm_messages=values["receive_hwm_messages"],
        max_message_bytes=values["max_message_bytes"],
        curve_secret_key_file=resolved(values["curve_secret_key_file"]),
        curve_allow_dir=resolved(values["curve_allow_dir"]))
    api.check_security(source)
    return api


@dataclass(frozen=True)
class LogSection:
    """The daemon's recording: where, how big a file grows, how many are kept, which frames.

    ``directory`` None records nothing; ``frames_every_n`` 0 keeps no frames (vision results are
    always recorded).
    """

    directory: str | None
    max_file_bytes: int
    keep_files: int
    frames_every_n: int
    frame_encoding: str
    jpeg_quality: int
    flush_interval_s: float


@dataclass(frozen=True)
class SafetySection:
    """Motion limits applied to every command, and when the daemon stops the wheels by itself."""

    max_linear_mps: float
    max_angular_radps: float
    max_accel_mps2: float
    odometry_stale_s: float
    health_bound_s: float
    max_lateral_std_m: float
    max_yaw_std_deg: float
    max_blind_distance_m: float | None


@dataclass(frozen=True)
class NavigationSection:
    """How goals are driven (robotd.navigation): speeds, tolerances, the wall margin, and where the
    corridor ends (``x_range_m``: the ``corridor.start_x_m``/``end_x_m`` pair, None without end walls)."""

    cruise_mps: float
    turn_radps: float
    angular_accel_radps2: float
    wall_margin_m: float
    position_tolerance_m: float
    yaw_tolerance_deg: float
    progress_rate_hz: float
    max_vision_rejections: int
    x_range_m: tuple[float, float] | None


@dataclass(frozen=True)
class RobotConfig:
    """The whole validated configuration.

    Attributes
    ----------
    source : str
        Where it came from (file path or a label), for messages.
    """

    robot: RobotSection
    camera: CameraSection
    corridor: Corridor
    initial_pose: InitialPose
    fusion: FusionConfig
    mcu: McuSection
    vision: VisionSection
    log: LogSection
    safety: SafetySection
    api: ApiSection
    navigation: NavigationSection
    source: str
    _normalised: dict = field(repr=False)

    def to_dict(self) -> dict:
        """Every key with its value (defaults filled in, calibration inlined), for a log header."""
        return _deep_copy(self._normalised)


# ---------------------------------------------------------------------------- loading
def load_config(path: str | Path) -> RobotConfig:
    """Read and validate a robot configuration file.

    Relative paths inside it (the calibration, a ``files:`` camera source) resolve against the
    file's directory.

    Raises
    ------
    ConfigError
        Naming the file and the key at fault.
    """
    path = Path(path)
    try:
        data = load_yaml(path, "config")    # bounded, UTF-8, plain data only (robotd.yamlfile)
    except YamlFileError as exc:
        raise ConfigError(str(exc)) from None
    if data is None:
        raise ConfigError(f"{path}: the config file is empty")
    return config_from_dict(data, source=str(path), base_dir=path.parent)


def config_from_dict(data: Any, source: str = "config", base_dir: str | Path | None = None) -> RobotConfig:
    """Validate a configuration mapping (as a YAML file or a log header holds it).

    Parameters
    ----------
    data : mapping
        Sections and keys as in ``robotd.example.yaml``. ``camera.calibration`` is a path to a
        camera_info YAML file or the camera_info mapping itself.
    source : str
        Name used in error messages (the file, or e.g. ``"run.log header"``).
    base_dir : path, optional
        Directory relative paths resolve against; without it they resolve against the
        current directory.

    Raises
    ------
    ConfigError
        Naming ``source`` and the key at fault.
    """
    base = Path(base_dir) if base_dir is not None else Path(".")
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping of sections, got {type(data).__name__}")
    try:
        check_plain(data, source)       # a log header's config did not come through the YAML loader
    except YamlFileError as exc:
        raise ConfigError(str(exc)) from None
    _reject_unknown(source, "", data, SCHEMA)
    values: dict[str, dict[str, Any]] = {}
    for section, keys in SCHEMA.items():
        given = data.get(section)
        if given is None and section not in REQUIRED_SECTIONS:
            given = {}
        if not isinstance(given, dict):
            what = "is missing" if given is None else f"must be a mapping, got {given!r:.60}"
            raise ConfigError(f"{source}: section {section} {what}")
        _reject_unknown(source, section + ".", given, keys)
        values[section] = {name: _value(source, f"{section}.{name}", given, name, key)
                           for name, key in keys.items()}

    robot = RobotSection(**values["robot"])
    ends = values["corridor"].copy()
    x_range_m = _corridor_ends(source, ends.pop("start_x_m"), ends.pop("end_x_m"))
    corridor = Corridor(**ends)
    camera, calibration_dict = _camera(source, base, values["camera"], corridor)
    pose = values["initial_pose"]
    initial_pose = InitialPose(pose["x_m"], pose["y_m"], math.radians(pose["yaw_deg"]), pose["x_std_m"],
                               pose["y_std_m"], math.radians(pose["yaw_std_deg"]))
    if not abs(initial_pose.y_m) < corridor.width_m / 2:
        raise ConfigError(f"{source}: initial_pose.y_m must be inside the corridor "
                          f"(|y| < corridor.width_m / 2 = {corridor.width_m / 2:g}), got {initial_pose.y_m:g}")
    vision = VisionSection(**values["vision"])
    if not vision.canny_low < vision.canny_high:
        raise ConfigError(f"{source}: vision.canny_low must be < vision.canny_high, got "
                          f"{vision.canny_low:g} >= {vision.canny_high:g}")
    fusion = _fusion(robot, initial_pose, corridor, values["fusion"])

    normalised = _deep_copy(values)
    normalised["camera"]["calibration"] = calibration_dict
    normalised["camera"]["width_px"] = camera.width_px
    normalised["camera"]["height_px"] = camera.height_px
    normalised["camera"]["source"] = camera.source
    mcu = McuSection(**values["mcu"])
    _link_config(source, mcu, robot)       # refuse values the link would refuse, at load time
    log = LogSection(**values["log"])
    if log.directory is not None and not Path(log.directory).is_absolute():
        log = replace(log, directory=str(base / log.directory))
    navigation = NavigationSection(**values["navigation"], x_range_m=x_range_m)
    if not navigation.cruise_mps <= values["safety"]["max_linear_mps"]:
        raise ConfigError(f"{source}: navigation.cruise_mps must be <= safety.max_linear_mps "
                          f"({values['safety']['max_linear_mps']:g}), got {navigation.cruise_mps:g}")
    if not navigation.turn_radps <= values["safety"]["max_angular_radps"]:
        raise ConfigError(f"{source}: navigation.turn_radps must be <= safety.max_angular_radps "
                          f"({values['safety']['max_angular_radps']:g}), got {navigation.turn_radps:g}")
    if x_range_m is not None and not x_range_m[0] <= initial_pose.x_m <= x_range_m[1]:
        raise ConfigError(f"{source}: initial_pose.x_m must be between corridor.start_x_m and corridor.end_x_m "
                          f"({x_range_m[0]:g}..{x_range_m[1]:g}), got {initial_pose.x_m:g}")
    return RobotConfig(robot, camera, corridor, initial_pose, fusion, mcu,
                       vision, log, SafetySection(**values["safety"]), _api(source, base, values["api"]),
                       navigation, source, normalised)


def _corridor_ends(source: str, start_x_m: float | None, end_x_m: float | None) -> tuple[float, float] | None:
    """The end walls' x (both or neither), at least a metre apart."""
    if start_x_m is None and end_x_m is None:
        return None
    if start_x_m is None or end_x_m is None:
        given, missing = ("start_x_m", "end_x_m") if end_x_m is None else ("end_x_m", "start_x_m")
        raise ConfigError(f"{source}: corridor.{given} is set but corridor.{missing} is not (give both end walls or neither)")
    if not end_x_m - start_x_m >= 1.0:
        raise ConfigError(f"{source}: corridor.end_x_m must be at least 1 m beyond corridor.start_x_m, "
                          f"got {start_x_m:g} and {end_x_m:g}")
    return (start_x_m, end_x_m)


def _reject_unknown(source: str, prefix: str, given: dict, known: dict) -> None:
    for name in given:
        if name not in known:
            close = close_match(name, known)
            hint = f" (did you mean {prefix}{close}?)" if close else f" (known: {', '.join(known)})"
            raise ConfigError(f"{source}: unknown key {prefix}{name}{hint}")


def _value(source: str, where: str, given: dict, name: str, key: _Key) -> Any:
    if name not in given:
        if key.default is _REQUIRED:
            raise ConfigError(f"{source}: {where} is required")
        return key.default
    value = given[name]
    if value is None and (key.default is None or key.nullable):
        return None  # an optional key written out as null, as the example file does
    if key.kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{source}: {where} must be a finite number, got {value!r:.60}")
        value = float(value)
    elif key.kind == "int":
        if isinstance(value, float) and value.is_integer() and abs(value) < 2**63:
            value = int(value)          # 1e3 or 4096.0: the integer the user means
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{source}: {where} must be an integer, got {value!r:.60}")
    elif key.kind == "str" and not isinstance(value, str):
        raise ConfigError(f"{source}: {where} must be a string, got {value!r:.60}")
    elif key.kind == "bool" and not isinstance(value, bool):
        raise ConfigError(f"{source}: {where} must be true or false, got {value!r:.60}")
    # (a null for a key whose default is not null is checked like any value: exposure: null)
    complaint = key.check(value) if key.check is not None else None
    if complaint is not None:
        raise ConfigError(f"{source}: {where} {complaint}, got {value!r:.60}")
    return value


def _camera(source: str, base: Path, values: dict, corridor: Corridor) -> tuple[CameraSection, dict]:
    """The camera section, and the calibration as a camera_info mapping (for ``to_dict``)."""
    calibration = values["calibration"]
    try:
        if isinstance(calibration, str):
            calibration_path = base / calibration
            calibration_dict = read_camera_info(calibration_path)
            model = CameraModel.from_dict(calibration_dict, source=str(calibration_path))
        elif isinstance(calibration, dict):
            calibration_dict = calibration
            model = CameraModel.from_dict(calibration, source="camera.calibration")
        else:
            raise ConfigError(f"{source}: camera.calibration must be a camera_info file path or mapping, "
                              f"got {calibration!r:.60}")
    except CalibrationError as exc:
        raise ConfigError(f"{source}: camera.calibration: {exc}") from None

    width = values["width_px"] if values["width_px"] is not None else model.width_px
    height = values["height_px"] if values["height_px"] is not None else model.height_px
    if (width, height) != (model.width_px, model.height_px):
        # the same lens at another resolution is fine as long as the aspect ratio is kept
        if width * model.height_px != height * model.width_px:
            raise ConfigError(f"{source}: camera.width_px x camera.height_px = {width}x{height} does not "
                              f"have the aspect ratio of the calibration ({model.width_px}x{model.height_px})")
        try:
            model = model.scaled(width, height)
        except CalibrationError as exc:
            raise ConfigError(f"{source}: camera.width_px x camera.height_px = {width}x{height}: {exc}") from None
    if not values["height_m"] < corridor.height_m:
        raise ConfigError(f"{source}: camera.height_m must be below corridor.height_m "
                          f"({corridor.height_m:g}), got {values['height_m']:g}")
    camera_source = values["source"]
    kind, target = parse_source(camera_source)
    if kind == "files" and not Path(target).is_absolute():
        camera_source = f"files:{base / target}"
    exposure = values["exposure"]
    mount = CameraMount(height_m=values["height_m"], pitch_rad=math.radians(values["pitch_deg"]),
                        forward_m=values["forward_m"], left_m=values["left_m"])
    section = CameraSection(model, mount, camera_source, width, height, values["fps"],
                            values["pixel_format"], None if exposure == "auto" else float(exposure))
    return section, calibration_dict


def _fusion(robot: RobotSection, pose: InitialPose, corridor: Corridor, values: dict) -> FusionConfig:
    return FusionConfig(
        wheel_radius_m=robot.wheel_radius_m, wheel_base_m=robot.wheel_base_m,
        ticks_per_rev=robot.ticks_per_rev, tick_modulus=values["tick_modulus"],
        max_wheel_speed_mps=robot.max_wheel_speed_mps, max_encoder_gap_s=values["max_encoder_gap_s"],
        wheel_noise_m2_per_m=values["wheel_noise_m2_per_m"],
        wheel_scale_walk_per_m=values["wheel_scale_walk_per_m"],
        wheel_base_walk_per_m=values["wheel_base_walk_per_m"],
        wheel_scale_std=values["wheel_scale_std"], wheel_base_scale_std=values["wheel_base_scale_std"],
        x_m=pose.x_m, y_m=pose.y_m, yaw_rad=pose.yaw_rad,
        x_std_m=pose.x_std_m, y_std_m=pose.y_std_m, yaw_std_rad=pose.yaw_std_rad,
        history_s=values["history_s"], max_history_samples=values["max_history_samples"],
        vision_valid_probability=values["vision_valid_probability"],
        vision_accept_probability=values["vision_accept_probability"],
        outlier_yaw_range_rad=math.radians(values["outlier_yaw_range_deg"]),
        vision_covariance_scale=values["vision_covariance_scale"], vision_update_scale=values["vision_update_scale"],
        vision_correlated_share=values["vision_correlated_share"], vision_correlation_m=values["vision_correlation_m"],
        # an outlier's lateral position is anywhere across the corridor
        outlier_lateral_range_m=corridor.width_m)


def _deep_copy(value: Any) -> Any:
    """Copy of nested dicts/lists of plain values (numpy scalars and arrays become lists/floats)."""
    if isinstance(value, dict):
        return {key: _deep_copy(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_deep_copy(item) for item in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value
