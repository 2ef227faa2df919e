"""The localiser: the one sequence that turns encoder runs and camera frames into fused estimates.

``robotd`` (the daemon) and ``robotd-replay`` both drive it, so "replay runs exactly as the daemon
did" holds by construction:

1. encoder samples go to the Estimator in runs (:meth:`Localiser.add_encoders`);
2. a frame's prior is taken at its exposure time (:meth:`Localiser.prior`), when the frame is
   taken up;
3. the frame is measured against that prior (:func:`measure`; the daemon does this on its vision
   thread, replay at once);
4. the measurement goes to the Estimator as a delayed update at its exposure time
   (:meth:`Localiser.apply_measurement`, or :meth:`Localiser.apply_fix` for a logged result).

The record order of a daemon log is the order of these calls, and a logged vision result holds
exactly the floats :meth:`apply_measurement` fed to the filter, so replaying the log with its
vision results reproduces the daemon's estimates bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from robotd import records
from robotd.fusion.estimator import EncoderRun, Estimator, FusionConfig, VisionDecision

if TYPE_CHECKING:   # the vision stack loads only where frames are measured
    from robotd.vision.pipeline import Prior, VisionMeasurement, VisionPipeline


def measure(pipeline: VisionPipeline, image: np.ndarray, prior: Prior, t_capture_s: float) -> VisionMeasurement:
    """Step 3: measure one grey frame against the prior taken at its exposure time.

    Safe to call on a worker thread: it touches neither the Estimator nor the localiser (the
    kernels release the GIL).
    """
    return pipeline.measure(image, prior, t_capture_s=t_capture_s)


class Localiser:
    """The Estimator with the steps of the localisation sequence (see the module docstring).

    Parameters
    ----------
    estimator : Estimator
        Owned by the caller's thread (the daemon's event loop, or the replay loop).
    """

    def __init__(self, estimator: Estimator) -> None:
        self.estimator = estimator
        self._reset_pending = False     # an MCU reset since the last sample: a link_up must not undo it

    def add_encoders(self, t_s: list[float], left_ticks: list[int], right_ticks: list[int]) -> EncoderRun:
        """Step 1: predict through a run of encoder samples (see ``Estimator.add_encoders``)."""
        self._reset_pending = False
        return self.estimator.add_encoders(t_s, left_ticks, right_ticks)

    def prior(self, t_capture_s: float) -> Prior:
        """Step 2: the filter's [yaw, lateral] prediction at a frame's exposure time."""
        from robotd.vision.pipeline import Prior

        yaw_rad, lateral_m, cov = self.estimator.prior_at(t_capture_s)
        return Prior(yaw_rad, lateral_m, cov)

    def apply_measurement(self, measurement: VisionMeasurement) -> VisionDecision | None:
        """Step 4: feed a measurement to the filter at its exposure time; None when it holds no fix."""
        if not measurement.ok:
            return None
        return self.apply_fix(measurement.t_capture_s, measurement.yaw_rad, measurement.lateral_m, measurement.cov)

    def apply_fix(self, t_capture_s: float, yaw_rad: float, lateral_m: float | None, cov: object) -> VisionDecision:
        """Step 4 for a fix as a log holds it (``records.parse_vision``): yaw, lateral or None, 2x2 cov.

        A lateral value with an infinite variance is a yaw-only measurement (no trustworthy
        corner lines): it goes to the filter as one.
        """
        cov_2x2 = np.asarray(cov, dtype=np.float64)
        if lateral_m is not None and not math.isfinite(cov_2x2[1, 1]):
            lateral_m = None
        return self.estimator.add_vision(t_capture_s, yaw_rad, lateral_m, cov_2x2)

    def frame(self, pipeline: VisionPipeline, image: np.ndarray, t_capture_s: float
              ) -> tuple[VisionMeasurement, VisionDecision | None]:
        """Steps 2-4 at once (replay): prior, measure, apply; the measurement and its decision."""
        measurement = measure(pipeline, image, self.prior(t_capture_s), t_capture_s)
        return measurement, self.apply_measurement(measurement)

    def set_pose(self, fusion: FusionConfig) -> None:
        """Restart the filter from the pose (and standard deviations) in ``fusion`` (the ``set_pose`` command).

        The odometry parameters restart at their nominal values with the rest of the filter.
        """
        self.estimator = Estimator(fusion)

    def apply_event(self, kind: str, body: dict) -> None:
        """What an ``event`` does to the filter, live and in replay (the daemon records each event
        where it applied it): ``mcu_reset`` re-anchors odometry (ticks restarted), ``link_up`` and
        ``samples_lost`` let the next sample bridge the gap (the MCU kept counting), ``set_pose`` restarts the filter at
        the recorded pose; other events change nothing.

        Raises
        ------
        RecordError
            A ``set_pose`` event without one of its numbers.
        """
        if kind == "mcu_reset":
            self.estimator.reanchor_encoders()
            self._reset_pending = True
        elif kind in ("link_up", "samples_lost") and not self._reset_pending:
            self.estimator.resume_after_gap()
        elif kind == "set_pose":
            x_m, y_m, yaw_rad, x_std_m, y_std_m, yaw_std_rad = (float(records.field(body, key, "event"))
                                                                for key in SET_POSE_KEYS)
            self.set_pose(replace(self.estimator.config, x_m=x_m, y_m=y_m, yaw_rad=yaw_rad, x_std_m=x_std_m,
                                  y_std_m=y_std_m, yaw_std_rad=yaw_std_rad))


SET_POSE_KEYS = ("x_m", "y_m", "yaw_rad", "x_std_m", "y_std_m", "yaw_std_rad")
"""The fields of a ``set_pose`` event: the FusionConfig fields it sets."""
