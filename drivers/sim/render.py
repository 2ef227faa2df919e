"""Render the simulated corridor as a camera sees it, and degrade images like a real sensor.

:class:`CorridorRenderer` casts one ray per (sub-)pixel through the camera model, lens distortion
included: a pixel's ray is ``camera.normalized_rays(pixel)``, the same undistortion the vision
pipeline applies to line end points, so a distorted ``camera_info`` gives a distorted image exactly
as the pipeline models it, whichever of ROS's models it uses (plumb_bob, rational_polynomial,
equidistant) and with the skew of its K. The rays are computed once per renderer; each frame only rotates them
to the camera pose and runs the compiled ray caster of :mod:`drivers.sim.render_kernel`.

:func:`degrade` adds what a real camera adds: optical blur, motion blur, sensor noise and JPEG
compression (exposure is the ``exposure_gain`` of :meth:`CorridorRenderer.render`).
"""

from __future__ import annotations

import functools
import math
from statistics import NormalDist

import cv2
import numpy as np

from robotd.vision.camera_model import CameraModel
from robotd.vision.geometry import CameraMount, camera_position, rotation_corridor_from_camera

from . import render_kernel as rk
from .world import LEFT_WALL, START_WALL, CorridorWorld

# Size of the cells that index wall rectangles and lights along the corridor, and how far beyond
# its own extent each item is listed: a pixel whose footprint reaches an item from a neighbouring
# cell still sees it unless the footprint is wider than this (only far down the corridor).
_CELL_M = 1.0
_CELL_MARGIN_M = 0.5
# Sampling step of the light-pool profile along x; the profile is smooth over ~1 m, so linear
# interpolation at 2 cm is exact to a fraction of a grey level.
_POOL_STEP_M = 0.02
# The texture lattice repeats every _TEXTURE_TEXELS texels (~16 m at 0.25 m: not noticeable);
# _TEXTURE_STREAM keeps its random stream apart from the one that generated the world.
_TEXTURE_TEXELS = 64
_TEXTURE_STREAM = 0x7E57
# z below the floor, for rectangles that stand on the floor: their lower edge is the floor corner,
# which the ray caster anti-aliases between the two planes already.
_BELOW_FLOOR_M = -1.0e6
# Handle plate of a flush door: size and position relative to the leaf's edge at larger x.
_HANDLE_WIDTH_M = 0.04
_HANDLE_HEIGHT_M = 0.18
_HANDLE_INSET_M = 0.06
_HANDLE_BOTTOM_M = 0.92


