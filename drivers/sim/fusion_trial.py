"""A simulated trial of the estimator: the plant drives lanes and a turn-around, vision is synthesised
from the true pose, and the fused estimate is scored against the truth.

``python -m robotd.tools.eval.fusion`` runs and reports many trials; the tests run a few. The plant's
wheel radii are off by +-2 % and its wheel base by +-3 % (drawn per seed), with slip and encoder
quantisation; vision reports the true yaw and lateral position with 0.3 deg / 1.5 cm noise,
outliers, and a delay of several encoder periods; the run is scored at 10 Hz: RMS errors, the
odometry-only errors, when each parameter settles, and the full-state NEES.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from robotd.angles import wrap_angle
from robotd.drivers.sim.mission import CRUISE_MPS, lane_following_command
from robotd.drivers.sim.plant import DiffDrivePlant, PlantParams
from robotd.fusion.estimator import Estimator, FusionConfig

NOMINAL_RADIUS_M = 0.05
NOMINAL_BASE_M = 0.30
TICKS_PER_REV = 2048
CAMERA_HALF_FOV_RAD = math.radians(30.0)    # vanishing point out of view beyond this yaw

VISION_YAW_STD_RAD = math.radians(0.3)
VISION_LATERAL_STD_M = 0.015
OUTLIER_FRACTION = 0.05

# The realistic vision error (issue 11), in units of the reported standard deviations: each frame
# shows, with probability sqrt(REALISTIC_CORRELATED_SHARE), the error of the scene in view, which
# is renewed (the scene has changed) with probability 1 - exp(-dt / REALISTIC_CORRELATION_S) between
# frames dt apart, and otherwise an error of its own (sensor noise, a line in that frame alone).
# Every error is a scaled Student-t draw, so each frame's error has exactly that marginal and the
# autocorrelation at lag dt is share x exp(-dt / tau). Where the figures come from:
# - the marginal: the pipeline's yaw error over its reported std on the York Urban shared half
#   (``python -m robotd.tools.eval.vp_real``, no prior, 47 accepted of 51: median |z| 0.73, 6.4 %
#   beyond 3, none beyond 5, max 3.70; even half 0.62 / 8.3 % / 3.70, odd half 0.82 / 4.3 % / 3.45).
#   1.07 x Student-t with 3 dof takes the worse half's median (0.82) and gives 6.8 % beyond 3, 1.9 %
#   beyond 5 and 4 % beyond the observed max (a heavier tail than the photographs show: conservative);
#   variance 3.43. Applied to the lateral position alike, for want of real lateral figures (on the
#   renders the lateral |z| is smaller than the yaw's: median 0.16 against 0.32).
# - the correlation: rendered runs, vision against the truth (``python -m
#   robotd.tools.eval.vision_correlation``): 320x240 at 15 fps share 0.27 (yaw) / 0.30 (lateral),
#   tau 1.12 s; 640x480 at 30 fps share 0.37 / 0.26, tau 0.17-0.24 s. Share 0.30 and the longest tau,
#   1.1 s, are taken (the longer, the less a stream of frames is worth: conservative).
# - the scale (what vision reports with each frame): a corridor robot's camera looks along the
#   corridor, so the corridor's vanishing point is near the image centre (within the camera's half
#   field of view, and within 20 deg while the mission weaves): the York Urban images of that kind are
#   the "forward" group of ``eval.vp_real`` (a true direction within 25 deg of the optical axis, 23
#   images), for which the pipeline reports a median yaw std of 0.245 deg (the focal-length term,
#   84-88 % of the variance, grows with sin 2 yaw and is small near the axis): 0.25 deg. Their errors
#   are milder than the model says (median 0.13-0.16 deg, halves 0.10 / 0.13-0.18; median |z|
#   0.47-0.56, halves up to 0.78, none beyond 3, against the model's 0.205 deg, 0.82 and 6.8 %): the
#   Student-t fitted to all images is kept as a margin. The lateral std 1.5 cm, as for independent
#   vision. The "stress" model reports 0.35 deg instead: all images' median error (0.29 deg) over
#   the model's median |z| (0.82), images looking at least 25 deg sideways included (median |z|
#   0.93-1.01, 12-16 % beyond 3), which a corridor robot does not take.
REALISTIC_T_DOF = 3.0
REALISTIC_T_SCALE = 1.07
REALISTIC_CORRELATED_SHARE = 0.30
REALISTIC_CORRELATION_S = 1.1
REALISTIC_YAW_STD_RAD = math.radians(0.25)
STRESS_YAW_STD_RAD = math.radians(0.35)
# The Bayesian test's Mahalanobis limit for a converged filter fed that vision, in units of the
# Student-t's scale (d^2 < 2 ln(p0 / (1 - p0) / (2 pi V sqrt|S|)) with p0 0.9, V = pi x 2 m and
# sqrt|S| of a frame of it): errors beyond it are rejected.
GATE_LIMIT_Z = 3.75
VISION_MODELS = ("independent", "realistic", "stress")
# the reported yaw std of each model (the realistic ones share SceneError)
VISION_YAW_STD_RAD_BY_MODEL = {"independent": VISION_YAW_STD_RAD, "realistic": REALISTIC_YAW_STD_RAD,
                               "stress": STRESS_YAW_STD_RAD}
# vision's "never confidently wrong" requirement (issue 11): an accepted yaw off by more than 2 deg reports
# a std of at least 0.5 deg (robotd.tools.eval.consistency's WRONG_YAW_RAD and CONFIDENT_YAW_STD_RAD, the
# rule the vision evaluations check; not imported, the simulator sits below the tools)
CONFIDENTLY_WRONG_YAW_RAD, CONFIDENT_YAW_STD_RAD = math.radians(2.0), math.radians(0.5)
# a measurement off by more than this is a gross error (the vision issue's threshold): the test
# should reject it
GROSS_YAW_RAD, GROSS_LATERAL_M = math.radians(3.0), 0.15

# Parameter "settled" thresholds (relative errors that must hold from then to the end).
SETTLE_BASE = 0.01
SETTLE_RATIO = 0.002
SETTLE_COMMON = 0.01


@dataclass(frozen=True)
class RunSpec:
    """One simulated run."""

    seed: int
    duration_s: float = 60.0
    encoder_rate_hz: float = 1000.0
    vision_rate_hz: float = 15.0
    vision_delay_s: float = 0.06      # image processing time: several encoder periods
    slip_std: float = 0.005           # fractional slip of each wheel per plant step
    shipped_tuning: bool = False      # FusionConfig's default noise and priors instead of matched ones
    vision_model: str = "independent"  # one of VISION_MODELS
    vision_covariance_scale: float = 1.0    # FusionConfig.vision_covariance_scale of the filter
    vision_update_scale: float = 1.0        # FusionConfig.vision_update_scale of the filter
    vision_correlation_s: float = REALISTIC_CORRELATION_S   # tau of the realistic model
    vision_correlated_share: float = 0.0    # FusionConfig.vision_correlated_share of the filter
    vision_correlation_m: float = 0.5       # FusionConfig.vision_correlation_m of the filter
    wait_localised: bool = True             # stand until the filter accepts an image, as the daemon does


@dataclass
class RunResult:
    """Errors and parameter traces of one run (times in seconds)."""

    spec: RunSpec
    true_scales: tuple[float, float, float]        # k_r, k_l, k_b the filter should find
    lateral_rms_m: float
    yaw_rms_rad: float
    yaw_rms_steady_rad: float                      # the same outside the first 5 s and the turn-around
    yaw_rms_turn_rad: float                        # the same over the turn-around (TURN_WINDOW_S from its start)
    odom_lateral_rms_m: float
    odom_yaw_rms_rad: float
    odom_final_lateral_m: float
    base_error: float                              # final relative error of the wheel base
    common_scale_error: float                      # final relative error of (k_r + k_l) / 2
    settle_s: dict[str, float]                     # time each parameter settles (nan: never)
    nees: np.ndarray                               # (T,) full-state NEES at the evaluation times
    normalised_sq: np.ndarray                      # (6,) mean of error_i^2 / P_ii over time
    gross_rejected: int                            # measurements off by > 3 deg or 15 cm, rejected
    gross_accepted: int                            # ... and accepted by the test
    counters: dict[str, int] = field(default_factory=dict)
    standing_s: float = 0.0                        # stood before the first accepted image (wait_localised)


def student_t_density(t: np.ndarray, dof: float) -> np.ndarray:
    """The density of a Student-t variable with ``dof`` degrees of freedom at ``t``."""
    norm = math.gamma((dof + 1.0) / 2.0) / (math.sqrt(dof * math.pi) * math.gamma(dof / 2.0))
    return norm * (1.0 + t**2 / dof) ** (-(dof + 1.0) / 2.0)


class SceneError:
    """The realistic model's normalised vision error [yaw, lateral] (see REALISTIC_CORRELATED_SHARE).

    ``yaw_limit_z`` bounds the yaw error, in reported std devs: a draw beyond it is drawn again
    (:func:`yaw_limit_z`: what the vision pipeline is required never to report).
    """

    def __init__(self, rng: np.random.Generator, correlation_s: float = REALISTIC_CORRELATION_S,
                 yaw_limit_z: float = math.inf):
        self.rng, self.correlation_s, self.yaw_limit_z = rng, correlation_s, yaw_limit_z
        self.t_s = -math.inf
        self.scene = np.zeros(2)

    def _draw(self) -> np.ndarray:
        while True:
            z = REALISTIC_T_SCALE * self.rng.standard_t(REALISTIC_T_DOF, size=2)
            if abs(z[0]) <= self.yaw_limit_z:
                return z

    def at(self, t_s: float) -> np.ndarray:
        """The error (2,) of a frame exposed at ``t_s`` (times in increasing order)."""
        if self.rng.random() >= math.exp(-(t_s - self.t_s) / self.correlation_s):
            self.scene = self._draw()
        self.t_s = t_s
        if self.rng.random() < math.sqrt(REALISTIC_CORRELATED_SHARE):
            return self.scene
        return self._draw()

    @staticmethod
    def variance() -> float:
        """E[z^2] of one frame's error (the Student-t's variance)."""
        return REALISTIC_T_SCALE**2 * REALISTIC_T_DOF / (REALISTIC_T_DOF - 2.0)

    @staticmethod
    def accepted_variance(limit_z: float = GATE_LIMIT_Z) -> float:
        """E[z^2 | |z| < limit_z x REALISTIC_T_SCALE]: the variance of the errors the test lets through
        when it sees each frame with the Student-t's scale (its tail beyond is rejected as gross)."""
        t = np.linspace(0.0, limit_z, 100_001)
        density = student_t_density(t, REALISTIC_T_DOF)
        return REALISTIC_T_SCALE**2 * float(np.trapezoid(t**2 * density, t) / np.trapezoid(density, t))


