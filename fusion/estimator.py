"""The estimator's event-stream API: encoder samples and visual measurements in, estimates out.

The same object runs in the daemon and in ``robotd-replay``; it is pure (no clocks, I/O or
threads: every time is an argument), so a recorded stream replays to identical results.

State and models: :mod:`fusion.model` (odometry with wheel scale and wheel-base parameters),
:mod:`fusion.ekf` (visual measurement, Bayesian test, update), :mod:`fusion.history` (late
measurements applied at their capture time), :mod:`fusion.encoder_step` (when an encoder sample
may follow the last one). Input checking lives here: every rejected input is counted under a
reason, and nothing non-finite ever reaches the state. The link tells the estimator about MCU
resets and link gaps through :meth:`Estimator.reanchor_encoders` and
:meth:`Estimator.resume_after_gap`.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, fields

import numpy as np

from robotd.angles import wrap_angle_exact

from .ekf import GateParams, fold
from .encoder_step import STEP_OK, STEP_REASONS, EncoderLimits, step_problem, tick_delta
from .history import History, VisionEvent
from .model import B_LATERAL, B_YAW, C_METRES_PER_TICK, FILTER_SIZE, STATE_SIZE, dead_reckon, motion_constants

#: Over a link gap bridged by :meth:`Estimator.resume_after_gap` the wheel travel is known but not
#: the path it took, so x and y get this standard deviation per metre of path on top of the model's
#: noise (the heading change follows from the two wheels' travel and needs nothing extra).
GAP_POSITION_STD_PER_M = 0.5

_NUMBER_TYPES = (int, float, np.integer, np.floating)

#: FusionConfig's vision-error fields for the pipeline on a real camera (the daemon's config
#: defaults; docs/fusion.md, "Realistic vision", has the derivation). The error of a frame over
#: its reported std is taken as York Urban's (``python -m robotd.tools.eval.vp_real``: median |z|
#: 0.62-0.82 over the two halves, <= 8.3 % beyond 3, max 3.70), fitted by 1.07 x Student-t with 3
#: dof; 30 % of its variance held while the same scene is in view, over tau = 1.1 s at 0.4 m/s
#: (``python -m robotd.tools.eval.vision_correlation``, renders: share 0.26-0.37, tau 0.17-1.12 s).
#: A Gaussian with the same second moments: the scene's part keeps the Student-t's whole variance
#: (0.30 x 3.43 = 1.03: a scene's error is seen by every frame of it, the test cannot tell it from
#: the pose), the frame's own part what the test lets through (0.70 x 1.72 = 1.20, the tail
#: beyond ~3.75 scales rejected), so the covariance scale 1.03 + 1.20 = 2.2 and the scene's share
#: 1.03 / 2.2 = 0.46; the correlation length 1.1 s x 0.4 m/s = 0.45 m.
CAMERA_VISION_ERROR = {"vision_covariance_scale": 2.2, "vision_update_scale": 1.0,
                       "vision_correlated_share": 0.46, "vision_correlation_m": 0.45}


@dataclass(frozen=True)
class FusionConfig:
    """Everything the estimator needs: nominal odometry, noise, history and the initial pose.

    Attributes
    ----------
    wheel_radius_m, wheel_base_m : float
        Nominal wheel radius and distance between the wheels' contact points, metres.
    ticks_per_rev : int
        Encoder ticks per wheel revolution.
    tick_modulus : int
        Cumulative tick counters wrap at this value (2**32 for the MCU's uint32 counters).
    max_wheel_speed_mps : float
        Fastest a wheel can turn; larger tick increments are rejected as glitches.
    max_encoder_gap_s : float
        Longest plausible interval between encoder samples; a longer forward jump is rejected.
    wheel_noise_m2_per_m : float
        Variance of each wheel's travel per metre it travels (kappa), m^2 / m.
    wheel_scale_walk_per_m, wheel_base_walk_per_m : float
        Random-walk variance added to k_r, k_l and to k_b per metre travelled, 1 / m.
    wheel_scale_std, wheel_base_scale_std : float
        Initial standard deviation of k_r, k_l and of k_b (unitless; 0.02 = 2 %).
    x_m, y_m, yaw_rad : float
        Initial pose in the corridor frame.
    x_std_m, y_std_m, yaw_std_rad : float
        Its standard deviations; large values mean an unknown start (yaw must be known to
        better than 90 deg, since vision cannot tell +x from -x).
    history_s : float
        How late a visual measurement may arrive (behind the newest encoder sample), seconds.
    max_history_samples : int
        Bound on buffered encoder samples, whatever their rate (memory bound).
    vision_valid_probability : float
        Prior probability that a visual estimate is valid (p0 of the Bayesian test).
    vision_accept_probability : float
        Posterior probability of validity above which a visual estimate is applied.
    outlier_yaw_range_rad, outlier_lateral_range_m : float
        Extent of the outlier hypothesis (validation volume = their product).
    vision_covariance_scale : float
        Factor (>= 1) on every visual measurement's covariance before the test and the update: what
        the errors of a stream of frames carry beyond the covariance vision reports for one frame
        (an error held over the frames that see the same scene, a heavy tail); 1 trusts it as
        independent per frame. docs/fusion.md, "Realistic vision", says how to choose it.
    vision_update_scale : float
        A further factor (>= 1) on it in the update only, not in the Bayesian test: each frame is
        tested against its own error, but weighed by what it adds to a stream of frames whose errors
        are correlated (docs/fusion.md, "Realistic vision"); 1 for independent errors and with the
        scene-error states below (they model the correlation instead).
    vision_correlated_share : float
        Share, in [0, 1), of each frame's (scaled) covariance that is the error of the scene in view,
        held from frame to frame: the filter then carries that error as two more states (a
        first-order Gauss-Markov process, not published: :attr:`Estimate.state` stays 6 long), so a
        run of frames showing one scene counts as one scene, not as independent frames. 0: every
        frame's error independent (the plain EKF, bit for bit).
    vision_correlation_m : float
        Correlation length of that scene error, metres of wheel travel ((|ds_R| + |ds_L|) / 2: turning
        in place changes the scene too; at rest it is held). Used when the share is > 0.

    The library's defaults trust the reported covariance frame by frame; :data:`CAMERA_VISION_ERROR`
    are the values for vision on a real camera, which the daemon's config uses by default.
    """

    wheel_radius_m: float = 0.05
    wheel_base_m: float = 0.30
    ticks_per_rev: int = 2048
    tick_modulus: int = 2**32
    max_wheel_speed_mps: float = 1.0
    max_encoder_gap_s: float = 0.5
    wheel_noise_m2_per_m: float = 1e-5
    wheel_scale_walk_per_m: float = 1e-8
    wheel_base_walk_per_m: float = 1e-8
    wheel_scale_std: float = 0.03
    wheel_base_scale_std: float = 0.05
    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0
    x_std_m: float = 0.05
    y_std_m: float = 0.05
    yaw_std_rad: float = math.radians(2.0)
    history_s: float = 1.0
    max_history_samples: int = 4096
    vision_valid_probability: float = 0.9
    vision_accept_probability: float = 0.5
    outlier_yaw_range_rad: float = math.pi
    outlier_lateral_range_m: float = 2.0
    vision_covariance_scale: float = 1.0
    vision_update_scale: float = 1.0
    vision_correlated_share: float = 0.0
    vision_correlation_m: float = 0.5

    def __post_init__(self) -> None:
        for field in fields(self):
            value = getattr(self, field.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"FusionConfig.{field.name} must be a finite number, got {value!r}")
        positive = ("wheel_radius_m", "wheel_base_m", "ticks_per_rev", "tick_modulus",
                    "max_wheel_speed_mps", "max_encoder_gap_s", "x_std_m", "y_std_m", "yaw_std_rad",
                    "wheel_scale_std", "wheel_base_scale_std", "history_s", "max_history_samples",
                    "outlier_yaw_range_rad", "outlier_lateral_range_m", "vision_correlation_m")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"FusionConfig.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("wheel_noise_m2_per_m", "wheel_scale_walk_per_m", "wheel_base_walk_per_m"):
            if getattr(self, name) < 0:
                raise ValueError(f"FusionConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("vision_covariance_scale", "vision_update_scale"):
            if not getattr(self, name) >= 1.0:
                raise ValueError(f"FusionConfig.{name} must be >= 1, got {getattr(self, name)!r}")
        if not 0.0 <= self.vision_correlated_share < 1.0:
            raise ValueError(f"FusionConfig.vision_correlated_share must be in [0, 1), got {self.vision_correlated_share!r}")
        for name in ("vision_valid_probability", "vision_accept_probability"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise ValueError(f"FusionConfig.{name} must be in (0, 1), got {getattr(self, name)!r}")
        for name in ("ticks_per_rev", "tick_modulus", "max_history_samples"):
            if not isinstance(getattr(self, name), int):
                raise ValueError(f"FusionConfig.{name} must be an integer, got {getattr(self, name)!r}")

    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Initial state (6,), yaw folded into [-pi, pi] (exactly), and covariance (6, 6)."""
        state = np.array([self.x_m, self.y_m, wrap_angle_exact(self.yaw_rad), 1.0, 1.0, 1.0])
        std = np.array([self.x_std_m, self.y_std_m, self.yaw_std_rad,
                        self.wheel_scale_std, self.wheel_scale_std, self.wheel_base_scale_std])
        return state, np.diag(std**2)


@dataclass(frozen=True, slots=True)     # slots: built at 1 kHz, and twice as fast to build
class Estimate:
    """The fused estimate after an event.

    Attributes
    ----------
    t_s : float
        Time of the newest encoder sample it includes, seconds (NaN before the first).
    state : ndarray, shape (6,)
        ``[x_m, y_m, yaw_rad, k_r, k_l, k_b]``; yaw in [-pi, pi).
    cov : ndarray, shape (6, 6)
        Its covariance.
    odom_pose : ndarray, shape (3,)
        Odometry-only ``[x_m, y_m, yaw_rad]`` with the nominal parameters, from the initial pose.
    """

    t_s: float
    state: np.ndarray
    cov: np.ndarray
    odom_pose: np.ndarray


@dataclass(frozen=True, slots=True)
class VisionDecision:
    """What happened to one visual measurement.

    Attributes
    ----------
    t_capture_s : float
        Exposure time of its image, seconds.
    accepted : bool
        Whether it was applied.
    probability : float
        Posterior probability that it is valid (NaN when it was not tested).
    reason : str
        ``"accepted"``, ``"outlier"`` (failed the test), or why it was not tested:
        ``"older_than_history"``, ``"in_the_future"`` (captured more than
        ``max_encoder_gap_s`` after the newest encoder sample), ``"no_encoder_yet"``,
        ``"non_numeric"``, ``"non_finite"``, ``"bad_covariance"``.
    innovation : ndarray, shape (2,)
        ``[yaw_rad, lateral_m]`` measurement minus prediction (NaN where not computed).
    """

    t_capture_s: float
    accepted: bool
    probability: float
    reason: str
    innovation: np.ndarray


@dataclass(frozen=True, slots=True)
class EncoderRun:
    """What :meth:`Estimator.add_encoders` made of a run of encoder samples.

    Attributes
    ----------
    accepted : ndarray, shape (n,), bool
        Per input sample, whether it was accepted (rejections are counted as by ``add_encoder``).
    t_s : ndarray, shape (k,)
        Times of the accepted samples (k = ``accepted.sum()``), seconds.
    state : ndarray, shape (k, 6)
        State after each accepted sample, as :attr:`Estimate.state`.
    cov : ndarray, shape (k, 6, 6)
        Covariance after each accepted sample.
    odom_pose : ndarray, shape (k, 3)
        Odometry-only pose after each accepted sample.
    """

    accepted: np.ndarray
    t_s: np.ndarray
    state: np.ndarray
    cov: np.ndarray
    odom_pose: np.ndarray

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


class Estimator:
    """EKF over pose and odometry parameters with delayed visual updates.

    Parameters
    ----------
    config : FusionConfig
    """

    def __init__(self, config: FusionConfig):
        self._config = config
        scene = config.vision_correlated_share > 0.0
        self._consts = motion_constants(config.wheel_radius_m, config.ticks_per_rev, config.wheel_base_m,
                                        config.wheel_noise_m2_per_m, config.wheel_scale_walk_per_m,
                                        config.wheel_base_walk_per_m,
                                        1.0 / config.vision_correlation_m if scene else 0.0)
        self._metres_per_tick = float(self._consts[C_METRES_PER_TICK])
        self._limits = EncoderLimits.from_wheel(config.tick_modulus, config.max_encoder_gap_s,
                                                config.max_wheel_speed_mps, self._metres_per_tick)
        gate = GateParams(config.vision_valid_probability, config.vision_accept_probability,
                          config.outlier_yaw_range_rad, config.outlier_lateral_range_m,
                          config.vision_update_scale, config.vision_correlated_share)
        self._history = History(self._consts, gate, config.history_s, config.max_history_samples)
        self._initial_state, self._initial_cov = config.initial_state()
        # the filter's own start: the scene error unknown, at its stationary (unit) variance
        self._filter_state = np.concatenate([self._initial_state, np.zeros(FILTER_SIZE - STATE_SIZE)])
        self._filter_cov = np.zeros((FILTER_SIZE, FILTER_SIZE))
        self._filter_cov[:STATE_SIZE, :STATE_SIZE] = self._initial_cov
        if scene:
            self._filter_cov[B_YAW, B_YAW] = self._filter_cov[B_LATERAL, B_LATERAL] = 1.0
        self._odom = self._initial_state[:3].copy()
        self._reference: tuple[float, int, int] | None = None   # last accepted (t_s, left, right)
        self._candidate: tuple[float, int, int] | None = None   # last rejected, for re-anchoring
        # what the link said before the next sample: "reset" (reanchor_encoders) or "gap" (resume_after_gap)
        self._link_event: str | None = None
        self._arrivals = 0
        self._counters: Counter[str] = Counter()
        self._run_reference = np.zeros(3)       # add_encoders' reference sample for the compiled run

    # ------------------------------------------------------------------ encoder
    def add_encoder(self, t_s: float, left_ticks: int, right_ticks: int) -> Estimate | None:
        """Predict through one encoder sample.

        Parameters
        ----------
        t_s : float
            Sample time, seconds (host monotonic).
        left_ticks, right_ticks : int
            Cumulative tick counts, wrapping at ``config.tick_modulus``.

        Returns
        -------
        Estimate or None
            The estimate after the sample, or None when the sample was rejected (counted under
            ``encoder_rejected_<reason>``: ``non_numeric``, ``non_finite``, ``non_integer_ticks``,
            ``ticks_out_of_range`` (outside ``[0, tick_modulus)``),
            ``time_backwards``, ``time_repeated``, ``time_jump``, ``tick_jump``). Accepted
            samples count as ``encoder_accepted``; re-anchoring and bridged link gaps as
            ``encoder_reanchored`` and ``encoder_gap_bridged`` as well.

        Notes
        -----
        After a glitch (a clock step, an MCU reset zeroing its counters) every later sample would
        be rejected against the last good one; so when two consecutive rejected samples agree
        with each other, the filter re-anchors on them (``encoder_reanchored``): the motion
        across the glitch is lost, the history restarts, and the estimate continues. A caller that
        knows of the reset (the MCU link reports it) calls :meth:`reanchor_encoders` first and
        loses no sample; after a link gap without a reset it calls :meth:`resume_after_gap`.
        """
        sample = self._parse_encoder(t_s, left_ticks, right_ticks)
        if isinstance(sample, str):
            self._reject_encoder(sample, None)
            return None
        t_s, left, right = sample
        modulus = self._config.tick_modulus
        if not (0 <= left < modulus and 0 <= right < modulus):
            self._reject_encoder("ticks_out_of_range", None)
            return None
        if self._reference is None:
            self._reference = sample
            self._link_event = None
            self._history.reset(t_s, self._filter_state, self._filter_cov)
            self._counters["encoder_accepted"] += 1
            return self.estimate
        if self._link_event is not None and t_s > self._reference[0]:
            estimate = self._after_link_event(sample)
            if estimate is not None:
                return estimate
        problem, d_left, d_right = self._check_step(self._reference, sample)
        if problem is not None:
            if self._candidate is None:
                self._reject_encoder(problem, sample)
                return None
            again, d_left, d_right = self._check_step(self._candidate, sample)
            if again is not None:
                self._reject_encoder(problem, sample)
                return None
            # two rejected samples agree: restart from the first of them
            self._history.reset(self._candidate[0], self._history.state.copy(), self._history.cov.copy())
            self._counters["encoder_reanchored"] += 1
            self._link_event = None
        self._accept_step(sample, d_left, d_right)
        revised = self._history.append(t_s, d_left, d_right)
        if revised:
            self._count_revisions(revised)
        return self.estimate

    def _accept_step(self, sample: tuple[float, int, int], left_delta_ticks: int, right_delta_ticks: int) -> None:
        """Bookkeeping of an accepted sample that follows the reference by these increments."""
        self._set_reference(sample)
        dead_reckon(self._odom, left_delta_ticks, right_delta_ticks, self._metres_per_tick,
                    self._config.wheel_base_m)

    def _set_reference(self, sample: tuple[float, int, int]) -> None:
        """``sample`` accepted: the next one is checked against it."""
        self._candidate = None
        self._reference = sample
        self._counters["encoder_accepted"] += 1

    def reanchor_encoders(self) -> None:
        """Take the next encoder sample as a new tick baseline: call after an MCU reset.

        An MCU that resets (a reboot, or a reset while the cable was out, which the link detects)
        restarts its counters, so no increment may be integrated across the reset. The next sample
        later than the last accepted one is accepted as it is, with the estimate unchanged (no pose
        jump; the motion between the last sample before the reset and this one is lost, as it is
        unknown, and vision corrects the pose), and counted ``encoder_reanchored``. The history
        restarts there, so a visual measurement captured before it is then refused as
        ``older_than_history``. Without this call the estimator still recovers (two agreeing
        rejected samples re-anchor it, see :meth:`add_encoder`), at the cost of one rejected sample
        and a counted ``tick_jump`` or ``time_*`` rejection. Idempotent until the next sample.
        """
        self._link_event = "reset"

    def resume_after_gap(self) -> None:
        """Integrate the wheel travel over a link gap: call when the link comes back WITHOUT a reset.

        While the cable was out (or the link stalled) the MCU kept counting, so the next sample's
        increments are the travel over the gap. If that sample comes more than
        ``max_encoder_gap_s`` after the last accepted one (which :meth:`add_encoder` alone rejects
        as ``time_jump`` and then re-anchors on, losing the travel), the travel is integrated as
        one step, counted ``encoder_gap_bridged``: the model's noise, plus a position variance of
        ``(GAP_POSITION_STD_PER_M * path_m)**2`` on x and y, since the path taken in between is
        unknown (the heading change is not: it follows from the two wheels' travel); the history
        restarts after it. If the increments are more than the wheels can do in that time
        (``max_wheel_speed_mps``), the MCU must have reset after all, and the sample re-anchors as
        after :meth:`reanchor_encoders`. A sample within ``max_encoder_gap_s`` is an ordinary one.
        A :meth:`reanchor_encoders` still pending is kept (a reset, then the link up again).
        """
        if self._link_event != "reset":
            self._link_event = "gap"

    def _after_link_event(self, sample: tuple[float, int, int]) -> Estimate | None:
        """The first sample after :meth:`reanchor_encoders` / :meth:`resume_after_gap`, later than the
        reference; None when it is an ordinary sample after all (a short gap)."""
        assert self._reference is not None
        event, self._link_event = self._link_event, None
        t_s = sample[0]
        if event == "gap":
            problem, d_left, d_right = self._check_step(self._reference, sample, max_gap_s=math.inf)
            if problem is None and t_s - self._reference[0] <= self._limits.max_encoder_gap_s:
                return None
            if problem is None:
                path_m = 0.5 * self._metres_per_tick * (abs(d_left) + abs(d_right))
                self._history.restart_after_step(t_s, d_left, d_right, (GAP_POSITION_STD_PER_M * path_m) ** 2)
                self._accept_step(sample, d_left, d_right)
                self._counters["encoder_gap_bridged"] += 1
                return self.estimate
        # a new tick baseline: nothing integrated across it, the estimate kept
        self._history.reset(t_s, self._history.state.copy(), self._history.cov.copy())
        self._set_reference(sample)
        self._counters["encoder_reanchored"] += 1
        return self.estimate

    def add_encoders(self, t_s, left_ticks, right_ticks) -> EncoderRun:
        """Predict through a run of encoder samples: the same as calling :meth:`add_encoder` on each.

        The batch path for replaying a log: runs of ordinary samples go through one compiled
        call (which pauses after a sample that evicts history rows, done then as ``add_encoder``
        does it), and any sample needing more (a rejection, a re-anchoring, a measurement to move
        behind it, compacting the history) through ``add_encoder``; so states, covariances,
        counters and decisions are identical to the per-sample path, bit for bit.

        Parameters
        ----------
        t_s : array_like, shape (n,)
            Sample times, seconds.
        left_ticks, right_ticks : array_like of int, shape (n,)
            Cumulative tick counts, wrapping at ``config.tick_modulus``.

        Returns
        -------
        EncoderRun
            Which samples were accepted, and the estimate after each accepted one.
        """
        times = np.asarray(t_s)
        lefts, rights = np.asarray(left_ticks), np.asarray(right_ticks)
        if not (times.ndim == lefts.ndim == rights.ndim == 1 and times.shape == lefts.shape == rights.shape):
            raise ValueError(f"add_encoders needs three equally long 1-D sequences, got shapes "
                             f"{times.shape}, {lefts.shape}, {rights.shape}")
        n = times.shape[0]
        accepted = np.zeros(n, dtype=bool)
        odom_out = np.empty((n, 3))
        chunks: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        # the compiled run takes float times and int64 ticks below 2**53; anything else goes per sample
        batchable = (times.dtype.kind in "fiu" and lefts.dtype.kind in "iu" and rights.dtype.kind in "iu"
                     and self._config.tick_modulus < 2**53)
        if batchable:
            times_f = times.astype(np.float64, copy=False)
            lefts_i = lefts.astype(np.int64, copy=False)    # a uint64 beyond int64 turns negative: per sample
            rights_i = rights.astype(np.int64, copy=False)
        i = 0
        batched_rows = 0     # the newest history rows, appended by the compiled runs since the last copy
        while i < n:
            count = 0
            if batchable and self._reference is not None and self._link_event is None:
                self._run_reference[:] = self._reference
                count = self._history.append_run(times_f, lefts_i, rights_i, i, self._run_reference,
                                                 self._limits, self._odom, odom_out)
            if count:
                last = i + count - 1
                self._reference = (float(times_f[last]), int(lefts_i[last]), int(rights_i[last]))
                self._candidate = None
                self._counters["encoder_accepted"] += count
                batched_rows += count
                accepted[i:i + count] = True
                i += count
                continue
            if batched_rows:        # copied out before add_encoder may compact the history
                chunks.append(self._history.newest_rows(batched_rows))
                batched_rows = 0
            estimate = self.add_encoder(times[i].item(), lefts[i].item(), rights[i].item())
            if estimate is not None:
                accepted[i] = True
                odom_out[i] = estimate.odom_pose
                chunks.append((np.array([estimate.t_s]), estimate.state[None], estimate.cov[None]))
            i += 1
        if batched_rows:
            chunks.append(self._history.newest_rows(batched_rows))
        if len(chunks) == 1:
            t_out, state_out, cov_out = chunks[0]
        elif chunks:
            t_out, state_out, cov_out = (np.concatenate(parts) for parts in zip(*chunks))
        else:
            t_out, state_out, cov_out = np.empty(0), np.empty((0, STATE_SIZE)), np.empty((0, STATE_SIZE, STATE_SIZE))
        return EncoderRun(accepted, t_out, state_out, cov_out,
                          odom_out if len(t_out) == n else odom_out[accepted])

    def _parse_encoder(self, t_s, left_ticks, right_ticks) -> tuple[float, int, int] | str:
        """(t, left, right) as float and ints, or the rejection reason."""
        if type(t_s) is float and type(left_ticks) is int and type(right_ticks) is int:
            # the types the drivers produce, checked first because this runs at 1 kHz
            return (t_s, left_ticks, right_ticks) if math.isfinite(t_s) else "non_finite"
        values = (t_s, left_ticks, right_ticks)
        if not all(isinstance(v, _NUMBER_TYPES) and not isinstance(v, bool) for v in values):
            return "non_numeric"
        try:
            t, left_f, right_f = (float(v) for v in values)
        except OverflowError:           # an integer beyond any float
            return "non_finite"
        if not (math.isfinite(t) and math.isfinite(left_f) and math.isfinite(right_f)):
            return "non_finite"
        if not (left_f.is_integer() and right_f.is_integer()):
            return "non_integer_ticks"
        return t, int(left_ticks), int(right_ticks)

    def _check_step(self, old: tuple[float, int, int], new: tuple[float, int, int],
                    max_gap_s: float | None = None) -> tuple[str | None, int, int]:
        """Why ``new`` cannot follow ``old`` (or None), and the signed tick increments (left, right).

        :mod:`fusion.encoder_step`'s rule with this estimator's limits (``max_gap_s`` replaces
        ``max_encoder_gap_s`` when given).
        """
        limits = self._limits
        modulus = limits.tick_modulus
        d_left = tick_delta(new[1], old[1], modulus)
        d_right = tick_delta(new[2], old[2], modulus)
        code = step_problem(new[0] - old[0], d_left, d_right,
                            limits.max_encoder_gap_s if max_gap_s is None else max_gap_s,
                            limits.max_ticks_per_s, limits.slack_ticks)
        if code != STEP_OK:
            return STEP_REASONS[code], 0, 0
        return None, d_left, d_right

    def _reject_encoder(self, reason: str, sample: tuple[float, int, int] | None) -> None:
        """Count a rejection; ``sample`` (when its format was good) becomes the re-anchoring candidate."""
        self._counters[f"encoder_rejected_{reason}"] += 1
        if sample is not None:
            self._candidate = sample

    # ------------------------------------------------------------------ vision
    def add_vision(self, t_capture_s: float, yaw_rad: float, lateral_m: float | None,
                   cov: np.ndarray) -> VisionDecision:
        """Test a visual measurement and apply it at its capture time.

        Parameters
        ----------
        t_capture_s : float
            Exposure time of the image, seconds; may be earlier than encoder samples already
            added (up to ``config.history_s``) and earlier than other measurements.
        yaw_rad : float
            Robot yaw relative to the corridor axis, modulo 180 deg, as vision measures it.
        lateral_m : float or None
            Lateral position as if facing +x; None for a yaw-only measurement.
        cov : array_like, shape (2, 2)
            ``[yaw, lateral]`` covariance, rad^2 / m^2 (only ``cov[0, 0]`` matters if yaw-only).

        Returns
        -------
        VisionDecision
            Counted under ``vision_accepted`` or ``vision_rejected_<reason>``. Applying a late
            measurement re-tests the later ones; a decision that flips is re-counted and
            ``vision_revised`` incremented, so the counts match a filter fed in time order.
        """
        nan2 = np.full(2, np.nan)
        scalars = (t_capture_s, yaw_rad) if lateral_m is None else (t_capture_s, yaw_rad, lateral_m)
        if not all(isinstance(v, _NUMBER_TYPES) and not isinstance(v, bool) for v in scalars):
            return self._reject_vision(float("nan"), "non_numeric", nan2)
        try:
            t = float(t_capture_s)
            z = np.array([yaw_rad, np.nan if lateral_m is None else lateral_m], dtype=np.float64)
        except OverflowError:           # an integer beyond any float
            return self._reject_vision(float("nan"), "non_finite", nan2)
        try:
            R = np.array(cov, dtype=np.float64)
        except OverflowError:
            return self._reject_vision(t, "bad_covariance", nan2)
        except (TypeError, ValueError):
            return self._reject_vision(t, "non_numeric", nan2)
        yaw_only = lateral_m is None
        if not (math.isfinite(t) and np.isfinite(z[0]) and (yaw_only or np.isfinite(z[1]))):
            return self._reject_vision(t, "non_finite", nan2)
        if R.shape != (2, 2) or not _usable_covariance(R[:1, :1] if yaw_only else R):
            return self._reject_vision(t, "bad_covariance", nan2)
        if self._history.empty:
            return self._reject_vision(t, "no_encoder_yet", nan2)
        if t < self._history.oldest_replayable_time_s:
            return self._reject_vision(t, "older_than_history", nan2)
        if t > self._history.newest_time_s + self._config.max_encoder_gap_s:
            # an image cannot be exposed after the encoders went quiet: the clocks disagree
            return self._reject_vision(t, "in_the_future", nan2)
        event = VisionEvent(t, z, R * self._config.vision_covariance_scale, self._arrivals)
        self._arrivals += 1
        revised = self._history.insert(event)
        result = event.decision
        self._counters["vision_accepted" if result.accepted else "vision_rejected_outlier"] += 1
        if revised:
            self._count_revisions(revised)
        return VisionDecision(t, result.accepted, result.probability,
                              "accepted" if result.accepted else "outlier", result.innovation.copy())

    def _reject_vision(self, t: float, reason: str, innovation: np.ndarray) -> VisionDecision:
        self._counters[f"vision_rejected_{reason}"] += 1
        return VisionDecision(t, False, float("nan"), reason, innovation)

    def _count_revisions(self, revised: list[VisionEvent]) -> None:
        for event in revised:
            now_accepted = event.decision.accepted
            self._counters["vision_accepted"] += 1 if now_accepted else -1
            self._counters["vision_rejected_outlier"] += -1 if now_accepted else 1
            self._counters["vision_revised"] += 1

    # ------------------------------------------------------------------ queries
    def prior_at(self, t_s: float) -> tuple[float, float, np.ndarray]:
        """The filter's [yaw, lateral] at time ``t_s`` as vision measures them (for its prior).

        Parameters
        ----------
        t_s : float
            Usually an image's capture time; the state after the last encoder sample at or
            before it is used (the newest one for a later time, the oldest kept for an earlier).

        Returns
        -------
        yaw_rad, lateral_m : float
            Folded to the +x axis: yaw modulo 180 deg in [-pi/2, pi/2], lateral as if facing +x.
        cov : ndarray, shape (2, 2)
            ``[yaw, lateral]`` covariance, rad^2 / m^2.
        """
        if self._history.empty:
            state, cov = self._initial_state, self._initial_cov
        else:
            state, cov = self._history.snapshot_at(float(t_s))
        return fold(state, cov)

    @property
    def estimate(self) -> Estimate:
        """The current estimate (after the newest accepted encoder sample)."""
        if self._history.empty:
            return Estimate(float("nan"), self._initial_state.copy(), self._initial_cov.copy(),
                            self._odom.copy())
        t_s, state, cov = self._history.newest_copy()
        return Estimate(t_s, state, cov, self._odom.copy())

    @property
    def counters(self) -> dict[str, int]:
        """Accepted and rejected counts by reason (keys described in add_encoder / add_vision)."""
        return {key: value for key, value in self._counters.items() if value}

    @property
    def config(self) -> FusionConfig:
        return self._config


def _usable_covariance(R: np.ndarray) -> bool:
    """Finite, symmetric (to round-off) and positive definite; R is (1, 1) or (2, 2).

    Plain floats, not numpy.linalg: this runs for every visual measurement.
    """
    values = R.ravel().tolist()
    if not all(map(math.isfinite, values)):
        return False
    scale = max(map(abs, values))
    if not scale > 0.0 or (len(values) == 4 and abs(values[1] - values[2]) > 1e-9 * scale):
        return False
    # positive definite: its Cholesky factor exists (the update solves through it)
    if not values[0] > 0.0:
        return False
    return len(values) == 1 or values[3] - values[2] ** 2 / values[0] > 0.0


__all__ = ["CAMERA_VISION_ERROR", "EncoderRun", "Estimate", "Estimator", "FusionConfig", "STATE_SIZE", "VisionDecision"]