class CorridorRenderer:
    """Grey images of a :class:`CorridorWorld` through one camera.

    Parameters
    ----------
    world : CorridorWorld
    camera : CameraModel
        Image size, intrinsics and lens distortion of the rendered images.
    supersample : int
        k >= 1: k x k rays per pixel, averaged. Edges are anti-aliased analytically at every k;
        k = 2 makes them accurate to a few hundredths of a pixel also where several edges meet.

    Notes
    -----
    Rendering is deterministic (same world, camera and pose give byte-identical images) and
    single-threaded; the kernel releases the GIL, so a simulator can render in a worker thread.
    """

    def __init__(self, world: CorridorWorld, camera: CameraModel, supersample: int = 1):
        if isinstance(supersample, bool) or not isinstance(supersample, int) or supersample < 1:
            raise ValueError(f"supersample must be an integer >= 1, got {supersample!r}")
        self.world = world
        self.camera = camera
        self.supersample = supersample
        self._rays_x, self._rays_y = _subpixel_rays(camera, supersample)
        # a tuple, not an array: compiled helpers take it by value, without reference counting
        self._scene = tuple(float(value) for value in _scene_vector(world))
        self._walls, self._wall_start, self._wall_items = _wall_table(world)
        self._lights, self._light_start, self._light_items = _light_table(world)
        self._pool = _pool_table(world)
        self._texture = _texture_table(world)

    @property
    def shape(self) -> tuple[int, int]:
        """(height_px, width_px) of the rendered images."""
        return self.camera.height_px, self.camera.width_px

    def render(self, x_m: float, y_m: float, yaw_rad: float, mount: CameraMount,
               exposure_gain: float = 1.0) -> np.ndarray:
        """The image the camera takes with the robot at (x_m, y_m, yaw_rad).

        Parameters
        ----------
        x_m, y_m, yaw_rad : float
            Robot pose in the corridor frame (wheel-axle midpoint; yaw counter-clockwise from +x).
        mount : CameraMount
            Camera height, pitch and offset on the robot.
        exposure_gain : float
            Multiplies every radiance before quantisation (1.0: a white, fully lit wall is 255).

        Returns
        -------
        ndarray, (height_px, width_px) uint8

        Raises
        ------
        ValueError
            If a value is not finite or the camera would be outside the corridor.
        """
        values = {"x_m": x_m, "y_m": y_m, "yaw_rad": yaw_rad, "mount.height_m": mount.height_m,
                  "mount.pitch_rad": mount.pitch_rad, "mount.forward_m": mount.forward_m,
                  "mount.left_m": mount.left_m, "exposure_gain": exposure_gain}
        for name, value in values.items():
            if not math.isfinite(value):
                raise ValueError(f"render: {name} must be finite, got {value!r}")
        if exposure_gain < 0:
            raise ValueError(f"render: exposure_gain must be >= 0, got {exposure_gain!r}")
        centre = camera_position(x_m, y_m, yaw_rad, mount)
        if not self.world.contains(centre):
            raise ValueError(
                f"render: camera at x={centre[0]:.3f} y={centre[1]:.3f} z={centre[2]:.3f} m is outside "
                f"the corridor (x {self.world.x_min_m:g}..{self.world.x_max_m:g}, "
                f"|y| < {self.world.corridor.width_m / 2:g}, z 0..{self.world.corridor.height_m:g} m)")
        rotation = np.ascontiguousarray(rotation_corridor_from_camera(yaw_rad, mount.pitch_rad))
        out = np.empty(self.shape, dtype=np.uint8)
        rk.render_into(out, self._rays_x, self._rays_y, self.supersample, rotation, centre,
                       255.0 * exposure_gain, self._scene, self._walls, self._wall_start,
                       self._wall_items, self._lights, self._light_start, self._light_items,
                       self._pool, self._texture)
        return out