def yaw_limit_z(yaw_std_rad: float) -> float:
    """The largest yaw error, in units of the reported ``yaw_std_rad``, a realistic model draws.

    Vision is required never to be confidently wrong (issue 11; checked on York Urban and the renders
    by ``robotd.tools.eval.consistency.confidently_wrong``): an accepted yaw off by more than
    :data:`CONFIDENTLY_WRONG_YAW_RAD` comes with a reported std of at least
    :data:`CONFIDENT_YAW_STD_RAD`. A model reporting less than that for every frame must then not
    be off by more: its Student-t is cut there (at 0.25 deg, 8 std devs: 0.5 % of the draws; the
    tail beyond is what the pipeline reports with a larger std or not at all). Unbounded otherwise.
    """
    return CONFIDENTLY_WRONG_YAW_RAD / yaw_std_rad if yaw_std_rad < CONFIDENT_YAW_STD_RAD else math.inf


def realistic_filter_scales(vision_rate_hz: float, correlation_s: float = REALISTIC_CORRELATION_S
                            ) -> tuple[float, float]:
    """(vision_covariance_scale, vision_update_scale) of a filter that knows the realistic model.

    The test sees each frame with the Student-t's scale (REALISTIC_T_SCALE^2 x R), so the tail
    beyond GATE_LIMIT_Z of it is rejected; the update weighs what passes by its variance
    (:meth:`SceneError.accepted_variance`) times what the correlation costs a stream at this rate
    (:func:`stream_covariance_scale`).
    """
    covariance_scale = REALISTIC_T_SCALE**2
    return covariance_scale, stream_covariance_scale(vision_rate_hz, SceneError.accepted_variance() / covariance_scale,
                                                     correlation_s=correlation_s)


