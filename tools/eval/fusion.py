"""Evaluate the estimator on simulated corridor runs: accuracy, parameter convergence, consistency.

Each run drives the simulator's differential-drive plant (``drivers.sim.plant``) whose true wheel
radii differ from the nominal ones by +-2 % and whose wheel base differs by 3 %, with wheel slip
and quantised wrapping encoders, for 60 s: along the corridor with lane changes, a turn-around in
place, and back with lane changes. Vision measurements are generated from the true pose at each
capture time (yaw modulo 180 deg with ~0.3 deg noise, lateral as if facing +x with ~1.5 cm noise,
occasional outliers, none while the corridor is out of view during the turn) and reach the
estimator after a processing delay of several encoder periods, as they do in the daemon. (The
rendered-image path, vision included, is evaluated by ``robotd-replay`` on simulator logs.) One run
is :func:`robotd.drivers.sim.fusion_trial.simulate`; this script chooses the runs and reports them.

Printed per run and over all runs: fused lateral and yaw RMS against odometry alone, the
wheel-base estimate's error, when each parameter settles, and the normalised estimation error
squared (NEES) of the full state against its 95 % bounds.

``--vision realistic`` replaces the independent Gaussian vision errors by the realistic model of
:class:`robotd.drivers.sim.fusion_trial.SceneError` (heavy-tailed, held while the same scene stays in
view; parameters from ``python -m robotd.tools.eval.vp_real``, its images looking along a scene
direction as a corridor robot's camera does, and ``python -m robotd.tools.eval.vision_correlation``);
``--vision stress`` is the same with the reported yaw std of all York Urban images, sideways views
included (:data:`robotd.drivers.sim.fusion_trial.STRESS_YAW_STD_RAD`). ``--filter`` says how the
filter treats vision: ``as-is`` trusts the reported covariance frame by frame (FusionConfig's
defaults); ``stream`` sets ``vision_covariance_scale`` and ``vision_update_scale`` for that model
(:func:`robotd.drivers.sim.fusion_trial.realistic_filter_scales`: the test sees each frame with
the error's Student-t scale, the update weighs it by the variance of what passes times what the
correlation costs a stream of frames at the run's rate); ``camera`` runs the daemon's default
config for a real camera (:data:`robotd.fusion.estimator.CAMERA_VISION_ERROR`: the scene's error as
two hidden Gauss-Markov states, a covariance scale for the heavy tail). ``--compare`` prints one
summary row for each of: independent as-is and camera, realistic as-is, stream and camera, stress
camera.

The robot stands until the filter has accepted an image (the daemon's localisation guard holds a
goal until then: a fraction of a second), then drives for ``--duration-s``, scored over the driving
time; ``--drive-at-once`` drives from t = 0 instead, scoring the first 0.1 s on the initial prior.

The runs cycle through encoder rates of 1000, 500 and 200 Hz (the plant steps once per encoder
sample) and vision rates of 15, 10 and 30 Hz. By default the filter's noise and priors match the
simulation, so NEES tests consistency; ``--shipped-tuning`` runs it with ``FusionConfig``'s
defaults instead, as a user would start.

Usage::

    python -m robotd.tools.eval.fusion [--seeds 9] [--duration-s 60] [--encoder-rate-hz 1000] [--shipped-tuning]
        [--vision independent|realistic|stress] [--filter as-is|stream|camera] [--correlation-s 1.1] [--compare]
        [--first-seed 0] [--drive-at-once]
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace

from robotd.drivers.sim.fusion_trial import (
    REALISTIC_CORRELATION_S,
    TURN_WINDOW_S,
    VISION_MODELS,
    RunResult,
    RunSpec,
    nees_summary,
    realistic_filter_scales,
    simulate,
    with_vision_error,
)
from robotd.fusion.estimator import CAMERA_VISION_ERROR

FILTER_MODES = ("as-is", "stream", "camera")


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
    print(f"worst yaw RMS outside the first 5 s and the turn-around (and 8 s after it) "
          f"{math.degrees(max(r.yaw_rms_steady_rad for r in results)):.3f} deg", file=out)
    worst = max(results, key=lambda r: r.yaw_rms_rad)
    turn_share = worst.yaw_rms_turn_rad**2 * TURN_WINDOW_S / (worst.yaw_rms_rad**2 * worst.spec.duration_s)
    print(f"yaw RMS over the turn-around ({TURN_WINDOW_S:g} s from its start) per run "
          f"{', '.join(f'{math.degrees(r.yaw_rms_turn_rad):.2f}' for r in results)} deg; in the worst run "
          f"(seed {worst.spec.seed}) {100 * turn_share:.0f} % of the yaw mean square", file=out)
    print(f"NEES (6 dof) averaged over runs and time {mean_nees:.2f}; 95 % bounds of the run average "
          f"[{low:.2f}, {high:.2f}]; run average inside the bounds {100 * inside:.0f} % of the time",
          file=out)
    print("settle times (s) = from then on within: k_b 1 %, k_r/k_l 0.2 %, (k_r+k_l)/2 1 % of the truth",
          file=out)


def default_specs(seeds: int, duration_s: float, encoder_rate_hz: float | None,
                  shipped_tuning: bool = False, first_seed: int = 0, wait_localised: bool = True) -> list[RunSpec]:
    """Seeds first_seed, first_seed + 1, ... cycling through encoder rates 1000/500/200 Hz and vision
    rates 10/15/30 Hz (every nine seeds see each pair once)."""
    rates = (1000.0, 500.0, 200.0)
    vision = (15.0, 10.0, 30.0)
    return [RunSpec(seed=seed, duration_s=duration_s,
                    encoder_rate_hz=encoder_rate_hz or rates[seed % 3],
                    vision_rate_hz=vision[(seed // 3) % 3], shipped_tuning=shipped_tuning,
                    wait_localised=wait_localised)
            for seed in range(first_seed, first_seed + seeds)]


def with_vision(specs: list[RunSpec], vision_model: str, filter_mode: str,
                correlation_s: float = REALISTIC_CORRELATION_S) -> list[RunSpec]:
    """The runs with that vision error model (and its correlation time) and the filter's scales for it."""
    out = []
    for spec in specs:
        spec = replace(spec, vision_model=vision_model, vision_correlation_s=correlation_s)
        if filter_mode == "stream" and vision_model != "independent":
            covariance, update = realistic_filter_scales(spec.vision_rate_hz, correlation_s)
            spec = replace(spec, vision_covariance_scale=covariance, vision_update_scale=update)
        elif filter_mode == "camera":
            spec = with_vision_error(spec, CAMERA_VISION_ERROR)
        out.append(spec)
    return out


