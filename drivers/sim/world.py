"""The simulated corridor: everything static that the simulated camera sees.

All geometry is in the corridor frame of :mod:`vision.geometry`: x along the corridor, y to the
left, z up, origin on the centreline at floor level, walls at y = +-W/2, floor z = 0, ceiling z = H.
The corridor runs from ``x_min_m`` to ``x_min_m + length_m`` and is closed by an end wall at each end.

Brightness is described by albedos (0 = black, 1 = white) lit by a simple illumination model
(:class:`Lighting`); ceiling light fittings are emissive. The renderer (:mod:`drivers.sim.render`)
turns a world into images; :meth:`CorridorWorld.generate` builds a seeded, detailed world with the
features a vision pipeline has to cope with: doors (flush or recessed, with frames whose tops run to
the vanishing point), closed doors in the end walls, baseboards just inside the floor corners, floor
tile seams, ceiling panels and light fittings, posters and notice boards, surface texture and
lighting that falls off with distance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from robotd.vision.geometry import Corridor

LEFT_WALL = 1
RIGHT_WALL = -1
START_WALL = -1      # the end wall at x_min_m
END_WALL = 1         # the end wall at x_max_m


@dataclass(frozen=True)
class Door:
    """A door in a side wall.

    Attributes
    ----------
    side : int
        ``LEFT_WALL`` (+1, wall at y = +W/2) or ``RIGHT_WALL`` (-1, wall at y = -W/2).
    x_min_m, x_max_m : float
        Extent of the opening along the corridor.
    height_m : float
        Top of the opening above the floor.
    recess_m : float
        How far the leaf sits behind the wall plane; 0 paints a flush door on the wall, > 0 cuts
        an opening whose jambs, head and floor are visible.
    frame_width_m : float
        Width of the frame (architrave) drawn around the opening on the wall; 0 for none.
    leaf_albedo, frame_albedo : float
        Brightness of the door leaf and of the frame (and of the recess's jambs and head).
    handle_albedo : float
        Brightness of the handle, a small plate beside the leaf's edge at handle height.
    """

    side: int
    x_min_m: float
    x_max_m: float
    height_m: float
    recess_m: float = 0.0
    frame_width_m: float = 0.06
    leaf_albedo: float = 0.45
    frame_albedo: float = 0.3
    handle_albedo: float = 0.15


@dataclass(frozen=True)
class EndDoor:
    """A flush door painted on an end wall (a closed door at the corridor's end).

    Attributes
    ----------
    end : int
        ``START_WALL`` (-1, the end wall at ``x_min_m``) or ``END_WALL`` (+1, at ``x_max_m``).
    y_min_m, y_max_m : float
        Extent of the leaf across the corridor.
    height_m : float
        Top of the leaf above the floor.
    frame_width_m : float
        Width of the frame around the leaf; 0 for none.
    leaf_albedo, frame_albedo : float
        Brightness of the leaf and of the frame.
    """

    end: int
    y_min_m: float
    y_max_m: float
    height_m: float
    frame_width_m: float = 0.06
    leaf_albedo: float = 0.45
    frame_albedo: float = 0.3


@dataclass(frozen=True)
class Poster:
    """A poster or notice board on a side wall: a border of ``border_m`` around an inner panel."""

    side: int
    x_min_m: float
    x_max_m: float
    z_min_m: float
    z_max_m: float
    albedo: float = 0.8
    border_m: float = 0.0
    border_albedo: float = 0.2


@dataclass(frozen=True)
class CeilingLight:
    """An emissive rectangle on the ceiling; ``radiance`` 1.0 is as bright as a white, fully lit surface."""

    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float
    radiance: float = 1.3


@dataclass(frozen=True)
class Surfaces:
    """Materials of the corridor's planes.

    Attributes
    ----------
    wall_albedo, floor_albedo, ceiling_albedo, end_wall_albedo : float
        Base brightness of each plane.
    baseboard_height_m, baseboard_albedo : float
        A band along the foot of every wall (0 height for none). Its top edge is a line running to
        the vanishing point just inside the floor corner.
    tile_length_m, tile_width_m : float
        Floor tile size along x and y; 0 for no seams in that direction. Longitudinal seams (constant
        y) run to the vanishing point, transverse ones across the image.
    tile_offset_x_m, tile_offset_y_m : float
        Position of one seam in each direction, so seams need not line up with the centreline.
    seam_width_m, seam_albedo : float
        Floor seam width and brightness.
    ceiling_panel_m, ceiling_seam_albedo : float
        Square ceiling panels of this size with seams of ``seam_width_m``; 0 for a plain ceiling.
    texture_amplitude, texture_scale_m : float
        Relative albedo variation of a smooth value-noise texture on every plane, and its feature size.
    """

    wall_albedo: float = 0.7
    floor_albedo: float = 0.3
    ceiling_albedo: float = 0.85
    end_wall_albedo: float = 0.55
    baseboard_height_m: float = 0.0
    baseboard_albedo: float = 0.2
    tile_length_m: float = 0.0
    tile_width_m: float = 0.0
    tile_offset_x_m: float = 0.0
    tile_offset_y_m: float = 0.0
    seam_width_m: float = 0.006
    seam_albedo: float = 0.15
    ceiling_panel_m: float = 0.0
    ceiling_seam_albedo: float = 0.6
    texture_amplitude: float = 0.0
    texture_scale_m: float = 0.25


@dataclass(frozen=True)
class Lighting:
    """Illumination: irradiance = plane gain x (ambient + (1 - ambient) x light pools) x distance falloff.

    Attributes
    ----------
    ambient : float
        Share of the light that does not depend on the fittings (1 = uniform light).
    light_reach_m : float
        How far along x a fitting's pool of light reaches beyond its ends.
    floor_gain, wall_gain, ceiling_gain : float
        Relative irradiance of each plane orientation (the floor faces the lights, the ceiling does not).
    recess_gain : float
        Extra shading inside door recesses.
    falloff_depth, falloff_distance_m : float
        Far from the camera the brightness drops by ``falloff_depth`` (a fraction); half of that drop
        is reached at ``falloff_distance_m``.
    """

    ambient: float = 1.0
    light_reach_m: float = 1.5
    floor_gain: float = 1.0
    wall_gain: float = 1.0
    ceiling_gain: float = 1.0
    recess_gain: float = 0.75
    falloff_depth: float = 0.0
    falloff_distance_m: float = 15.0


@dataclass(frozen=True)
class CorridorWorld:
    """A straight corridor with its details, static over a simulation.

    Constructed directly it is a plain corridor (uniform floor, walls, ceiling and end walls), which
    is what geometry tests want; :meth:`generate` adds seeded detail.

    Attributes
    ----------
    corridor : Corridor
        Cross-section (width and height), metres.
    length_m : float
        Distance between the two end walls.
    x_min_m : float
        x of the end wall behind the usual start (the other is at ``x_min_m + length_m``).
    doors, posters, lights : tuple
        Details, see :class:`Door`, :class:`Poster`, :class:`CeilingLight`.
    end_doors : tuple of EndDoor
        Doors on the end walls, at most one each.
    surfaces : Surfaces
    lighting : Lighting
    seed : int
        The seed it was generated from (-1 when built by hand); also salts the texture.
    """

    corridor: Corridor
    length_m: float
    x_min_m: float = -5.0
    doors: tuple[Door, ...] = ()
    posters: tuple[Poster, ...] = ()
    lights: tuple[CeilingLight, ...] = ()
    end_doors: tuple[EndDoor, ...] = ()
    surfaces: Surfaces = field(default_factory=Surfaces)
    lighting: Lighting = field(default_factory=Lighting)
    seed: int = -1

    def __post_init__(self) -> None:
        width, height = self.corridor.width_m, self.corridor.height_m
        if not (math.isfinite(width) and width > 0 and math.isfinite(height) and height > 0):
            raise ValueError(f"corridor width_m and height_m must be positive, got {width!r} x {height!r}")
        if not (math.isfinite(self.length_m) and self.length_m > 0):
            raise ValueError(f"corridor length_m must be positive, got {self.length_m!r}")
        items: tuple[Door | Poster, ...] = (*self.doors, *self.posters)
        for item in items:
            if item.side not in (LEFT_WALL, RIGHT_WALL):
                raise ValueError(f"{item!r}: side must be LEFT_WALL (+1) or RIGHT_WALL (-1)")
        ends = [door.end for door in self.end_doors]
        for door in self.end_doors:
            if door.end not in (START_WALL, END_WALL) or ends.count(door.end) > 1:
                raise ValueError(f"{door!r}: end must be START_WALL (-1) or END_WALL (+1), one door each")
            if not (-width / 2 < door.y_min_m - door.frame_width_m and door.y_max_m + door.frame_width_m < width / 2
                    and door.y_min_m < door.y_max_m and 0 < door.height_m < height - door.frame_width_m):
                raise ValueError(f"{door!r}: the door and its frame must lie inside the end wall "
                                 f"(|y| < {width / 2:g} m, z < {height:g} m)")
        for group in (self.surfaces, self.lighting):
            for entry in fields(group):
                value = getattr(group, entry.name)
                if not (math.isfinite(value) and value >= 0):
                    raise ValueError(f"{type(group).__name__}.{entry.name} must be finite and >= 0, "
                                     f"got {value!r}")
        for name in ("light_reach_m", "falloff_distance_m"):
            if getattr(self.lighting, name) <= 0:
                raise ValueError(f"Lighting.{name} must be positive, got {getattr(self.lighting, name)!r}")
        if self.surfaces.texture_amplitude > 0 and self.surfaces.texture_scale_m <= 0:
            raise ValueError("Surfaces.texture_scale_m must be positive when texture_amplitude is not 0")

    @property
    def x_max_m(self) -> float:
        """x of the far end wall."""
        return self.x_min_m + self.length_m

    def contains(self, point_m: np.ndarray) -> bool:
        """True when a corridor-frame point (3,) lies strictly inside the corridor's box."""
        x, y, z = (float(c) for c in point_m)
        return (self.x_min_m < x < self.x_max_m and abs(y) < self.corridor.width_m / 2.0
                and 0.0 < z < self.corridor.height_m)

    @classmethod
    def generate(cls, corridor: Corridor, length_m: float = 60.0, seed: int = 0,
                 x_min_m: float = -5.0) -> CorridorWorld:
        """A detailed corridor, the same for the same arguments.

        Parameters
        ----------
        corridor : Corridor
            Cross-section, metres.
        length_m : float
            Distance between the end walls, metres.
        seed : int
            Seeds every random choice (materials, door and poster positions, lights).
        x_min_m : float
            x of the near end wall; the default leaves 5 m of corridor behind x = 0.
        """
        rng = np.random.default_rng(seed)
        surfaces = _random_surfaces(rng)
        x_max_m = x_min_m + length_m
        doors: list[Door] = []
        posters: list[Poster] = []
        for side in (LEFT_WALL, RIGHT_WALL):
            side_doors = _random_doors(rng, side, corridor, x_min_m, x_max_m, surfaces)
            doors.extend(side_doors)
            posters.extend(_random_posters(rng, side, corridor, x_min_m, x_max_m, side_doors))
        lights = _random_lights(rng, corridor, x_min_m, x_max_m)
        end_doors = _random_end_doors(np.random.default_rng([seed, _END_DOOR_STREAM]), corridor, surfaces)
        lighting = Lighting(ambient=float(rng.uniform(0.45, 0.7)),
                            light_reach_m=float(rng.uniform(1.2, 2.0)),
                            floor_gain=1.0,
                            wall_gain=float(rng.uniform(0.8, 0.95)),
                            ceiling_gain=float(rng.uniform(0.6, 0.75)),
                            falloff_depth=float(rng.uniform(0.25, 0.5)),
                            falloff_distance_m=float(rng.uniform(10.0, 25.0)))
        return cls(corridor=corridor, length_m=length_m, x_min_m=x_min_m, doors=tuple(doors),
                   posters=tuple(posters), lights=tuple(lights), end_doors=end_doors, surfaces=surfaces,
                   lighting=lighting, seed=seed)


# Contrast the vision pipeline needs at the four corners: walls differ from floor and ceiling by at
# least this much albedo, as in real corridors (dark floors, pale walls, white ceilings).
_MIN_CORNER_CONTRAST = 0.15
# Below this opening height a generated corridor gets no doors.
_MIN_DOOR_HEIGHT_M = 1.5
# The end walls' doors draw from their own random stream, so that adding them left every other
# detail of a seed's world as it was.
_END_DOOR_STREAM = 0xE9D


def _random_surfaces(rng: np.random.Generator) -> Surfaces:
    wall = float(rng.uniform(0.55, 0.8))
    floor = float(rng.uniform(0.15, wall - 0.25))
    ceiling = float(min(0.95, wall + rng.uniform(_MIN_CORNER_CONTRAST, 0.3)))
    # baseboards are either dark (wood, rubber) or a pale painted strip, never the wall's own shade
    dark_baseboard = rng.random() < 0.7
    baseboard = float(rng.uniform(0.05, floor * 0.8) if dark_baseboard
                      else rng.uniform(min(0.95, wall + 0.1), 0.95))
    tiled = rng.random() < 0.8
    tile_width = float(rng.choice([0.3, 0.4, 0.5, 0.6])) if tiled else 0.0
    tile_length = tile_width * float(rng.choice([1.0, 1.0, 2.0])) if tiled else 0.0
    return Surfaces(
        wall_albedo=wall,
        floor_albedo=floor,
        ceiling_albedo=ceiling,
        end_wall_albedo=float(rng.uniform(0.35, 0.75)),
        baseboard_height_m=float(rng.uniform(0.08, 0.12)),
        baseboard_albedo=baseboard,
        tile_length_m=tile_length,
        tile_width_m=tile_width,
        tile_offset_x_m=float(rng.uniform(0.0, 1.0)),
        tile_offset_y_m=float(rng.uniform(0.0, 1.0)),
        seam_width_m=float(rng.uniform(0.003, 0.008)),
        seam_albedo=float(floor * rng.uniform(0.4, 0.7)),
        ceiling_panel_m=0.6 if rng.random() < 0.5 else 0.0,
        ceiling_seam_albedo=float(ceiling * rng.uniform(0.75, 0.9)),
        texture_amplitude=float(rng.uniform(0.02, 0.06)),
        texture_scale_m=float(rng.uniform(0.1, 0.4)),
    )


def _distinct_albedo(rng: np.random.Generator, avoid: float, low: float, high: float,
                     min_difference: float = 0.12) -> float:
    """An albedo in [low, high] at least ``min_difference`` from ``avoid`` (so its edges show)."""
    for _ in range(32):
        value = float(rng.uniform(low, high))
        if abs(value - avoid) >= min_difference:
            return value
    return float(np.clip(avoid + min_difference if avoid < 0.5 else avoid - min_difference, 0.0, 1.0))


def _random_doors(rng: np.random.Generator, side: int, corridor: Corridor, x_min_m: float,
                  x_max_m: float, surfaces: Surfaces) -> list[Door]:
    doors: list[Door] = []
    x = x_min_m + float(rng.uniform(0.5, 4.0))
    top_m = min(2.1, corridor.height_m - 0.25)
    if top_m < _MIN_DOOR_HEIGHT_M:
        return doors                             # a duct, not a corridor with doors
    while True:
        width = float(rng.uniform(0.8, 1.0))
        frame = float(rng.uniform(0.04, 0.08))
        if x + width + frame + 0.5 > x_max_m:
            break
        frame_albedo = _distinct_albedo(rng, surfaces.wall_albedo, 0.1, 0.95)
        doors.append(Door(
            side=side,
            x_min_m=x + frame,
            x_max_m=x + frame + width,
            height_m=float(rng.uniform(top_m - 0.1, top_m)),
            recess_m=0.0 if rng.random() < 0.4 else float(rng.uniform(0.08, 0.25)),
            frame_width_m=frame,
            leaf_albedo=_distinct_albedo(rng, surfaces.wall_albedo, 0.2, 0.7),
            frame_albedo=frame_albedo,
            handle_albedo=_distinct_albedo(rng, surfaces.wall_albedo, 0.05, 0.9, 0.2),
        ))
        x += width + 2 * frame + float(rng.uniform(1.5, 8.0))
    return doors


def _random_end_doors(rng: np.random.Generator, corridor: Corridor, surfaces: Surfaces) -> tuple[EndDoor, ...]:
    """A closed door in each end wall of a wide and high enough corridor, one time in two each."""
    top_m = min(2.1, corridor.height_m - 0.25)
    doors = []
    for end in (START_WALL, END_WALL):
        width = float(rng.uniform(0.8, 1.0))
        frame = float(rng.uniform(0.04, 0.08))
        room_m = corridor.width_m / 2 - width / 2 - frame - 0.1      # 10 cm of wall beside the frame
        if rng.random() < 0.5 or room_m < 0 or top_m < _MIN_DOOR_HEIGHT_M:
            continue
        centre = float(rng.uniform(-room_m, room_m))
        doors.append(EndDoor(end=end, y_min_m=centre - width / 2, y_max_m=centre + width / 2,
                             height_m=float(rng.uniform(top_m - 0.1, top_m)), frame_width_m=frame,
                             leaf_albedo=_distinct_albedo(rng, surfaces.end_wall_albedo, 0.2, 0.7),
                             frame_albedo=_distinct_albedo(rng, surfaces.end_wall_albedo, 0.1, 0.95)))
    return tuple(doors)


def _random_posters(rng: np.random.Generator, side: int, corridor: Corridor, x_min_m: float,
                    x_max_m: float, doors: list[Door]) -> list[Poster]:
    """Posters in the free stretches of wall between doors, clear of their frames and the ceiling."""
    clear_m = 0.3
    edges = [x_min_m] + [e for d in doors for e in (d.x_min_m - d.frame_width_m,
                                                    d.x_max_m + d.frame_width_m)] + [x_max_m]
    posters = []
    for start, end in zip(edges[0::2], edges[1::2]):
        width = float(rng.uniform(0.4, 1.2))
        if end - start < width + 2 * clear_m or rng.random() < 0.4:
            continue
        x0 = float(rng.uniform(start + clear_m, end - clear_m - width))
        z0 = float(rng.uniform(0.9, 1.4))
        z1 = min(z0 + float(rng.uniform(0.4, 0.9)), corridor.height_m - clear_m)
        notice_board = rng.random() < 0.4
        if z1 - z0 < 0.2:
            continue
        posters.append(Poster(side=side, x_min_m=x0, x_max_m=x0 + width, z_min_m=z0, z_max_m=z1,
                              albedo=float(rng.uniform(0.3, 0.95)),
                              border_m=float(rng.uniform(0.02, 0.05)) if notice_board else 0.0,
                              border_albedo=float(rng.uniform(0.1, 0.5))))
    return posters


def _random_lights(rng: np.random.Generator, corridor: Corridor, x_min_m: float,
                   x_max_m: float) -> list[CeilingLight]:
    length = float(rng.choice([0.6, 1.2, 1.5]))
    width = float(min(rng.uniform(0.15, 0.35), corridor.width_m / 4))
    spacing = float(rng.uniform(2.4, 4.0))
    two_rows = corridor.width_m > 2.2 and rng.random() < 0.3
    rows = (-corridor.width_m / 4, corridor.width_m / 4) if two_rows else (0.0,)
    radiance = float(rng.uniform(1.1, 1.6))
    lights = []
    x = x_min_m + float(rng.uniform(0.5, spacing))
    while x + length < x_max_m - 0.3:
        for y in rows:
            lights.append(CeilingLight(x_min_m=x, x_max_m=x + length, y_min_m=y - width / 2,
                                       y_max_m=y + width / 2, radiance=radiance))
        x += spacing
    return lights