def scene_filter_config(limit_z: float = GATE_LIMIT_Z) -> dict[str, float]:
    """FusionConfig's vision-error fields for a filter with scene-error states fed the realistic model.

    A Gaussian with the model's second moments: the scene's part keeps the Student-t's whole
    variance (share x variance: every frame of the scene shows the same error, so the test cannot
    reject it as a tail), a frame's own part the variance of what the test lets through ((1 - share)
    x :meth:`SceneError.accepted_variance`); the covariance scale is their sum, the filter's share
    the scene's part of it, and the correlation length tau at the mission's cruise speed.
    """
    scene = REALISTIC_CORRELATED_SHARE * SceneError.variance()
    own = (1.0 - REALISTIC_CORRELATED_SHARE) * SceneError.accepted_variance(limit_z)
    return {"vision_covariance_scale": scene + own, "vision_update_scale": 1.0,
            "vision_correlated_share": scene / (scene + own),
            "vision_correlation_m": REALISTIC_CORRELATION_S * CRUISE_MPS}


def with_vision_error(spec: RunSpec, vision_error: dict[str, float]) -> RunSpec:
    """``spec`` with the filter's four vision-error fields from a mapping such as
    :data:`robotd.fusion.estimator.CAMERA_VISION_ERROR` or :func:`scene_filter_config`'s."""
    return replace(spec, vision_covariance_scale=vision_error["vision_covariance_scale"],
                   vision_update_scale=vision_error["vision_update_scale"],
                   vision_correlated_share=vision_error["vision_correlated_share"],
                   vision_correlation_m=vision_error["vision_correlation_m"])


