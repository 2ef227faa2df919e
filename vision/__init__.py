"""Corridor vision from one grey image: lines, vanishing point, yaw and lateral position."""
