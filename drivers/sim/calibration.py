"""ROS ``camera_info`` mappings of simulated cameras, by field of view.

The evaluations and tests render corridors through cameras described by their horizontal field of
view; :func:`camera_info` gives the calibration such a camera would have, as the mapping
:meth:`robotd.vision.camera_model.CameraModel.from_dict` reads.
"""

from __future__ import annotations

import math


def camera_info(width_px: int, height_px: int, hfov_deg: float, distortion: tuple[float, ...]) -> dict:
    """A ROS camera_info mapping (plumb_bob) for a camera with the given horizontal field of view.

    Parameters
    ----------
    width_px, height_px : int
        Image size.
    hfov_deg : float
        Horizontal field of view, degrees; fy is 0.3 % larger than fx and the principal point a
        fraction of a pixel off the centre, as in real calibrations.
    distortion : tuple of 5 floats
        plumb_bob coefficients k1, k2, p1, p2, k3.
    """
    focal = (width_px / 2) / math.tan(math.radians(hfov_deg) / 2)
    cx, cy = (width_px - 1) / 2 + 0.3, (height_px - 1) / 2 - 0.4   # real centres are never exact
    return {"image_width": width_px, "image_height": height_px, "distortion_model": "plumb_bob",
            "camera_matrix": {"rows": 3, "cols": 3, "data": [focal, 0.0, cx, 0.0, focal * 1.003, cy, 0.0, 0.0, 1.0]},
            "distortion_coefficients": {"rows": 1, "cols": 5, "data": list(distortion)}}