def stream_covariance_scale(vision_rate_hz: float, error_variance: float = 1.0,
                            correlated_share: float = REALISTIC_CORRELATED_SHARE,
                            correlation_s: float = REALISTIC_CORRELATION_S) -> float:
    """The ``FusionConfig.vision_covariance_scale`` for a stream of frames whose normalised errors
    have variance ``error_variance`` and autocorrelation share x phi^k at k frames (phi =
    exp(-1 / (rate x tau))): the variance of a long average of such frames over that of
    independent unit-variance ones, error_variance x (1 + 2 share phi / (1 - phi))."""
    phi = math.exp(-1.0 / (vision_rate_hz * correlation_s))
    return error_variance * (1.0 + 2.0 * correlated_share * phi / (1.0 - phi))


def vision_measurement(pose: tuple[float, float, float], rng: np.random.Generator,
                       scene: SceneError | None = None, t_s: float = 0.0,
                       yaw_std_rad: float = REALISTIC_YAW_STD_RAD) -> tuple[float, float] | None:
    """(yaw_rad, lateral_m) as vision reports it for a true pose, an outlier, or None if blind.

    Without ``scene`` the noise is independent Gaussian with the reported std devs; with it, the
    scene's error at ``t_s`` times the reported std devs of a realistic model (``yaw_std_rad``:
    :data:`REALISTIC_YAW_STD_RAD` or :data:`STRESS_YAW_STD_RAD`; :func:`reported_covariance`).
    """
    _, y, yaw = pose
    if abs(math.sin(yaw)) > math.sin(CAMERA_HALF_FOV_RAD):
        return None
    if rng.random() < OUTLIER_FRACTION:
        # a wrong vanishing point or a baseboard taken for the corner
        return rng.uniform(-0.3, 0.3), rng.uniform(-1.0, 1.0)
    facing_back = math.cos(yaw) < 0
    yaw_meas = wrap_angle(yaw - math.pi) if facing_back else yaw
    lateral = -y if facing_back else y
    if scene is not None:
        z = scene.at(t_s)
        return yaw_meas + z[0] * yaw_std_rad, lateral + z[1] * VISION_LATERAL_STD_M
    return (yaw_meas + rng.normal(0.0, VISION_YAW_STD_RAD),
            lateral + rng.normal(0.0, VISION_LATERAL_STD_M))


def reported_covariance(vision_model: str) -> np.ndarray:
    """The covariance (2, 2) that simulated vision reports with each measurement."""
    return np.diag([VISION_YAW_STD_RAD_BY_MODEL[vision_model] ** 2, VISION_LATERAL_STD_M**2])


