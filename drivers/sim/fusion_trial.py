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
from dataclasses import dataclass, field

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


@dataclass
class RunResult:
    """Errors and parameter traces of one run (times in seconds)."""

    spec: RunSpec
    true_scales: tuple[float, float, float]        # k_r, k_l, k_b the filter should find
    lateral_rms_m: float
    yaw_rms_rad: float
    odom_lateral_rms_m: float
    odom_yaw_rms_rad: float
    odom_final_lateral_m: float
    base_error: float                              # final relative error of the wheel base
    common_scale_error: float                      # final relative error of (k_r + k_l) / 2
    settle_s: dict[str, float]                     # time each parameter settles (nan: never)
    nees: np.ndarray                               # (T,) full-state NEES at the evaluation times
    normalised_sq: np.ndarray                      # (6,) mean of error_i^2 / P_ii over time
    counters: dict[str, int] = field(default_factory=dict)


def vision_measurement(pose: tuple[float, float, float], rng: np.random.Generator
                       ) -> tuple[float, float] | None:
    """(yaw_rad, lateral_m) as vision reports it for a true pose, an outlier, or None if blind."""
    _, y, yaw = pose
    if abs(math.sin(yaw)) > math.sin(CAMERA_HALF_FOV_RAD):
        return None
    if rng.random() < OUTLIER_FRACTION:
        # a wrong vanishing point or a baseboard taken for the corner
        return rng.uniform(-0.3, 0.3), rng.uniform(-1.0, 1.0)
    facing_back = math.cos(yaw) < 0
    yaw_meas = wrap_angle(yaw - math.pi) if facing_back else yaw
    lateral = -y if facing_back else y
    return (yaw_meas + rng.normal(0.0, VISION_YAW_STD_RAD),
            lateral + rng.normal(0.0, VISION_LATERAL_STD_M))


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
    if spec.shipped_tuning:
        config = FusionConfig(wheel_radius_m=NOMINAL_RADIUS_M, wheel_base_m=NOMINAL_BASE_M,
                              ticks_per_rev=TICKS_PER_REV)
    else:
        config = FusionConfig(wheel_radius_m=NOMINAL_RADIUS_M, wheel_base_m=NOMINAL_BASE_M,
                              ticks_per_rev=TICKS_PER_REV, wheel_scale_std=0.02, wheel_base_scale_std=0.03,
                              wheel_noise_m2_per_m=spec.slip_std**2 * CRUISE_MPS * dt_s)
    x, y, yaw = rng.normal(0.0, [config.x_std_m, config.y_std_m, config.yaw_std_rad])
    plant = DiffDrivePlant(params, float(x), float(y), float(yaw), rng=np.random.default_rng(spec.seed + 1000))
    return _Trial(np.array([scale_r, scale_l, scale_b]), plant, Estimator(config), rng)


@dataclass
class _Trace:
    """What is scored at each evaluation time (10 Hz)."""

    times: list[float] = field(default_factory=list)
    errors: list[np.ndarray] = field(default_factory=list)          # (6,) state minus truth
    odom_errors: list[tuple[float, float]] = field(default_factory=list)
    nees: list[float] = field(default_factory=list)
    normalised_sq: list[np.ndarray] = field(default_factory=list)
    params: list[np.ndarray] = field(default_factory=list)          # (3,) k_r, k_l, k_b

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


def _drive(spec: RunSpec, trial: _Trial) -> _Trace:
    """Step the plant once per encoder sample, feed encoders and delayed vision, score at 10 Hz."""
    dt_s = 1.0 / spec.encoder_rate_hz
    plant, estimator, rng = trial.plant, trial.estimator, trial.rng
    R = np.diag([VISION_YAW_STD_RAD**2, VISION_LATERAL_STD_M**2])
    steps_per_frame = max(1, round(spec.encoder_rate_hz / spec.vision_rate_hz))
    delay_steps = round(spec.vision_delay_s / dt_s)
    jitter_steps = round(0.02 / dt_s) + 1              # up to 20 ms more processing time
    eval_every = max(1, round(0.1 / dt_s))             # score at 10 Hz
    turn_at_s = 0.5 * spec.duration_s - 3.0
    turned = False
    pending: list[tuple[int, float, float, float]] = []     # (arrival step, t_capture, yaw, lateral)
    trace = _Trace()
    left, right = plant.ticks
    estimator.add_encoder(0.0, left, right)
    for step in range(1, round(spec.duration_s / dt_s) + 1):
        t = step * dt_s
        left_cmd, right_cmd, spinning = lane_following_command(plant.pose, t, turn_at_s, turned, NOMINAL_BASE_M)
        if spinning and math.cos(plant.pose[2]) < -0.999:
            turned = True
        plant.step(dt_s, left_cmd, right_cmd)
        # a frame exposed now, with a jittered processing time
        if step % steps_per_frame == 0:
            measured = vision_measurement(plant.pose, rng)
            if measured is not None:
                arrival = step + delay_steps + int(rng.integers(0, jitter_steps))
                pending.append((arrival, t, measured[0], measured[1]))
        left, right = plant.ticks
        estimator.add_encoder(t, left, right)
        for item in [p for p in pending if p[0] <= step]:
            estimator.add_vision(item[1], item[2], item[3], R)
            pending.remove(item)
        if step % eval_every == 0:
            trace.score(t, trial)
    return trace


def simulate(spec: RunSpec) -> RunResult:
    """Drive one run and score the estimator against the truth."""
    trial = _set_up(spec)
    trace = _drive(spec, trial)
    scale_r, scale_l, scale_b = trial.scales
    times, errors = np.array(trace.times), np.array(trace.errors)
    odom_errors, params = np.array(trace.odom_errors), np.array(trace.params)
    base_rel = params[:, 2] / scale_b - 1.0
    ratio_rel = (params[:, 0] / params[:, 1]) / (scale_r / scale_l) - 1.0
    common_rel = (params[:, 0] + params[:, 1]) / (scale_r + scale_l) - 1.0
    return RunResult(
        spec=spec, true_scales=(float(scale_r), float(scale_l), float(scale_b)),
        lateral_rms_m=float(np.sqrt(np.mean(errors[:, 1] ** 2))),
        yaw_rms_rad=float(np.sqrt(np.mean(errors[:, 2] ** 2))),
        odom_lateral_rms_m=float(np.sqrt(np.mean(odom_errors[:, 0] ** 2))),
        odom_yaw_rms_rad=float(np.sqrt(np.mean(odom_errors[:, 1] ** 2))),
        odom_final_lateral_m=float(abs(odom_errors[-1, 0])),
        base_error=float(base_rel[-1]), common_scale_error=float(common_rel[-1]),
        settle_s={"k_b": settle_time(times, base_rel, SETTLE_BASE),
                  "k_r/k_l": settle_time(times, ratio_rel, SETTLE_RATIO),
                  "(k_r+k_l)/2": settle_time(times, common_rel, SETTLE_COMMON)},
        nees=np.array(trace.nees), normalised_sq=np.mean(trace.normalised_sq, axis=0),
        counters=trial.estimator.counters)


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
