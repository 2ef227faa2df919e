"""Frames, signs and the camera mount: the conventions every part of robotd shares.

Corridor frame: x along the corridor, y to the left, z up; origin on the centreline at floor level.
Walls at y = +W/2 (left) and y = -W/2 (right), floor z = 0, ceiling z = H.
Robot pose (x, y, yaw): wheel-axle midpoint on the floor, yaw counter-clockwise from +x.
Camera: at (forward, left, height) in the robot frame, pitched down by ``pitch`` (positive looks
down), no roll. Optical frame: x right, y down, z forward.

With yaw psi and pitch phi the corridor direction seen by the camera is
d = (sin psi, -cos psi sin phi, cos psi cos phi), so its vanishing point is
u = cx + fx tan(psi) / cos(phi), v = cy - fy tan(phi).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .camera_model import CameraModel


@dataclass(frozen=True)
class CameraMount:
    """Where the camera sits on the robot.

    Attributes
    ----------
    height_m : float
        Optical centre above the floor.
    pitch_rad : float
        Downward tilt; positive looks down.
    forward_m, left_m : float
        Optical centre ahead of / left of the wheel-axle midpoint.
    """

    height_m: float
    pitch_rad: float = 0.0
    forward_m: float = 0.0
    left_m: float = 0.0


@dataclass(frozen=True)
class Corridor:
    """A straight corridor of known cross-section, metres."""

    width_m: float
    height_m: float

    def corner(self, name: str) -> tuple[float, float]:
        """(y, z) of a floor/ceiling corner line in the corridor frame."""
        side, level = CORNERS[name]
        return side * self.width_m / 2.0, level * self.height_m


# name -> (side: +1 left wall / -1 right wall, level: 0 floor / 1 ceiling)
CORNERS: dict[str, tuple[int, int]] = {
    "floor_left": (1, 0),
    "floor_right": (-1, 0),
    "ceiling_left": (1, 1),
    "ceiling_right": (-1, 1),
}


def rotation_corridor_from_camera(yaw_rad: float, pitch_rad: float) -> np.ndarray:
    """Rotation taking optical-frame vectors to the corridor frame, shape (3, 3).

    Columns are the camera's right, down and forward axes expressed in the corridor frame.
    """
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    # the yaw rotation about z times the level camera's axes [[0, -sp, cp], [-1, 0, 0], [0, -cp, -sp]]
    # (right = -y_robot; forward tilted down by pitch; down completes the right-handed frame),
    # multiplied out: the same numbers as the matrix product, without its two arrays and matmul
    return np.array([[sy, -cy * sp, cy * cp],
                     [-cy, -sy * sp, sy * cp],
                     [0.0, -cp, -sp]])


def camera_position(x_m: float, y_m: float, yaw_rad: float, mount: CameraMount) -> np.ndarray:
    """Optical centre in the corridor frame for a robot pose, shape (3,), metres."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([x_m + mount.forward_m * c - mount.left_m * s,
                     y_m + mount.forward_m * s + mount.left_m * c,
                     mount.height_m])


def vanishing_point(camera: CameraModel, yaw_rad: float, pitch_rad: float) -> np.ndarray:
    """Undistorted pixel (u, v) of the corridor's +x direction, shape (2,).

    Valid for |yaw| < 90 deg; a camera facing back down the corridor sees the same point for -x.
    """
    return np.array([camera.cx + camera.fx * math.tan(yaw_rad) / math.cos(pitch_rad),
                     camera.cy - camera.fy * math.tan(pitch_rad)])


def yaw_pitch_from_vanishing_point(camera: CameraModel, u_px: float, v_px: float) -> tuple[float, float]:
    """Invert :func:`vanishing_point`: (yaw_rad, pitch_rad) of the camera relative to the corridor."""
    pitch = -math.atan((v_px - camera.cy) / camera.fy)
    yaw = math.atan((u_px - camera.cx) * math.cos(pitch) / camera.fx)
    return yaw, pitch