def is_gross(pose: tuple[float, float, float], measured: tuple[float, float]) -> bool:
    """Whether a simulated measurement is off the truth by more than GROSS_YAW_RAD or GROSS_LATERAL_M."""
    _, y, yaw = pose
    back = math.cos(yaw) < 0
    yaw_error = wrap_angle(measured[0] - (wrap_angle(yaw - math.pi) if back else yaw))
    return abs(yaw_error) > GROSS_YAW_RAD or abs(measured[1] - (-y if back else y)) > GROSS_LATERAL_M


#: The turn-around's window for its own yaw RMS: the spin (about 4 s), most of it with the corridor out
#: of view, and the first frames after it. Its error is the wheel ratio (k_r + k_l) / (2 k_b)'s error
#: before the turn times the angle turned blind: what the lane changes have taught the filter by then.
TURN_WINDOW_S = 5.0


def turn_start_s(spec: RunSpec) -> float:
    """When the run's turn-around in place begins (it takes about 4 s at the mission's speed)."""
    return 0.5 * spec.duration_s - 3.0


def settle_time(times: np.ndarray, relative_error: np.ndarray, threshold: float) -> float:
    """First time after which |error| stays below the threshold to the end (nan if it never does)."""
    outside = np.nonzero(np.abs(relative_error) >= threshold)[0]
    if outside.size == 0:
        return float(times[0])
    if outside[-1] == times.size - 1:
        return float("nan")
    return float(times[outside[-1] + 1])


@dataclass
class _Trial:
    """The set-up of one run: the true scales, the plant and the filter."""

    scales: np.ndarray              # (3,) true k_r, k_l, k_b
    plant: DiffDrivePlant
    estimator: Estimator
    rng: np.random.Generator
    scene: SceneError | None        # the realistic vision error, None for independent errors


def _set_up(spec: RunSpec) -> _Trial:
    """Draw the run's true scales and start pose; build the plant and the filter."""
    rng = np.random.default_rng(spec.seed)
    dt_s = 1.0 / spec.encoder_rate_hz          # the plant steps once per encoder sample
    scale_r = 1.0 + rng.choice([-0.02, 0.02])
    scale_l = 1.0 + rng.choice([-0.02, 0.02])
    scale_b = 1.0 + rng.choice([-0.03, 0.03])
    params = PlantParams(nominal_wheel_radius_m=NOMINAL_RADIUS_M,
                         left_wheel_radius_m=NOMINAL_RADIUS_M * scale_l,
                         right_wheel_radius_m=NOMINAL_RADIUS_M * scale_r,
                         wheel_base_m=NOMINAL_BASE_M * scale_b, ticks_per_rev=TICKS_PER_REV,
                         slip_std=spec.slip_std)
    # Unless the shipped defaults are asked for, the filter's prior matches how this evaluation
    # draws the truth (scale errors of 2 %, a base error of 3 %, the start pose from the initial
    # std devs), so NEES tests consistency; its odometry noise matches the plant's slip per metre
    # (slip_std^2 x travel per plant step).
    if spec.vision_model not in VISION_MODELS:
        raise ValueError(f"RunSpec.vision_model must be one of {VISION_MODELS}, got {spec.vision_model!r}")
    if spec.shipped_tuning:
        config = FusionConfig(wheel_radius_m=NOMINAL_RADIUS_M, wheel_base_m=NOMINAL_BASE_M,
                              ticks_per_rev=TICKS_PER_REV, vision_covariance_scale=spec.vision_covariance_scale,
                              vision_update_scale=spec.vision_update_scale,
                              vision_correlated_share=spec.vision_correlated_share,
                              vision_correlation_m=spec.vision_correlation_m)
    else:
        config = FusionConfig(wheel_radius_m=NOMINAL_RADIUS_M, wheel_base_m=NOMINAL_BASE_M,
                              ticks_per_rev=TICKS_PER_REV, wheel_scale_std=0.02, wheel_base_scale_std=0.03,
                              wheel_noise_m2_per_m=spec.slip_std**2 * CRUISE_MPS * dt_s,
                              vision_covariance_scale=spec.vision_covariance_scale,
                              vision_update_scale=spec.vision_update_scale,
                              vision_correlated_share=spec.vision_correlated_share,
                              vision_correlation_m=spec.vision_correlation_m)
    x, y, yaw = rng.normal(0.0, [config.x_std_m, config.y_std_m, config.yaw_std_rad])
    plant = DiffDrivePlant(params, float(x), float(y), float(yaw), rng=np.random.default_rng(spec.seed + 1000))
    scene = (SceneError(np.random.default_rng([spec.seed, 3]), spec.vision_correlation_s,
                        yaw_limit_z(VISION_YAW_STD_RAD_BY_MODEL[spec.vision_model]))
             if spec.vision_model != "independent" else None)
    return _Trial(np.array([scale_r, scale_l, scale_b]), plant, Estimator(config), rng, scene)


