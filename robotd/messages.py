"""Bodies of the daemon's published messages (``pose``, ``odom``, ``vision``), from estimates and results.

docs/api.md specifies them; the server adds ``"v"`` and ``"seq"``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from robotd.fusion.estimator import EncoderRun, VisionDecision

if TYPE_CHECKING:
    from robotd.vision.pipeline import VisionMeasurement


def _plain(value: float | None) -> float | None:
    """A float for a body, None for NaN, Inf or None (subscribers get plain values)."""
    return None if value is None or not math.isfinite(value) else float(value)


def pose_bodies(run: EncoderRun, every_n: int, offset: int) -> list[tuple[dict, dict]]:
    """(pose, odom) bodies of every ``every_n``-th estimate of a run, counting from ``offset``.

    ``t_s`` is the time of the encoder sample the estimate includes; ``cov`` the 3x3 pose block.
    """
    out = []
    times = run.t_s.tolist()
    for k in range(len(times)):
        if (offset + k) % every_n:
            continue
        x, y, yaw, k_r, k_l, k_b = run.state[k].tolist()
        cov = run.cov[k, :3, :3].tolist()
        ox, oy, oyaw = run.odom_pose[k].tolist()
        out.append(({"t_s": times[k], "x_m": x, "y_m": y, "yaw_rad": yaw, "cov": cov,
                     "k_r": k_r, "k_l": k_l, "k_b": k_b},
                    {"t_s": times[k], "x_m": ox, "y_m": oy, "yaw_rad": oyaw}))
    return out


def decision_reason(measurement: VisionMeasurement, decision: VisionDecision | None) -> str:
    """Why a measurement was accepted or not: the filter's reason, else vision's own error."""
    if decision is not None:
        return decision.reason
    return measurement.error or "no fix"


def guard_vision(decision: VisionDecision | None) -> bool | None:
    """What a vision result tells the localisation guard: True accepted, False rejected by the
    filter's gate (an outlier), None no usable fix (vision found none, or the filter could not test
    it: too old, no encoder yet, ...)."""
    if decision is None:
        return None
    if decision.accepted:
        return True
    return False if decision.reason == "outlier" else None


def vision_message(measurement: VisionMeasurement, decision: VisionDecision | None, t_s: float) -> dict:
    """The ``vision`` body: the measurement, the filter's decision and reason, the test's figure, timings."""
    reason = decision_reason(measurement, decision)
    cov = None if measurement.cov is None else [[_plain(v) for v in row] for row in measurement.cov.tolist()]
    return {"t_s": t_s, "t_capture_s": measurement.t_capture_s, "ok": bool(measurement.ok),
            "accepted": bool(decision is not None and decision.accepted), "reason": reason,
            "probability": None if decision is None else _plain(decision.probability),
            "yaw_rad": _plain(measurement.yaw_rad), "pitch_rad": _plain(measurement.pitch_rad),
            "lateral_m": _plain(measurement.lateral_m), "cov": cov,
            "timings_ms": {k: round(v * 1000.0, 3) for k, v in measurement.timings_s.items()}}
