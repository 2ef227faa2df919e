"""How the vision pipeline copes with an end wall in view: rendered frames facing it, measured.

A corridor 2 m wide and 2.6 m high with its end wall at x = 10 m (:meth:`CorridorWorld.generate`,
seeded), a 640x480 pinhole camera 0.30 m up, pitched 3 deg down, the robot at several distances
from the wall, offsets and headings. Each frame goes through :class:`~vision.pipeline.VisionPipeline`
and is scored against the pose it was rendered at. The tests check the 3-6 m case; ``python -m
robotd.drivers.sim.end_wall_trial`` prints the counts for nearer and farther walls, with and
without the end walls' doors.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from dataclasses import dataclass

from robotd.vision.geometry import CameraMount, Corridor

END_WALL_X_M = 10.0
CORRIDOR = Corridor(width_m=2.0, height_m=2.6)
MOUNT = CameraMount(height_m=0.30, pitch_rad=math.radians(3.0))
POSES = ((0.0, 0.0), (0.3, 5.0), (-0.4, -8.0), (0.5, -15.0), (-0.2, 20.0))
"""(y_m, yaw_deg) of the robot at each distance from the wall, facing it (+x)."""
WRONG_YAW_DEG = 1.0
WRONG_LATERAL_M = 0.05
"""A fix further than this from the truth is wrong (well beyond the pipeline's accuracy)."""


@dataclass(frozen=True)
class Fix:
    """One frame facing the end wall from ``distance_m`` away, at (y_m, yaw_deg), and what vision made of it."""

    distance_m: float
    y_m: float
    yaw_deg: float
    ok: bool
    yaw_error_deg: float        # nan without a fix
    lateral_error_m: float
    error: str                  # why there is no fix ("" with one)

    @property
    def wrong(self) -> bool:
        """A fix beyond :data:`WRONG_YAW_DEG` / :data:`WRONG_LATERAL_M` from the truth."""
        return self.ok and (abs(self.yaw_error_deg) > WRONG_YAW_DEG or abs(self.lateral_error_m) > WRONG_LATERAL_M)


def facing_end_wall(seed: int, distances_m: tuple[float, ...], poses: tuple[tuple[float, float], ...] = POSES,
                    end_doors: bool = True) -> list[Fix]:
    """Measure a frame at every distance from the end wall and pose (``end_doors=False`` leaves the
    end walls' doors out of the seed's world)."""
    from robotd.vision.pipeline import VisionPipeline

    from .render import CorridorRenderer
    from .simulator import default_camera_model
    from .world import CorridorWorld

    camera = default_camera_model(640, 480)
    world = CorridorWorld.generate(CORRIDOR, length_m=END_WALL_X_M + 1.0, seed=seed, x_min_m=-1.0)
    if not end_doors:
        world = dataclasses.replace(world, end_doors=())
    renderer = CorridorRenderer(world, camera)
    pipeline = VisionPipeline(camera, MOUNT, CORRIDOR, expected_pitch_rad=MOUNT.pitch_rad)
    fixes = []
    for distance_m in distances_m:
        for y_m, yaw_deg in poses:
            m = pipeline.measure(renderer.render(END_WALL_X_M - distance_m, y_m, math.radians(yaw_deg), MOUNT))
            if m.ok and m.lateral_m is not None:       # an ok measurement always has its offset
                fixes.append(Fix(distance_m, y_m, yaw_deg, True, math.degrees(m.yaw_rad) - yaw_deg,
                                 m.lateral_m - y_m, ""))
            else:
                fixes.append(Fix(distance_m, y_m, yaw_deg, False, math.nan, math.nan, str(m.error)))
    return fixes


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Vision facing an end wall: fixes and wrong fixes by distance.")
    parser.add_argument("--seeds", type=int, default=8, help="worlds 0..N-1 (default %(default)s)")
    args = parser.parse_args(argv)
    bands = {"0.5-2.5 m": (0.5, 1.0, 1.5, 2.0, 2.5), "3-6 m": (3.0, 4.0, 5.0, 6.0)}
    print(f"{args.seeds} worlds x {len(POSES)} poses per distance; wrong: > {WRONG_YAW_DEG:g} deg or "
          f"> {WRONG_LATERAL_M * 100:g} cm off")
    print("end doors  distance    frames  fixes  wrong  worst lateral error")
    for end_doors in (True, False):
        for band, distances_m in bands.items():
            fixes = [fix for seed in range(args.seeds) for fix in facing_end_wall(seed, distances_m,
                                                                                   end_doors=end_doors)]
            got = [fix for fix in fixes if fix.ok]
            worst_m = max((abs(fix.lateral_error_m) for fix in got), default=math.nan)
            print(f"{'yes' if end_doors else 'no':9}  {band:10}  {len(fixes):6}  {len(got):5}  "
                  f"{sum(fix.wrong for fix in got):5}  {worst_m:.3f} m")


if __name__ == "__main__":
    main()