@dataclass
class _Trace:
    """What is scored at each evaluation time (10 Hz)."""

    times: list[float] = field(default_factory=list)
    errors: list[np.ndarray] = field(default_factory=list)          # (6,) state minus truth
    odom_errors: list[tuple[float, float]] = field(default_factory=list)
    nees: list[float] = field(default_factory=list)
    normalised_sq: list[np.ndarray] = field(default_factory=list)
    params: list[np.ndarray] = field(default_factory=list)          # (3,) k_r, k_l, k_b
    gross: list[int] = field(default_factory=lambda: [0, 0])        # gross errors [rejected, accepted]

    def score(self, t_s: float, trial: _Trial) -> None:
        estimate = trial.estimator.estimate
        x, y, yaw = trial.plant.pose
        error = estimate.state - np.array([x, y, yaw, *trial.scales])
        error[2] = wrap_angle(error[2])
        self.times.append(t_s)
        self.errors.append(error)
        odom = estimate.odom_pose
        self.odom_errors.append((odom[1] - y, wrap_angle(odom[2] - yaw)))
        self.nees.append(float(error @ np.linalg.solve(estimate.cov, error)))
        self.normalised_sq.append(error**2 / np.diag(estimate.cov))
        self.params.append(estimate.state[3:].copy())


def _drive(spec: RunSpec, trial: _Trial) -> tuple[_Trace, float]:
    """Step the plant once per encoder sample, feed encoders and delayed vision, score at 10 Hz.

    With ``spec.wait_localised`` the robot stands until the filter has accepted an image, as the
    daemon's localisation guard (``robotd.navigation.guard``: ``not_localised``) holds a goal until
    then, and the run is ``spec.duration_s`` of driving from there, scored on the driving time.
    Returns the trace and the time stood before driving, seconds.
    """
    dt_s = 1.0 / spec.encoder_rate_hz
    plant, estimator, rng = trial.plant, trial.estimator, trial.rng
    R = reported_covariance(spec.vision_model)
    yaw_std_rad = VISION_YAW_STD_RAD_BY_MODEL[spec.vision_model]
    steps_per_frame = max(1, round(spec.encoder_rate_hz / spec.vision_rate_hz))
    delay_steps = round(spec.vision_delay_s / dt_s)
    jitter_steps = round(0.02 / dt_s) + 1              # up to 20 ms more processing time
    eval_every = max(1, round(0.1 / dt_s))             # score at 10 Hz
    turn_at_s = turn_start_s(spec)
    turned = False
    pending: list[tuple[int, float, float, float, bool]] = []   # (arrival step, t_capture, yaw, lateral, gross)
    trace = _Trace()
    left, right = plant.ticks
    estimator.add_encoder(0.0, left, right)
    start_step = None if spec.wait_localised else 0   # the step from which the robot drives
    run_steps = round(spec.duration_s / dt_s)
    step = 0
    while start_step is None or step < start_step + run_steps:
        step += 1
        t = step * dt_s
        if start_step is None:
            plant.step(dt_s, 0.0, 0.0)
        else:
            t_drive = (step - start_step) * dt_s
            left_cmd, right_cmd, spinning = lane_following_command(plant.pose, t_drive, turn_at_s, turned,
                                                                   NOMINAL_BASE_M)
            if spinning and math.cos(plant.pose[2]) < -0.999:
                turned = True
            plant.step(dt_s, left_cmd, right_cmd)
        # a frame exposed now, with a jittered processing time
        if step % steps_per_frame == 0:
            measured = vision_measurement(plant.pose, rng, trial.scene, t, yaw_std_rad)
            if measured is not None:
                arrival = step + delay_steps + int(rng.integers(0, jitter_steps))
                pending.append((arrival, t, measured[0], measured[1], is_gross(plant.pose, measured)))
        left, right = plant.ticks
        estimator.add_encoder(t, left, right)
        for item in [p for p in pending if p[0] <= step]:
            decision = estimator.add_vision(item[1], item[2], item[3], R)
            if item[4]:
                trace.gross[decision.accepted] += 1
            pending.remove(item)
            if start_step is None and decision.accepted:
                start_step = step
        if start_step is not None and step > start_step and (step - start_step) % eval_every == 0:
            trace.score((step - start_step) * dt_s, trial)
    return trace, start_step * dt_s


