"""Frame sources: V4L2 cameras, image files, and the simulator's camera."""