def summary_row(label: str, results: list[RunResult], out=None) -> None:
    """One line: NEES with its band and time inside, worst lateral / yaw RMS, worst wheel-base error."""
    mean_nees, low, high, inside = nees_summary(results)
    rejected = sum(r.counters.get("vision_rejected_outlier", 0) for r in results)
    gross = sum(r.gross_accepted for r in results), sum(r.gross_accepted + r.gross_rejected for r in results)
    scales = sorted({round(r.spec.vision_update_scale, 1) for r in results})
    scene = (f", scene share {results[0].spec.vision_correlated_share:g} over {results[0].spec.vision_correlation_m:g} m"
             if results[0].spec.vision_correlated_share > 0 else "")
    print(f"{label:<24} {mean_nees:>6.2f} [{low:.2f}, {high:.2f}] {100 * inside:>5.0f} % "
          f"{100 * max(r.lateral_rms_m for r in results):>9.2f} {math.degrees(max(r.yaw_rms_rad for r in results)):>9.3f} "
          f"{math.degrees(max(r.yaw_rms_steady_rad for r in results)):>10.3f} "
          f"{100 * max(abs(r.base_error) for r in results):>8.2f} {rejected:>8} {f'{gross[0]}/{gross[1]}':>10}  "
          f"{results[0].spec.vision_covariance_scale:.1f} x {'/'.join(f'{s:g}' for s in scales)}{scene}", file=out)