def simulate(spec: RunSpec) -> RunResult:
    """Drive one run and score the estimator against the truth."""
    trial = _set_up(spec)
    trace, standing_s = _drive(spec, trial)
    scale_r, scale_l, scale_b = trial.scales
    times, errors = np.array(trace.times), np.array(trace.errors)
    odom_errors, params = np.array(trace.odom_errors), np.array(trace.params)
    base_rel = params[:, 2] / scale_b - 1.0
    ratio_rel = (params[:, 0] / params[:, 1]) / (scale_r / scale_l) - 1.0
    common_rel = (params[:, 0] + params[:, 1]) / (scale_r + scale_l) - 1.0
    # outside the start (the first images correct a 2 deg prior) and the turn-around with the 8 s after
    steady = (times >= 5.0) & ~((times >= turn_start_s(spec)) & (times < turn_start_s(spec) + 8.0))
    turn = (times >= turn_start_s(spec)) & (times < turn_start_s(spec) + TURN_WINDOW_S)
    return RunResult(
        spec=spec, true_scales=(float(scale_r), float(scale_l), float(scale_b)),
        lateral_rms_m=float(np.sqrt(np.mean(errors[:, 1] ** 2))),
        yaw_rms_rad=float(np.sqrt(np.mean(errors[:, 2] ** 2))),
        yaw_rms_steady_rad=float(np.sqrt(np.mean(errors[steady, 2] ** 2))),
        yaw_rms_turn_rad=float(np.sqrt(np.mean(errors[turn, 2] ** 2))),
        odom_lateral_rms_m=float(np.sqrt(np.mean(odom_errors[:, 0] ** 2))),
        odom_yaw_rms_rad=float(np.sqrt(np.mean(odom_errors[:, 1] ** 2))),
        odom_final_lateral_m=float(abs(odom_errors[-1, 0])),
        base_error=float(base_rel[-1]), common_scale_error=float(common_rel[-1]),
        settle_s={"k_b": settle_time(times, base_rel, SETTLE_BASE),
                  "k_r/k_l": settle_time(times, ratio_rel, SETTLE_RATIO),
                  "(k_r+k_l)/2": settle_time(times, common_rel, SETTLE_COMMON)},
        nees=np.array(trace.nees), normalised_sq=np.mean(trace.normalised_sq, axis=0),
        gross_rejected=trace.gross[0], gross_accepted=trace.gross[1],
        counters=trial.estimator.counters, standing_s=standing_s)


def chi2_quantile(p: float, dof: float) -> float:
    """Wilson-Hilferty approximation of the chi-square quantile (good to ~1 % for dof >= 10)."""
    z = math.sqrt(2.0) * _erfinv(2.0 * p - 1.0)
    h = 2.0 / (9.0 * dof)
    return dof * (1.0 - h + z * math.sqrt(h)) ** 3


def _erfinv(y: float) -> float:
    """Inverse error function by Newton's method on math.erf."""
    x = 0.0
    for _ in range(50):
        step = (math.erf(x) - y) / (2.0 / math.sqrt(math.pi) * math.exp(-x * x))
        x -= step
        if abs(step) < 1e-14:
            break
    return x


def nees_summary(results: list[RunResult]) -> tuple[float, float, float, float]:
    """Average NEES over runs and time, its 95 % bounds, and the fraction of times within them.

    At each evaluation time the NEES averaged over the M runs times M is chi-square with 6 M
    degrees of freedom for a consistent filter; the bounds are for that run-average.
    """
    length = min(r.nees.size for r in results)
    stack = np.array([r.nees[:length] for r in results])
    runs = len(results)
    dof = 6 * runs
    low, high = chi2_quantile(0.025, dof) / runs, chi2_quantile(0.975, dof) / runs
    per_time = stack.mean(axis=0)
    inside = float(np.mean((per_time >= low) & (per_time <= high)))
    return float(stack.mean()), low, high, inside
