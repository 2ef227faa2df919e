"""How the vision pipeline's errors are distributed and correlated from frame to frame on rendered runs.

    python -m robotd.tools.eval.vision_correlation [--seeds 3] [--duration-s 30] [--fps 15]
        [--width-px 320] [--height-px 240] [--prior none|tracking] [--jpeg-quality Q]

Each seed is a simulated run (:func:`robotd.simlog.simulate`: the weaving mission at
``drivers.sim.mission.CRUISE_MPS``, the rendered corridor of that seed, sensor noise, optionally
JPEG), every frame measured by the real pipeline as it is rendered, and the measurement compared
with the true pose at its exposure time (folded as vision reports it: yaw modulo 180 deg, the
lateral position as if facing +x). With ``--prior tracking`` each frame gets a prior at a noisy
copy of the truth (0.5 deg / 3 cm, what a converged filter predicts between frames), otherwise none.

Printed per measured component (yaw, lateral) over the accepted frames of all runs: the error's
mean and standard deviation, the normalised error z = error / reported standard deviation (median
|z|, shares beyond 3 and 5, maximum), the autocorrelation of the error (about its run mean) at lags
of 1, 2, 3, 5, 10, 20 and 40 frames, over pairs of accepted frames exactly that many frames
apart, and two correlation times: from lag 1 (tau = -dt / ln rho_1, what an AR(1) model with
that one-frame correlation has) and the lag at which the autocorrelation first falls below 1/e.
``drivers/sim/fusion_trial.py``'s realistic vision model takes its correlation time from here.
Deterministic: the same arguments print the same figures.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field, replace

import numpy as np

from robotd.angles import wrap_angle
from robotd.config import config_from_dict
from robotd.drivers.sim.fusion_trial import student_t_density
from robotd.drivers.sim.mission import CRUISE_MPS
from robotd.drivers.sim.render import degrade
from robotd.factory import build_pipeline
from robotd.simchild import default_config
from robotd.simlog import SimSettings, simulate
from robotd.tools.eval.consistency import z_stats
from robotd.vision.pipeline import Prior, VisionPipeline

LAGS_FRAMES = (1, 2, 3, 5, 7, 10, 15, 20, 30, 40, 60)
# accepted frames off by more than this are gross errors (as tools/eval/vision_synthetic counts them):
# counted, and left out of the correlation of the ordinary error
GROSS_YAW_RAD, GROSS_LATERAL_M = math.radians(3.0), 0.15
# York Urban, shared half, no prior (``python -m robotd.tools.eval.vp_real``): median |z| of the yaw
# (the worse of the two halves, 0.82 against 0.62: a margin for other photographs) and the share
# beyond 3 sigma (all 47 accepted images: 3 of them, 6.4 %; the halves' 2 and 1 are too few alone);
# the largest |z| of the 47
YUD_FIGURES = (0.82, 0.064)
YUD_MAX_Z, YUD_IMAGES = 3.70, 47
STUDENT_T_DOFS = (1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 15.0, 30.0)
TRACKING_PRIOR_STD = (math.radians(0.5), 0.03)


@dataclass
class _Series:
    """Errors and reported standard deviations of one run's frames (NaN where not accepted)."""

    yaw_error_rad: list[float] = field(default_factory=list)
    yaw_std_rad: list[float] = field(default_factory=list)
    lateral_error_m: list[float] = field(default_factory=list)
    lateral_std_m: list[float] = field(default_factory=list)


class _MeasuringSink:
    """A :func:`robotd.simlog.simulate` sink that measures each frame against the truth at once."""

    def __init__(self, pipeline: VisionPipeline, prior: str, seed: int, jpeg_quality: int | None):
        self.pipeline, self.prior = pipeline, prior
        self.rng = np.random.default_rng([seed, 2])
        self.jpeg_quality = jpeg_quality
        self.truth_at: dict[float, tuple[float, float, float]] = {}
        self.series = _Series()

    def encoder(self, t_host_s: float, t_s: float, left: int, right: int) -> None:
        pass

    def command(self, t_s: float, left_mps: float, right_mps: float, seq: int) -> None:
        pass

    def close(self) -> None:
        pass

    def truth(self, t_s: float, x_m: float, y_m: float, yaw_rad: float) -> None:
        self.truth_at[t_s] = (x_m, y_m, yaw_rad)

    def frame(self, t_host_s: float, t_capture_s: float, image: np.ndarray, seq: int) -> None:
        _, y_m, yaw_rad = self.truth_at.pop(t_capture_s)
        for t in [t for t in self.truth_at if t < t_capture_s]:
            del self.truth_at[t]
        back = math.cos(yaw_rad) < 0.0
        true_yaw = wrap_angle(yaw_rad - math.pi) if back else yaw_rad
        true_lateral = -y_m if back else y_m
        if self.jpeg_quality is not None:
            image = degrade(image, self.rng, jpeg_quality=self.jpeg_quality)
        prior = None
        if self.prior == "tracking":
            yaw_std, lateral_std = TRACKING_PRIOR_STD
            prior = Prior(true_yaw + self.rng.normal(0.0, yaw_std), true_lateral + self.rng.normal(0.0, lateral_std),
                          np.diag([yaw_std**2, lateral_std**2]))
        m = self.pipeline.measure(image, prior, t_capture_s)
        s = self.series
        nan = math.nan
        if not m.ok or m.cov is None:
            s.yaw_error_rad.append(nan)
            s.yaw_std_rad.append(nan)
            s.lateral_error_m.append(nan)
            s.lateral_std_m.append(nan)
            return
        s.yaw_error_rad.append(wrap_angle(m.yaw_rad - true_yaw))
        s.yaw_std_rad.append(math.sqrt(m.cov[0, 0]))
        if m.lateral_m is not None and math.isfinite(m.cov[1, 1]):
            s.lateral_error_m.append(m.lateral_m - true_lateral)
            s.lateral_std_m.append(math.sqrt(m.cov[1, 1]))
        else:
            s.lateral_error_m.append(nan)
            s.lateral_std_m.append(nan)


