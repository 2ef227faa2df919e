"""The picture a person tuning the camera wants: segments by class, the VP, the corners, the estimate.

Everything is drawn in the input image's (distorted) pixels: the VP and the corner lines the estimate
implies are projected through the lens model, so a matched corner that sits on its image edge shows
that calibration, mount and corridor size agree.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .camera_model import CameraModel
from .geometry import CORNERS, CameraMount, Corridor, camera_position, rotation_corridor_from_camera
from .line_classes import BASEBOARD, CORNER_CODES, OTHER, THROUGH_VP, TRANSVERSE, VERTICAL
from .pipeline import VisionMeasurement, to_grey

# BGR colours per line class; the corner lines get bright, distinct ones
CLASS_COLOURS: dict[int, tuple[int, int, int]] = {
    OTHER: (128, 128, 128),
    THROUGH_VP: (0, 200, 255),
    VERTICAL: (255, 128, 0),
    TRANSVERSE: (200, 0, 200),
    CORNER_CODES["floor_left"]: (0, 255, 0),
    CORNER_CODES["floor_right"]: (0, 0, 255),
    CORNER_CODES["ceiling_left"]: (255, 255, 0),
    CORNER_CODES["ceiling_right"]: (255, 0, 255),
    BASEBOARD: (0, 128, 255),
}
_ESTIMATE_COLOUR = (255, 255, 255)
_FAILURE_COLOUR = (0, 0, 255)
# corner lines are drawn from this far ahead of the camera to the far end, metres
_CORNER_NEAR_M, _CORNER_FAR_M, _CORNER_SAMPLES = 0.3, 200.0, 120


def _to_bgr(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    grey = to_grey(image)
    if isinstance(grey, str) or grey.shape != (size[1], size[0]):
        return np.zeros((size[1], size[0], 3), dtype=np.uint8)
    return cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)


def _distorted(camera: CameraModel, ideal_px: np.ndarray) -> np.ndarray:
    """Undistorted pixels of K -> input-image pixels, shape (N, 2)."""
    rays = np.linalg.solve(camera.K, np.column_stack([ideal_px, np.ones(len(ideal_px))]).T).T
    return camera.project(rays)


def corner_polyline_px(camera: CameraModel, mount: CameraMount, corridor: Corridor, name: str,
                       yaw_rad: float, pitch_rad: float, lateral_m: float) -> np.ndarray:
    """Image points (distorted pixels) of a corner line seen from a pose, shape (M, 2), in-front part only."""
    camera_at = camera_position(0.0, lateral_m, yaw_rad, mount)
    y_m, z_m = corridor.corner(name)
    along = np.geomspace(_CORNER_NEAR_M, _CORNER_FAR_M, _CORNER_SAMPLES)
    world = np.column_stack([camera_at[0] + along, np.full_like(along, y_m), np.full_like(along, z_m)])
    R = rotation_corridor_from_camera(yaw_rad, pitch_rad)
    in_camera = (R.T @ (world - camera_at).T).T
    in_camera = in_camera[in_camera[:, 2] > 0.05]
    # only the part that lands near the image: a lens model far outside its calibrated field folds back
    ideal = (camera.K @ (in_camera / in_camera[:, 2:3]).T).T[:, :2]
    margin_x, margin_y = 0.25 * camera.width_px, 0.25 * camera.height_px
    near = ((ideal[:, 0] > -margin_x) & (ideal[:, 0] < camera.width_px + margin_x)
            & (ideal[:, 1] > -margin_y) & (ideal[:, 1] < camera.height_px + margin_y))
    in_camera = in_camera[near]
    return camera.project(in_camera) if len(in_camera) else np.zeros((0, 2))


def _estimate_text(measurement: VisionMeasurement) -> list[str]:
    if math.isnan(measurement.yaw_rad):
        return []
    text = f"yaw {math.degrees(measurement.yaw_rad):+.2f} deg  pitch {math.degrees(measurement.pitch_rad):+.2f} deg"
    if measurement.lateral_m is not None:
        text += f"  lateral {measurement.lateral_m:+.3f} m"
    lines = [text]
    if measurement.cov is not None:
        yaw_std = math.degrees(math.sqrt(measurement.cov[0, 0]))
        std = f"std yaw {yaw_std:.2f} deg"
        if math.isfinite(measurement.cov[1, 1]):
            std += f"  lateral {math.sqrt(measurement.cov[1, 1]) * 100:.1f} cm"
        lines.append(std)
    if measurement.corners:
        lines.append("corners: " + ", ".join(measurement.corners))
    return lines


def draw_overlay(image: np.ndarray, measurement: VisionMeasurement, camera: CameraModel,
                 mount: CameraMount | None = None, corridor: Corridor | None = None) -> np.ndarray:
    """Draw a measurement onto its image.

    Parameters
    ----------
    image : ndarray
        The image the measurement came from (grey or colour, uint8); an unusable one gives a black canvas.
    measurement : VisionMeasurement
    camera : CameraModel
    mount, corridor : optional
        When given with a lateral estimate, the four corner lines the estimate implies are drawn
        (thin), over the matched segments (thick).

    Returns
    -------
    ndarray, shape (height_px, width_px, 3), uint8
        BGR picture, ready for ``cv2.imwrite``.
    """
    canvas = _to_bgr(image, (camera.width_px, camera.height_px))
    scale = max(camera.width_px / 640.0, 0.5)
    thin = 1
    if (measurement.lateral_m is not None and mount is not None and corridor is not None
            and not math.isnan(measurement.yaw_rad)):
        for name in CORNERS:
            points = corner_polyline_px(camera, mount, corridor, name, measurement.yaw_rad,
                                        measurement.pitch_rad, measurement.lateral_m)
            if len(points) > 1 and np.all(np.isfinite(points)):
                cv2.polylines(canvas, [np.round(points).astype(np.int32)], False,
                              CLASS_COLOURS[CORNER_CODES[name]], thin, cv2.LINE_AA)
    for (x1, y1, x2, y2), code in zip(measurement.lines_px, measurement.line_classes):
        colour = CLASS_COLOURS.get(int(code), CLASS_COLOURS[OTHER])
        width = 3 if int(code) in CORNER_CODES.values() else 2 if int(code) == BASEBOARD else 1
        cv2.line(canvas, (round(x1), round(y1)), (round(x2), round(y2)), colour, width, cv2.LINE_AA)
    if measurement.vp_px is not None:
        u, v = _distorted(camera, np.asarray(measurement.vp_px, dtype=float)[None])[0]
        if np.isfinite(u) and np.isfinite(v) and abs(u) < 1e5 and abs(v) < 1e5:
            centre = (round(u), round(v))
            cv2.circle(canvas, centre, round(6 * scale), (0, 255, 255), 1, cv2.LINE_AA)
            cv2.drawMarker(canvas, centre, (0, 255, 255), cv2.MARKER_CROSS, round(16 * scale), 1)
    font_scale = 0.45 * scale
    row_px = round(18 * scale)
    text_lines = _estimate_text(measurement)
    if measurement.error is not None:
        text_lines.append(measurement.error)
    for row, text in enumerate(text_lines):
        colour = _FAILURE_COLOUR if (measurement.error is not None and text == measurement.error) else _ESTIMATE_COLOUR
        origin = (4, row_px * (row + 1))
        # a dark box behind the text (an outline drawn thicker would be wider than the text)
        (width_px, height_px), baseline = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, font_scale, 1)
        cv2.rectangle(canvas, (origin[0] - 2, origin[1] - height_px - 2),
                      (origin[0] + width_px + 2, origin[1] + baseline), (0, 0, 0), cv2.FILLED)
        cv2.putText(canvas, text, origin, cv2.FONT_HERSHEY_SIMPLEX, font_scale, colour, 1, cv2.LINE_AA)
    return canvas
