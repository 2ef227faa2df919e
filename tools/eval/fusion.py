"""Evaluate the estimator on simulated corridor runs: accuracy, parameter convergence, consistency.

Each run drives the simulator's differential-drive plant (``drivers.sim.plant``) whose true wheel
radii differ from the nominal ones by +-2 % and whose wheel base differs by 3 %, with wheel slip
and quantised wrapping encoders, for 60 s: along the corridor with lane changes, a turn-around in
place, and back with lane changes. Vision measurements are generated from the true pose at each
capture time (yaw modulo 180 deg with ~0.3 deg noise, lateral as if facing +x with ~1.5 cm noise,
occasional outliers, none while the corridor is out of view during the turn) and reach the
estimator after a processing delay of several encoder periods, as they do in the daemon. (The
rendered-image path, vision included, is evaluated by ``robotd-replay`` on simulator logs.)

Printed per run and over all runs: fused lateral and yaw RMS against odometry alone, the
wheel-base estimate's error, when each parameter settles, and the normalised estimation error
squared (NEES) of the full state against its 95 % bounds.

The runs cycle through encoder rates of 1000, 500 and 200 Hz (the plant steps once per encoder
sample) and vision rates of 15, 10 and 30 Hz. By default the filter's noise and priors match the
simulation, so NEES tests consistency; ``--shipped-tuning`` runs it with ``FusionConfig``'s
defaults instead, as a user would start.

Usage::

    python -m robotd.tools.eval.fusion [--seeds 9] [--duration-s 60] [--encoder-rate-hz 1000] [--shipped-tuning]
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field

import numpy as np

from robotd.angles import wrap_angle as wrap
from robotd.drivers.sim.plant import DiffDrivePlant, PlantParams
from robotd.fusion.estimator import Estimator, FusionConfig

NOMINAL_RADIUS_M = 0.05
NOMINAL_BASE_M = 0.30
TICKS_PER_REV = 2048

CRUISE_MPS = 0.4
LANES_M = (0.0, 0.45, -0.45, 0.2, -0.3)    # lateral targets, one every LANE_PERIOD_S
LANE_PERIOD_S = 4.0
SPIN_RAD_PER_S = 0.8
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


def wheel_commands(pose: tuple[float, float, float], t_s: float, turn_at_s: float,
                   turned: bool) -> tuple[float, float, bool]:
    """Lane-following and turn-around controller on the true pose: (left, right, spinning)."""
    x, y, yaw = pose
    direction = 1.0 if not turned else -1.0
    heading = 0.0 if not turned else math.pi
    if t_s >= turn_at_s and not turned:
        return -SPIN_RAD_PER_S * NOMINAL_BASE_M / 2, SPIN_RAD_PER_S * NOMINAL_BASE_M / 2, True
    lane = LANES_M[int(t_s // LANE_PERIOD_S) % len(LANES_M)]
    # steer toward the lane: heading offset proportional to the lateral error, limited
    offset = max(-0.35, min(0.35, -1.2 * (y - lane) * direction))
    omega = 2.5 * wrap(heading + offset - yaw)
    half = omega * NOMINAL_BASE_M / 2
    return CRUISE_MPS - half, CRUISE_MPS + half, False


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
    yaw_meas = wrap(yaw - math.pi) if facing_back else yaw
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


def simulate(spec: RunSpec) -> RunResult:
    """Drive one run and score the estimator against the truth."""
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
    nominal = dict(wheel_radius_m=NOMINAL_RADIUS_M, wheel_base_m=NOMINAL_BASE_M, ticks_per_rev=TICKS_PER_REV)
    if spec.shipped_tuning:
        config = FusionConfig(**nominal)
    else:
        config = FusionConfig(**nominal, wheel_scale_std=0.02, wheel_base_scale_std=0.03,
                              wheel_noise_m2_per_m=spec.slip_std**2 * CRUISE_MPS * dt_s)
    start = rng.normal(0.0, [config.x_std_m, config.y_std_m, config.yaw_std_rad])
    plant = DiffDrivePlant(params, *start, rng=np.random.default_rng(spec.seed + 1000))
    estimator = Estimator(config)
    R = np.diag([VISION_YAW_STD_RAD**2, VISION_LATERAL_STD_M**2])

    steps_per_frame = max(1, round(spec.encoder_rate_hz / spec.vision_rate_hz))
    delay_steps = round(spec.vision_delay_s / dt_s)
    jitter_steps = round(0.02 / dt_s) + 1              # up to 20 ms more processing time
    eval_every = max(1, round(0.1 / dt_s))             # score at 10 Hz
    n_steps = round(spec.duration_s / dt_s)
    turn_at_s = 0.5 * spec.duration_s - 3.0
    turned = False
    pending: list[tuple[int, float, float, float]] = []     # (arrival step, t_capture, yaw, lateral)
    times, errors, odom_errors, nees, normalised_sq, params_trace = [], [], [], [], [], []
    truth_params = np.array([scale_r, scale_l, scale_b])

    left, right = plant.ticks
    estimator.add_encoder(0.0, left, right)
    for step in range(1, n_steps + 1):
        t = step * dt_s
        left_cmd, right_cmd, spinning = wheel_commands(plant.pose, t, turn_at_s, turned)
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
        if step % eval_every:
            continue
        estimate = estimator.estimate
        x, y, yaw = plant.pose
        truth = np.array([x, y, yaw, *truth_params])
        error = estimate.state - truth
        error[2] = wrap(error[2])
        times.append(t)
        errors.append(error)
        odom = estimate.odom_pose
        odom_errors.append((odom[1] - y, wrap(odom[2] - yaw)))
        nees.append(float(error @ np.linalg.solve(estimate.cov, error)))
        normalised_sq.append(error**2 / np.diag(estimate.cov))
        params_trace.append(estimate.state[3:].copy())

    times = np.array(times)
    errors = np.array(errors)
    odom_errors = np.array(odom_errors)
    params_trace = np.array(params_trace)
    base_rel = params_trace[:, 2] / scale_b - 1.0
    ratio_rel = (params_trace[:, 0] / params_trace[:, 1]) / (scale_r / scale_l) - 1.0
    common_rel = (params_trace[:, 0] + params_trace[:, 1]) / (scale_r + scale_l) - 1.0
    return RunResult(
        spec=spec, true_scales=(scale_r, scale_l, scale_b),
        lateral_rms_m=float(np.sqrt(np.mean(errors[:, 1] ** 2))),
        yaw_rms_rad=float(np.sqrt(np.mean(errors[:, 2] ** 2))),
        odom_lateral_rms_m=float(np.sqrt(np.mean(odom_errors[:, 0] ** 2))),
        odom_yaw_rms_rad=float(np.sqrt(np.mean(odom_errors[:, 1] ** 2))),
        odom_final_lateral_m=float(abs(odom_errors[-1, 0])),
        base_error=float(base_rel[-1]), common_scale_error=float(common_rel[-1]),
        settle_s={"k_b": settle_time(times, base_rel, SETTLE_BASE),
                  "k_r/k_l": settle_time(times, ratio_rel, SETTLE_RATIO),
                  "(k_r+k_l)/2": settle_time(times, common_rel, SETTLE_COMMON)},
        nees=np.array(nees), normalised_sq=np.mean(normalised_sq, axis=0),
        counters=estimator.counters)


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


def print_report(results: list[RunResult], out=sys.stdout) -> None:
    header = (f"{'seed':>4} {'enc_Hz':>6} {'vis_Hz':>6} {'lat_rms_cm':>10} {'odom_lat_rms_cm':>15} "
              f"{'yaw_rms_deg':>11} {'odom_yaw_rms_deg':>16} {'base_err_%':>10} {'scale_err_%':>11} "
              f"{'k_b_s':>6} {'ratio_s':>7} {'common_s':>8} {'rejected':>8}")
    print(header, file=out)
    for r in results:
        s = r.settle_s
        rejected = r.counters.get("vision_rejected_outlier", 0)
        print(f"{r.spec.seed:>4} {r.spec.encoder_rate_hz:>6.0f} {r.spec.vision_rate_hz:>6.0f} "
              f"{100 * r.lateral_rms_m:>10.2f} {100 * r.odom_lateral_rms_m:>15.1f} "
              f"{math.degrees(r.yaw_rms_rad):>11.3f} {math.degrees(r.odom_yaw_rms_rad):>16.2f} "
              f"{100 * r.base_error:>10.3f} {100 * r.common_scale_error:>11.3f} "
              f"{s['k_b']:>6.1f} {s['k_r/k_l']:>7.1f} "
              f"{s['(k_r+k_l)/2']:>8.1f} {rejected:>8}", file=out)
    mean_nees, low, high, inside = nees_summary(results)
    lat = max(r.lateral_rms_m for r in results)
    yaw = max(r.yaw_rms_rad for r in results)
    base = max(abs(r.base_error) for r in results)
    print(f"worst fused lateral RMS {100 * lat:.2f} cm (target <= 2), worst yaw RMS "
          f"{math.degrees(yaw):.3f} deg (target <= 0.3), odometry-only lateral RMS >= "
          f"{100 * min(r.odom_lateral_rms_m for r in results):.1f} cm, worst final wheel-base error "
          f"{100 * base:.3f} % (target <= 1)", file=out)
    print(f"NEES (6 dof) averaged over runs and time {mean_nees:.2f}; 95 % bounds of the run average "
          f"[{low:.2f}, {high:.2f}]; run average inside the bounds {100 * inside:.0f} % of the time",
          file=out)
    print("settle times (s) = from then on within: k_b 1 %, k_r/k_l 0.2 %, (k_r+k_l)/2 1 % of the truth",
          file=out)


def default_specs(seeds: int, duration_s: float, encoder_rate_hz: float | None,
                  shipped_tuning: bool = False) -> list[RunSpec]:
    """Seeds cycling through encoder rates 1000/500/200 Hz and vision rates 10/15/30 Hz."""
    rates = (1000.0, 500.0, 200.0)
    vision = (15.0, 10.0, 30.0)
    return [RunSpec(seed=seed, duration_s=duration_s,
                    encoder_rate_hz=encoder_rate_hz or rates[seed % 3],
                    vision_rate_hz=vision[(seed // 3) % 3], shipped_tuning=shipped_tuning)
            for seed in range(seeds)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=9, help="number of runs (default 9)")
    parser.add_argument("--duration-s", type=float, default=60.0, help="length of each run (default 60)")
    parser.add_argument("--encoder-rate-hz", type=float, default=None,
                        help="encoder rate for every run (default: cycle 1000/500/200 Hz)")
    parser.add_argument("--shipped-tuning", action="store_true",
                        help="run the filter with FusionConfig's default noise and priors (as a user "
                             "would) instead of ones matched to the simulation")
    args = parser.parse_args(argv)
    if args.seeds < 1 or not args.duration_s >= 20.0:
        parser.error("--seeds must be >= 1 and --duration-s >= 20 (the run needs room for a turn-around)")
    if args.encoder_rate_hz is not None and not 1.0 <= args.encoder_rate_hz <= 1000.0:
        parser.error("--encoder-rate-hz must be between 1 and 1000")
    specs = default_specs(args.seeds, args.duration_s, args.encoder_rate_hz, args.shipped_tuning)
    results = [simulate(spec) for spec in specs]
    print_report(results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
