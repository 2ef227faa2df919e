"""The localisation guard: whether the fused pose is good enough to drive a goal on, now.

Pure bookkeeping: the daemon feeds it every fused pose and every vision decision and asks
:meth:`LocalisationGuard.problem` before it accepts a goal and while one runs (a problem stops the
robot and fails the goal with the cause). The rules (docs/navigation.md, "Safety during a goal"):

* ``not_localised``: vision is enabled and no image was accepted by the filter's gate since the
  start or the last :meth:`~LocalisationGuard.reset` (set_pose, filter restart), or the last
  ``max_vision_rejections`` decisions in a row were rejections: the pose and what the camera sees
  disagree (a robot started far from its configured pose), so driving would go where the filter
  believes, not where the robot is.
* ``localisation_uncertain``: the fused lateral (y) or yaw standard deviation is beyond the
  safety limit.
* ``vision_absent``: vision is enabled and the robot drove more than ``max_blind_distance_m``
  since the last accepted image (a stalled or covered camera). With vision disabled the robot runs
  on odometry alone by choice and this rule is off; the uncertainty rule still holds.
"""

from __future__ import annotations

import math

import numpy as np


class LocalisationGuard:
    """Why driving on the fused pose is not safe now, if it is not.

    Parameters
    ----------
    max_lateral_std_m : float
        Largest fused lateral standard deviation, metres (``safety.max_lateral_std_m``).
    max_yaw_std_rad : float
        Largest fused yaw standard deviation, radians (``safety.max_yaw_std_deg``).
    max_blind_distance_m : float or None
        Longest travel since the last accepted image, metres; None: no limit.
    max_vision_rejections : int
        Rejections in a row after which the robot counts as not localised.
    vision_enabled : bool
        False: odometry only (no image is expected; the vision rules are off).
    """

    def __init__(self, max_lateral_std_m: float, max_yaw_std_rad: float, max_blind_distance_m: float | None,
                 max_vision_rejections: int, vision_enabled: bool) -> None:
        self.max_lateral_std_m = max_lateral_std_m
        self.max_yaw_std_rad = max_yaw_std_rad
        self.max_blind_distance_m = max_blind_distance_m
        self.max_vision_rejections = max_vision_rejections
        self.vision_enabled = vision_enabled
        self._last_xy: tuple[float, float] | None = None
        self._lateral_std_m = 0.0
        self._yaw_std_rad = 0.0
        self.reset()

    def reset(self) -> None:
        """Forget the vision history: not localised until the next accepted image (set_pose, restart)."""
        self._localised = False
        self._rejections_in_row = 0
        self.blind_distance_m = 0.0

    def on_pose(self, x_m: float, y_m: float, cov3: np.ndarray) -> None:
        """One fused pose and its (x, y, yaw) covariance, shape (3, 3); accumulates the distance driven."""
        if self._last_xy is not None:
            step_m = math.hypot(x_m - self._last_xy[0], y_m - self._last_xy[1])
            if math.isfinite(step_m):
                self.blind_distance_m += step_m
        self._last_xy = (x_m, y_m)
        cov = np.asarray(cov3, dtype=float)
        # a non-finite or negative variance is no bound at all: it reads as infinitely uncertain
        self._lateral_std_m = _std(cov[1, 1])
        self._yaw_std_rad = _std(cov[2, 2])

    def on_vision(self, accepted: bool | None) -> None:
        """One vision result: True accepted by the filter's gate, False rejected, None no fix in the image."""
        if accepted is None:
            return          # an image without a fix is no evidence against the pose
        if accepted:
            self._localised = True
            self._rejections_in_row = 0
            self.blind_distance_m = 0.0
        else:
            self._rejections_in_row += 1

    def problem(self) -> tuple[str, str] | None:
        """(cause, detail) why driving on this pose is not safe now; None when it is."""
        if self.vision_enabled:
            if not self._localised:
                return ("not_localised", "no camera image has been accepted by the filter since the start "
                        "or the last pose reset")
            if self._rejections_in_row >= self.max_vision_rejections:
                return ("not_localised", f"the last {self._rejections_in_row} vision measurements in a row were "
                        "rejected by the filter's gate (the pose disagrees with what the camera sees)")
        if not self._lateral_std_m <= self.max_lateral_std_m:
            return ("localisation_uncertain", f"lateral std {self._lateral_std_m:.3f} m is beyond "
                    f"safety.max_lateral_std_m {self.max_lateral_std_m:.3f}")
        if not self._yaw_std_rad <= self.max_yaw_std_rad:
            return ("localisation_uncertain", f"yaw std {math.degrees(self._yaw_std_rad):.2f} deg is beyond "
                    f"safety.max_yaw_std_deg {math.degrees(self.max_yaw_std_rad):.2f}")
        if (self.vision_enabled and self.max_blind_distance_m is not None
                and self.blind_distance_m > self.max_blind_distance_m):
            return ("vision_absent", f"driven {self.blind_distance_m:.2f} m since the last accepted image, "
                    f"beyond safety.max_blind_distance_m {self.max_blind_distance_m:.2f}")
        return None

    def status(self) -> dict:
        """The guard's state for the daemon's status: the problem, stds, blind distance, rejections in a row."""
        problem = self.problem()
        return {"problem": None if problem is None else problem[0],
                "detail": None if problem is None else problem[1],
                "lateral_std_m": self._lateral_std_m, "yaw_std_rad": self._yaw_std_rad,
                "blind_distance_m": self.blind_distance_m, "vision_rejections_in_row": self._rejections_in_row}


def _std(variance: float) -> float:
    return math.sqrt(variance) if math.isfinite(variance) and variance >= 0.0 else math.inf