def compare(specs: list[RunSpec], correlation_s: float = REALISTIC_CORRELATION_S, out=None) -> None:
    """The summary rows of independent vision (as-is, camera), realistic vision (as-is, stream, camera)
    and the stress model (camera)."""
    print(f"{'vision / filter':<24} {'NEES':>6} {'95 % band':>14} {'inside':>7} {'lat_cm':>9} {'yaw_deg':>9} {'yaw_steady':>10} "
          f"{'base_%':>8} {'rejected':>8} {'gross_acc':>10}  covariance x update scale", file=out)
    for model, mode in (("independent", "as-is"), ("independent", "camera"), ("realistic", "as-is"),
                        ("realistic", "stream"), ("realistic", "camera"), ("stress", "camera")):
        summary_row(f"{model} / {mode}", [simulate(s) for s in with_vision(specs, model, mode, correlation_s)], out)
    print("worst runs: lateral RMS target <= 2 cm, yaw RMS <= 0.3 deg, wheel-base error <= 1 %; yaw_steady: "
          "yaw RMS outside the first 5 s and the turn-around (and 8 s after it); gross_acc: measurements off by "
          "> 3 deg or 15 cm accepted / all such", file=out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=9, help="number of runs (default 9)")
    parser.add_argument("--duration-s", type=float, default=60.0, help="length of each run (default 60)")
    parser.add_argument("--encoder-rate-hz", type=float, default=None,
                        help="encoder rate for every run (default: cycle 1000/500/200 Hz)")
    parser.add_argument("--shipped-tuning", action="store_true",
                        help="run the filter with FusionConfig's default noise and priors (as a user "
                             "would) instead of ones matched to the simulation")
    parser.add_argument("--vision", choices=VISION_MODELS, default="independent",
                        help="vision error model (default independent)")
    parser.add_argument("--filter", choices=FILTER_MODES, default="as-is",
                        help="as-is: trust the reported covariance; stream: scale it for the realistic model; "
                             "camera: the daemon's default for a real camera (scene-error states)")
    parser.add_argument("--correlation-s", type=float, default=REALISTIC_CORRELATION_S,
                        help=f"correlation time of the realistic model's scene error (default {REALISTIC_CORRELATION_S})")
    parser.add_argument("--compare", action="store_true",
                        help="one summary row each for independent as-is/camera, realistic as-is/stream/camera, "
                             "stress camera")
    parser.add_argument("--first-seed", type=int, default=0, help="seed of the first run (default 0)")
    parser.add_argument("--drive-at-once", action="store_true",
                        help="drive from t = 0 instead of standing until the filter accepts an image "
                             "(what the daemon's localisation guard requires before a goal)")
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.first_seed < 0 or not args.duration_s >= 20.0:
        parser.error("--seeds must be >= 1, --first-seed >= 0 and --duration-s >= 20 (the run needs room for a "
                     "turn-around)")
    if not 0.01 <= args.correlation_s <= 100.0:
        parser.error("--correlation-s must be between 0.01 and 100")
    if args.encoder_rate_hz is not None and not 1.0 <= args.encoder_rate_hz <= 1000.0:
        parser.error("--encoder-rate-hz must be between 1 and 1000")
    specs = default_specs(args.seeds, args.duration_s, args.encoder_rate_hz, args.shipped_tuning, args.first_seed,
                          not args.drive_at_once)
    if args.compare:
        compare(specs, args.correlation_s)
        return 0
    results = [simulate(spec) for spec in with_vision(specs, args.vision, args.filter, args.correlation_s)]
    print_report(results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