def _subpixel_rays(camera: CameraModel, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Normalised rays (x/z, y/z) of every sub-pixel centre plus a one-sample border.

    Sub-pixel i of a row sits at u = (i + 0.5) / k - 0.5, so k = 1 gives the pixel centres.
    """
    u = (np.arange(-1, camera.width_px * k + 1) + 0.5) / k - 0.5
    v = (np.arange(-1, camera.height_px * k + 1) + 0.5) / k - 0.5
    grid_u, grid_v = np.meshgrid(u, v)
    rays = camera.normalized_rays(np.column_stack([grid_u.ravel(), grid_v.ravel()]))
    if not np.all(np.isfinite(rays)):
        # only the one-sample border can get here (CameraModel checks the image itself)
        raise ValueError(f"render: the lens of {camera.name} has no ray for some pixels at the image border")
    shape = grid_u.shape
    return (np.ascontiguousarray(rays[:, 0].reshape(shape)),
            np.ascontiguousarray(rays[:, 1].reshape(shape)))


def _n_cells(world: CorridorWorld) -> int:
    return max(1, math.ceil(world.length_m / _CELL_M))


def _scene_vector(world: CorridorWorld) -> np.ndarray:
    s, light = world.surfaces, world.lighting
    sc = np.zeros(rk.SC_SIZE)
    sc[rk.SC_HALF_WIDTH] = world.corridor.width_m / 2.0
    sc[rk.SC_HEIGHT] = world.corridor.height_m
    sc[rk.SC_X_MIN] = world.x_min_m
    sc[rk.SC_X_MAX] = world.x_max_m
    sc[rk.SC_WALL_ALBEDO] = s.wall_albedo
    sc[rk.SC_FLOOR_ALBEDO] = s.floor_albedo
    sc[rk.SC_CEILING_ALBEDO] = s.ceiling_albedo
    sc[rk.SC_END_ALBEDO] = s.end_wall_albedo
    sc[rk.SC_BASEBOARD_HEIGHT] = s.baseboard_height_m
    sc[rk.SC_BASEBOARD_ALBEDO] = s.baseboard_albedo
    sc[rk.SC_TILE_LENGTH] = s.tile_length_m
    sc[rk.SC_TILE_WIDTH] = s.tile_width_m
    sc[rk.SC_TILE_OFFSET_X] = s.tile_offset_x_m
    sc[rk.SC_TILE_OFFSET_Y] = s.tile_offset_y_m
    sc[rk.SC_SEAM_HALF_WIDTH] = s.seam_width_m / 2.0
    sc[rk.SC_SEAM_ALBEDO] = s.seam_albedo
    sc[rk.SC_PANEL] = s.ceiling_panel_m
    sc[rk.SC_PANEL_SEAM_ALBEDO] = s.ceiling_seam_albedo
    sc[rk.SC_TEXTURE_AMPLITUDE] = s.texture_amplitude
    sc[rk.SC_TEXTURE_SCALE] = s.texture_scale_m
    sc[rk.SC_AMBIENT] = light.ambient
    sc[rk.SC_FLOOR_GAIN] = light.floor_gain
    sc[rk.SC_WALL_GAIN] = light.wall_gain
    sc[rk.SC_CEILING_GAIN] = light.ceiling_gain
    sc[rk.SC_RECESS_GAIN] = light.recess_gain
    sc[rk.SC_FALLOFF_DEPTH] = light.falloff_depth
    sc[rk.SC_FALLOFF_DISTANCE] = light.falloff_distance_m
    sc[rk.SC_CELL] = _CELL_M
    sc[rk.SC_N_CELLS] = _n_cells(world)
    sc[rk.SC_POOL_STEP] = _POOL_STEP_M
    for door in world.end_doors:
        base = rk.SC_START_DOOR if door.end == START_WALL else rk.SC_END_DOOR
        sc[base:base + rk.ED_SIZE] = (door.y_min_m, door.y_max_m, door.height_m, door.frame_width_m,
                                      door.leaf_albedo, door.frame_albedo)
    return sc


def _wall_rectangles(world: CorridorWorld) -> list[list[float]]:
    """Rows of the wall table in drawing order (later rows paint over earlier ones)."""
    rows = []
    for door in world.doors:
        if door.frame_width_m > 0:
            rows.append([door.side, door.x_min_m - door.frame_width_m,
                         door.x_max_m + door.frame_width_m, _BELOW_FLOOR_M,
                         door.height_m + door.frame_width_m, door.frame_albedo, 0.0, 0.0])
        rows.append([door.side, door.x_min_m, door.x_max_m, _BELOW_FLOOR_M, door.height_m,
                     door.leaf_albedo, door.recess_m, door.frame_albedo])
        if door.recess_m <= 0:
            handle_x1 = door.x_max_m - _HANDLE_INSET_M
            rows.append([door.side, handle_x1 - _HANDLE_WIDTH_M, handle_x1, _HANDLE_BOTTOM_M,
                         _HANDLE_BOTTOM_M + _HANDLE_HEIGHT_M, door.handle_albedo, 0.0, 0.0])
    for poster in world.posters:
        b = poster.border_m
        if b > 0:
            rows.append([poster.side, poster.x_min_m, poster.x_max_m, poster.z_min_m,
                         poster.z_max_m, poster.border_albedo, 0.0, 0.0])
        rows.append([poster.side, poster.x_min_m + b, poster.x_max_m - b, poster.z_min_m + b,
                     poster.z_max_m - b, poster.albedo, 0.0, 0.0])
    return rows


def _cell_index(extents: list[tuple[int, float, float]], world: CorridorWorld,
                n_keys: int) -> tuple[np.ndarray, np.ndarray]:
    """Compressed rows listing, per key, the items whose extent (key offset, x0, x1) overlaps it."""
    n_cells = _n_cells(world)
    members: list[list[int]] = [[] for _ in range(n_keys)]
    for item, (offset, x0, x1) in enumerate(extents):
        first = max(0, math.floor((x0 - _CELL_MARGIN_M - world.x_min_m) / _CELL_M))
        last = min(n_cells - 1, math.floor((x1 + _CELL_MARGIN_M - world.x_min_m) / _CELL_M))
        for cell in range(first, last + 1):
            members[offset + cell].append(item)
    start = np.zeros(n_keys + 1, dtype=np.int64)
    start[1:] = np.cumsum([len(m) for m in members])
    items = np.array([i for m in members for i in m], dtype=np.int64)
    return start, items


def _wall_table(world: CorridorWorld) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rows = _wall_rectangles(world)
    table = np.array(rows, dtype=np.float64).reshape(-1, rk.WR_SIZE)
    n_cells = _n_cells(world)
    extents = [(0 if row[rk.WR_SIDE] == LEFT_WALL else n_cells, row[rk.WR_X0], row[rk.WR_X1])
               for row in rows]
    start, items = _cell_index(extents, world, 2 * n_cells)
    return table, start, items


def _light_table(world: CorridorWorld) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    table = np.array([[lt.x_min_m, lt.x_max_m, lt.y_min_m, lt.y_max_m, lt.radiance]
                      for lt in world.lights], dtype=np.float64).reshape(-1, rk.LT_SIZE)
    extents = [(0, lt.x_min_m, lt.x_max_m) for lt in world.lights]
    start, items = _cell_index(extents, world, _n_cells(world))
    return table, start, items


def _pool_table(world: CorridorWorld) -> np.ndarray:
    """Light pools of all fittings along x, in [0, 1]: 1 under a fitting, falling smoothly
    (as (1 - r^2)^2 in r = distance beyond its end / reach) to 0 at ``light_reach_m`` beyond it."""
    x = world.x_min_m + _POOL_STEP_M * np.arange(math.ceil(world.length_m / _POOL_STEP_M) + 1)
    pool = np.zeros_like(x)
    reach = world.lighting.light_reach_m
    for light in world.lights:
        beyond = np.maximum(0.0, np.abs(x - 0.5 * (light.x_min_m + light.x_max_m))
                            - 0.5 * (light.x_max_m - light.x_min_m))
        r = np.minimum(beyond / reach, 1.0)
        pool += (1.0 - r * r) ** 2
    return np.minimum(pool, 1.0)


def _texture_table(world: CorridorWorld) -> np.ndarray:
    """Lattice of the value-noise texture, seeded by the world so that it belongs to the world."""
    rng = np.random.default_rng([_TEXTURE_STREAM, world.seed & 0xFFFFFFFF])
    return rng.uniform(-1.0, 1.0, size=(_TEXTURE_TEXELS, _TEXTURE_TEXELS))


@functools.cache
def _normal_quantiles() -> np.ndarray:
    """Mid-point quantiles of 65536 equal-probability bins of the standard normal, float32.

    Indexed by 16-bit uniform integers they give normal deviates (tails cut at 4.3 sigma) at half
    the cost of Generator.standard_normal, which matters at 640x480 and 30 frames/s. Built on first
    use (0.1-0.3 s) rather than at import.
    """
    distribution = NormalDist()
    return np.array([distribution.inv_cdf((i + 0.5) / 65536) for i in range(65536)], dtype=np.float32)


def degrade(image: np.ndarray, rng: np.random.Generator, *, noise_std: float = 0.0,
            motion_blur_px: float = 0.0, motion_blur_angle_rad: float = 0.0,
            blur_sigma_px: float = 0.0, jpeg_quality: int | None = None) -> np.ndarray:
    """A copy of a grey image with a real camera's imperfections, applied in the order light meets them.

    Parameters
    ----------
    image : ndarray, (H, W) uint8
    rng : numpy.random.Generator
        Source of the sensor noise (the only random step).
    noise_std : float
        Standard deviation of additive Gaussian sensor noise, grey levels.
    motion_blur_px, motion_blur_angle_rad : float
        Length of a linear motion-blur streak, pixels, and its direction in the image, radians from
        the +u (right) axis towards +v (down).
    blur_sigma_px : float
        Gaussian optical blur (defocus), pixels.
    jpeg_quality : int or None
        1-100: compress and decompress as JPEG at this quality; None for no compression.

    Returns
    -------
    ndarray, (H, W) uint8
    """
    if not isinstance(image, np.ndarray) or image.ndim != 2 or image.dtype != np.uint8:
        raise ValueError("degrade: image must be a 2-D uint8 array, got "
                         f"{getattr(image, 'shape', None)} {getattr(image, 'dtype', type(image).__name__)}")
    for name, value in (("noise_std", noise_std), ("motion_blur_px", motion_blur_px),
                        ("blur_sigma_px", blur_sigma_px)):
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"degrade: {name} must be finite and >= 0, got {value!r}")
    if not math.isfinite(motion_blur_angle_rad):
        raise ValueError(f"degrade: motion_blur_angle_rad must be finite, got {motion_blur_angle_rad!r}")
    if jpeg_quality is not None and (isinstance(jpeg_quality, bool) or not isinstance(jpeg_quality, int)
                                     or not 1 <= jpeg_quality <= 100):
        raise ValueError(f"degrade: jpeg_quality must be an integer 1..100 or None, got {jpeg_quality!r}")
    out = image
    if blur_sigma_px > 0:
        out = cv2.GaussianBlur(out, (0, 0), blur_sigma_px, borderType=cv2.BORDER_REFLECT)
    if motion_blur_px > 0:
        kernel = motion_blur_kernel(motion_blur_px, motion_blur_angle_rad)
        out = cv2.filter2D(out, -1, kernel, borderType=cv2.BORDER_REFLECT)
    if noise_std > 0:
        quantiles = _normal_quantiles()
        noisy = quantiles[rng.integers(0, quantiles.size, out.shape, dtype=np.uint16)]
        noisy *= np.float32(noise_std)
        noisy += out
        np.rint(noisy, out=noisy)
        np.clip(noisy, 0, 255, out=noisy)
        out = noisy.astype(np.uint8)
    if jpeg_quality is not None:
        ok, encoded = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
        if not ok:
            raise RuntimeError("degrade: OpenCV could not encode the image as JPEG")
        decoded = cv2.imdecode(encoded, cv2.IMREAD_GRAYSCALE)
        if decoded is None:
            raise RuntimeError("degrade: OpenCV could not decode its own JPEG")
        out = decoded
    return out.copy() if out is image else out


def motion_blur_kernel(length_px: float, angle_rad: float) -> np.ndarray:
    """Normalised linear streak kernel, float32 (n, n) with n odd.

    The streak, centred on the kernel, is sampled every 1/8 pixel and each sample spread
    bilinearly over its four neighbours, so sub-pixel lengths and any angle come out smooth.
    """
    half = length_px / 2.0
    n = 2 * math.ceil(half) + 3
    kernel = np.zeros((n, n), dtype=np.float64)
    centre = n // 2
    steps = max(2, math.ceil(length_px * 8) + 1)
    for s in np.linspace(-half, half, steps):
        x = centre + s * math.cos(angle_rad)
        y = centre + s * math.sin(angle_rad)
        x0, y0 = math.floor(x), math.floor(y)
        fx, fy = x - x0, y - y0
        kernel[y0, x0] += (1 - fx) * (1 - fy)
        kernel[y0, x0 + 1] += fx * (1 - fy)
        kernel[y0 + 1, x0] += (1 - fx) * fy
        kernel[y0 + 1, x0 + 1] += fx * fy
    return (kernel / kernel.sum()).astype(np.float32)