def measure_run(settings: SimSettings, prior: str, jpeg_quality: int | None) -> _Series:
    """One simulated run, every frame measured; errors per frame in exposure order."""
    config = default_config(settings.width_px, settings.height_px)
    pipeline = build_pipeline(config_from_dict(config, source="simulation config"))
    sink = _MeasuringSink(pipeline, prior, settings.seed, jpeg_quality)
    simulate(settings, sink, config)
    return sink.series


def autocorrelation(errors: list[np.ndarray], lag: int) -> float:
    """Correlation of e_k and e_{k+lag} over the runs' frames (NaN = no measurement), each run's
    error taken about its own mean; NaN when fewer than 10 pairs exist."""
    num = den_a = den_b = 0.0
    pairs = 0
    for e in errors:
        centred = e - np.nanmean(e)
        a, b = centred[:-lag], centred[lag:]
        both = np.isfinite(a) & np.isfinite(b)
        pairs += int(both.sum())
        num += float(np.sum(a[both] * b[both]))
        den_a += float(np.sum(a[both] ** 2))
        den_b += float(np.sum(b[both] ** 2))
    if pairs < 10:
        return math.nan
    return num / math.sqrt(den_a * den_b)


def fit_correlated_share(rho: dict[int, float], frame_s: float) -> tuple[float, float]:
    """Least-squares fit of rho(k) = share x exp(-k frame_s / tau) over the measured lags k >= 1.

    The error is then a white part (1 - share of the variance: sensor noise, new every frame) plus
    a part with correlation time ``tau`` (the scene in view). Returns (share, tau_s); grid search.
    """
    lags = np.array([lag for lag in LAGS_FRAMES if math.isfinite(rho[lag])], dtype=float)
    values = np.array([rho[int(lag)] for lag in lags])
    shares = np.linspace(0.0, 1.0, 201)[:, None, None]
    taus = np.geomspace(0.01, 30.0, 400)[None, :, None]
    model = shares * np.exp(-lags[None, None, :] * frame_s / taus)
    cost = np.sum((model - values) ** 2, axis=2)
    i, j = np.unravel_index(int(np.argmin(cost)), cost.shape)
    return float(shares[i, 0, 0]), float(taus[0, j, 0])


def student_t_beyond(x: np.ndarray, dof: float) -> np.ndarray:
    """P(|T| > x) for a Student-t variable with ``dof`` degrees of freedom (numerical integration
    of its density, accurate to ~1e-5 up to x = 100)."""
    grid = np.linspace(0.0, 100.0, 200_001)
    density = student_t_density(grid, dof)
    inside = 2.0 * np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(grid))])
    return 1.0 - np.interp(x, grid, inside)


def fit_student_t(median_abs_z: float, beyond_3: float) -> tuple[tuple[float, float], tuple[float, float, float]]:
    """((dof, scale), (median |z|, beyond 3, beyond 5) of the fit): z = scale x T_dof with the given
    median |z| exactly, and of STUDENT_T_DOFS the dof whose share beyond 3 is closest to ``beyond_3``."""
    probe = np.linspace(0.0, 20.0, 20_001)
    best = (math.inf, 0.0, 0.0, (0.0, 0.0, 0.0))
    for dof in STUDENT_T_DOFS:
        scale = median_abs_z / float(np.interp(0.5, 1.0 - student_t_beyond(probe, dof), probe))
        at_3, at_5 = (float(student_t_beyond(np.array(x / scale), dof)) for x in (3.0, 5.0))
        if abs(at_3 - beyond_3) < best[0]:
            best = (abs(at_3 - beyond_3), dof, round(scale, 2), (median_abs_z, at_3, at_5))
    return (best[1], best[2]), best[3]


def component_report(name: str, unit: str, scale: float, gross: float, errors: list[np.ndarray],
                     stds: list[np.ndarray], frame_s: float, out=None) -> None:
    """Print one component's error statistics and its correlation (values x ``scale`` in ``unit``).

    Errors beyond ``gross`` are counted and left out of the correlation (NaN), so a few wrong
    vanishing points do not stand for the ordinary error.
    """
    e = np.concatenate(errors)
    s = np.concatenate(stds)
    ok = np.isfinite(e)
    ordinary_frames = ok & (np.abs(np.nan_to_num(e)) <= gross)
    print(f"{name}: {int(ok.sum())} of {e.size} frames accepted, {int(ok.sum() - ordinary_frames.sum())} off by "
          f"more than {scale * gross:g} {unit}; the others' error mean {scale * np.mean(e[ordinary_frames]):.3f} "
          f"{unit}, std {scale * np.std(e[ordinary_frames]):.3f} {unit}; reported std median "
          f"{scale * np.median(s[ok]):.3f} {unit}", file=out)
    print(f"  |z| = |error| / reported std (a Gaussian: median 0.67): {z_stats(e[ok] / s[ok]).row()}", file=out)
    ordinary = [np.where(np.abs(run) > gross, np.nan, run) for run in errors]
    rho = {lag: autocorrelation(ordinary, lag) for lag in LAGS_FRAMES}
    print("  autocorrelation by lag (frames): " + ", ".join(f"{lag}: {rho[lag]:.2f}" for lag in LAGS_FRAMES),
          file=out)
    share, tau_s = fit_correlated_share(rho, frame_s)
    print(f"  fit rho(k) = share exp(-k dt / tau): share {share:.2f} of the variance correlated, tau "
          f"{tau_s:.2f} s ({CRUISE_MPS * tau_s:.2f} m at {CRUISE_MPS} m/s); the rest white", file=out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=3, help="number of runs (seeds 0..N-1, default 3)")
    parser.add_argument("--duration-s", type=float, default=30.0, help="length of each run (default 30)")
    parser.add_argument("--fps", type=float, default=15.0, help="camera frame rate (default 15)")
    parser.add_argument("--width-px", type=int, default=320)
    parser.add_argument("--height-px", type=int, default=240)
    parser.add_argument("--prior", choices=("none", "tracking"), default="none")
    parser.add_argument("--jpeg-quality", type=int, default=None, help="JPEG-compress each frame (1..100)")
    args = parser.parse_args(argv)
    if args.seeds < 1 or not args.duration_s >= 2.0 or not 1.0 <= args.fps <= 100.0:
        parser.error("--seeds must be >= 1, --duration-s >= 2 and --fps between 1 and 100")
    if args.jpeg_quality is not None and not 1 <= args.jpeg_quality <= 100:
        parser.error("--jpeg-quality must be between 1 and 100")
    base = SimSettings(duration_s=args.duration_s, encoder_hz=1000.0, fps=args.fps, truth_hz=1000.0,
                       width_px=args.width_px, height_px=args.height_px)
    runs = [measure_run(replace(base, seed=seed), args.prior, args.jpeg_quality) for seed in range(args.seeds)]
    print(f"{args.seeds} runs of {args.duration_s:g} s, {args.fps:g} fps, {args.width_px}x{args.height_px}, "
          f"prior {args.prior}, JPEG {args.jpeg_quality or 'no'}")
    frame_s = 1.0 / args.fps
    component_report("yaw", "deg", math.degrees(1.0), GROSS_YAW_RAD, [np.array(r.yaw_error_rad) for r in runs],
                     [np.array(r.yaw_std_rad) for r in runs], frame_s)
    component_report("lateral", "cm", 100.0, GROSS_LATERAL_M, [np.array(r.lateral_error_m) for r in runs],
                     [np.array(r.lateral_std_m) for r in runs], frame_s)
    (dof, scale), (median, beyond_3, beyond_5) = fit_student_t(*YUD_FIGURES)
    beyond_max = float(student_t_beyond(np.array(YUD_MAX_Z / scale), dof))
    print(f"York Urban figures (eval.vp_real: median |z| {YUD_FIGURES[0]} (worse half), beyond 3: "
          f"{100 * YUD_FIGURES[1]:g} %, max {YUD_MAX_Z} of {YUD_IMAGES}) fitted by z = {scale:.2f} x Student-t with "
          f"{dof:g} dof: median {median:.2f}, beyond 3: {100 * beyond_3:.1f} %, beyond 5: {100 * beyond_5:.1f} %, "
          f"beyond {YUD_MAX_Z}: {100 * beyond_max:.1f} % (none of {YUD_IMAGES} with probability "
          f"{(1.0 - beyond_max) ** YUD_IMAGES:.2f}), variance {scale**2 * dof / (dof - 2.0) if dof > 2.0 else math.inf:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
