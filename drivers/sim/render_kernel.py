"""Compiled per-pixel ray caster behind :class:`drivers.sim.render.CorridorRenderer`.

Each ray from the camera centre C along d (corridor frame) is intersected with the box of the
corridor: of the three planes it heads towards (one per axis) the nearest is the surface it hits.
Edges are anti-aliased analytically: with the ray differentials du, dv (the change of d from one
(sub-)pixel to the next) every surface coordinate has a pixel-space gradient, and the share of a
pixel's footprint on either side of an edge is the exact area of a pixel square on one side of the
locally linear edge (:func:`_coverage`). The same holds for the corner lines between two planes:
a pixel near a corner blends the two surfaces by that share.

The world arrives packed by :mod:`drivers.sim.render`: a tuple of scene parameters (indices
``SC_*`` below), a table of wall rectangles and a table of ceiling lights, each with a per-metre
cell index along x (compressed rows: ``start[cell]..start[cell + 1]`` index ``items``), the light
falling along the corridor sampled every few centimetres, and the lattice of a value-noise texture.
"""

from __future__ import annotations

import math

import numpy as np

from robotd.vision.jit import njit_cached

# Divisions by zero cannot happen on the paths taken (each divisor is checked first), so the
# numpy error model spares the per-division check of Python's.
_kernel = njit_cached(error_model="numpy")

# Helpers take only scalars and tuples (the scene parameters are a tuple too): an array passed to a
# compiled function is reference-counted on every call, which made a helper-per-step kernel spend
# three quarters of its time in atomic counter updates. The tables are read in the kernel body.

# --- scene parameters (a tuple of floats) ----------------------------------------------------------
SC_HALF_WIDTH = 0
SC_HEIGHT = 1
SC_X_MIN = 2
SC_X_MAX = 3
SC_WALL_ALBEDO = 4
SC_FLOOR_ALBEDO = 5
SC_CEILING_ALBEDO = 6
SC_END_ALBEDO = 7
SC_BASEBOARD_HEIGHT = 8
SC_BASEBOARD_ALBEDO = 9
SC_TILE_LENGTH = 10
SC_TILE_WIDTH = 11
SC_TILE_OFFSET_X = 12
SC_TILE_OFFSET_Y = 13
SC_SEAM_HALF_WIDTH = 14
SC_SEAM_ALBEDO = 15
SC_PANEL = 16
SC_PANEL_SEAM_ALBEDO = 17
SC_TEXTURE_AMPLITUDE = 18
SC_TEXTURE_SCALE = 19
SC_AMBIENT = 20
SC_FLOOR_GAIN = 21
SC_WALL_GAIN = 22
SC_CEILING_GAIN = 23
SC_RECESS_GAIN = 24
SC_FALLOFF_DEPTH = 25
SC_FALLOFF_DISTANCE = 26
SC_CELL = 27
SC_N_CELLS = 28
SC_POOL_STEP = 29
SC_START_DOOR = 30   # the door of the end wall at x_min (ED_* fields from here; ED_TOP 0: none)
SC_END_DOOR = 36     # the door of the end wall at x_max
SC_SIZE = 42

# --- fields of an end wall's door, offsets from SC_START_DOOR / SC_END_DOOR --------------------------
ED_Y0 = 0
ED_Y1 = 1
ED_TOP = 2
ED_FRAME = 3
ED_LEAF_ALBEDO = 4
ED_FRAME_ALBEDO = 5
ED_SIZE = 6

# --- wall rectangle table columns (one row per rectangle, in drawing order) --------------------------
WR_SIDE = 0          # +1 left wall, -1 right wall
WR_X0 = 1
WR_X1 = 2
WR_Z0 = 3
WR_Z1 = 4
WR_ALBEDO = 5
WR_RECESS = 6        # depth of a recessed opening behind the wall (0: painted rectangle)
WR_JAMB_ALBEDO = 7   # jambs and head of a recessed opening
WR_SIZE = 8

# --- ceiling light table columns ---------------------------------------------------------------------
LT_X0 = 0
LT_X1 = 1
LT_Y0 = 2
LT_Y1 = 3
LT_RADIANCE = 4
LT_SIZE = 5

# surfaces: which plane a ray hit
FLOOR, CEILING, LEFT, RIGHT, END_NEAR, END_FAR = 0, 1, 2, 3, 4, 5
_NO_SURFACE = -1
_BIG = 1e30
# z below the floor: a door's lower edge is the floor corner, anti-aliased between the planes already
_BELOW_FLOOR_M = -1.0e6


@_kernel
def _coverage(h, gu, gv):
    """Share of a unit pixel square where h + gu * s + gv * t > 0, s, t uniform in [-1/2, 1/2].

    ``h`` is a surface coordinate's signed distance from an edge at the pixel centre, (gu, gv)
    its pixel-space gradient. The sum gu s + gv t has a trapezoidal density, so the share is
    piecewise quadratic in h: exact for a straight edge across the pixel.
    """
    a = abs(gu)
    b = abs(gv)
    if a < b:
        a, b = b, a
    half = 0.5 * (a + b)
    if h >= half:
        return 1.0
    if h <= -half:
        return 0.0
    inner = 0.5 * (a - b)
    if h < -inner:
        s = h + half
        return s * s / (2.0 * a * b)
    if h > inner:
        s = half - h
        return 1.0 - s * s / (2.0 * a * b)
    return 0.5 + h / a


@_kernel
def _interval(p, p0, p1, gu, gv):
    """Share of the pixel footprint whose coordinate lies in [p0, p1]."""
    reach = 0.5 * (abs(gu) + abs(gv))
    if p + reach <= p0 or p - reach >= p1:
        return 0.0
    if p - reach >= p0 and p + reach <= p1:
        return 1.0
    return _coverage(p - p0, gu, gv) - _coverage(p - p1, gu, gv)


@_kernel
def _seams(p, offset, period, half_width, gu, gv):
    """Share of the footprint covered by seams of ``2 half_width`` repeating every ``period``."""
    reach = 0.5 * (abs(gu) + abs(gv))
    if reach > period:
        # many seams in one pixel: their mean share (a box filter of the pattern)
        return 2.0 * half_width / period
    k = math.floor((p - offset) / period + 0.5)
    r = p - offset - k * period
    if reach < 0.5 * period - half_width:
        # only the nearest seam can reach into the footprint
        return _interval(r, -half_width, half_width, gu, gv)
    total = 0.0
    for j in range(-1, 2):
        total += _interval(r - j * period, -half_width, half_width, gu, gv)
    return min(total, 1.0)


@_kernel
def _hit_gradients(t, axis, d, du, dv):
    """Both pixel gradients of a hit point on a plane normal to ``axis`` (one division)."""
    inverse = 1.0 / d[axis]
    ku = du[axis] * inverse
    kv = dv[axis] * inverse
    return ((t * (du[0] - ku * d[0]), t * (du[1] - ku * d[1]), t * (du[2] - ku * d[2])),
            (t * (dv[0] - kv * d[0]), t * (dv[1] - kv * d[1]), t * (dv[2] - kv * d[2])))


@_kernel
def _floor_albedo(x, y, xu, xv, yu, yv, texture, sc):
    """Floor tiles and seams at (x, y); ``texture`` is the relative albedo variation there."""
    albedo = sc[SC_FLOOR_ALBEDO] * (1.0 + texture)
    seam = sc[SC_SEAM_ALBEDO]
    hw = sc[SC_SEAM_HALF_WIDTH]
    if sc[SC_TILE_WIDTH] > 0.0:
        c = _seams(y, sc[SC_TILE_OFFSET_Y], sc[SC_TILE_WIDTH], hw, yu, yv)
        albedo += (seam - albedo) * c
    if sc[SC_TILE_LENGTH] > 0.0:
        c = _seams(x, sc[SC_TILE_OFFSET_X], sc[SC_TILE_LENGTH], hw, xu, xv)
        albedo += (seam - albedo) * c
    return albedo




@_kernel
def _ceiling_albedo(x, y, xu, xv, yu, yv, texture, sc):
    """Ceiling paint and panel seams at (x, y), lights excluded."""
    albedo = sc[SC_CEILING_ALBEDO] * (1.0 + texture)
    panel = sc[SC_PANEL]
    if panel > 0.0:
        seam = sc[SC_PANEL_SEAM_ALBEDO]
        hw = sc[SC_SEAM_HALF_WIDTH]
        albedo += (seam - albedo) * _seams(y, 0.0, panel, hw, yu, yv)
        albedo += (seam - albedo) * _seams(x, sc[SC_TILE_OFFSET_X], panel, hw, xu, xv)
    return albedo


@_kernel
def _wall_albedo(z, zu, zv, base, texture, sc):
    """Paint and baseboard of a wall at height z, metres."""
    albedo = base * (1.0 + texture)
    if sc[SC_BASEBOARD_HEIGHT] > 0.0:
        c = _coverage(sc[SC_BASEBOARD_HEIGHT] - z, -zu, -zv)
        albedo += (sc[SC_BASEBOARD_ALBEDO] - albedo) * c
    return albedo


@_kernel
def _end_door_albedo(albedo, y, z, yu, yv, zu, zv, door, sc):
    """An end wall's door (its frame, then its leaf) painted over the wall's ``albedo`` at (y, z);
    ``door`` is SC_START_DOOR or SC_END_DOOR."""
    top = sc[door + ED_TOP]
    if top <= 0.0:
        return albedo
    y0 = sc[door + ED_Y0]
    y1 = sc[door + ED_Y1]
    frame = sc[door + ED_FRAME]
    if frame > 0.0:
        cover = _interval(y, y0 - frame, y1 + frame, yu, yv) * _interval(z, _BELOW_FLOOR_M, top + frame, zu, zv)
        albedo += (sc[door + ED_FRAME_ALBEDO] - albedo) * cover
    cover = _interval(y, y0, y1, yu, yv) * _interval(z, _BELOW_FLOOR_M, top, zu, zv)
    return albedo + (sc[door + ED_LEAF_ALBEDO] - albedo) * cover


@_kernel
def _recess_albedo(p, t_wall, side, x0, x1, top, depth, leaf, jamb, d, du, dv, sc):
    """Albedo seen through a recessed opening: leaf, jamb, head or the floor of the recess.

    The ray enters the box behind the opening at p (on the wall plane, distance t_wall along d)
    and leaves it through the nearest face; a pixel straddling two faces blends them.
    """
    leaf_y = side * (sc[SC_HALF_WIDTH] + depth)
    s_y = (leaf_y - p[1]) / d[1] if d[1] * side > 0.0 else _BIG
    if d[0] > 0.0:
        s_x, plane_x = (x1 - p[0]) / d[0], x1
    elif d[0] < 0.0:
        s_x, plane_x = (x0 - p[0]) / d[0], x0
    else:
        s_x, plane_x = _BIG, x0
    if d[2] > 0.0:
        s_z, plane_z = (top - p[2]) / d[2], top
    elif d[2] < 0.0:
        s_z, plane_z = -p[2] / d[2], 0.0
    else:
        s_z, plane_z = _BIG, 0.0
    s_y = max(s_y, 0.0)
    s_x = max(s_x, 0.0)
    s_z = max(s_z, 0.0)
    # nearest and second-nearest exit
    if s_y <= s_x and s_y <= s_z:
        a1, s1 = 1, s_y
        a2, s2 = (0, s_x) if s_x <= s_z else (2, s_z)
    elif s_x <= s_z:
        a1, s1 = 0, s_x
        a2, s2 = (1, s_y) if s_y <= s_z else (2, s_z)
    else:
        a1, s1 = 2, s_z
        a2, s2 = (1, s_y) if s_y <= s_x else (0, s_x)
    floor = sc[SC_FLOOR_ALBEDO]
    first = leaf if a1 == 1 else (jamb if a1 == 0 or plane_z > 0.0 else floor)
    if s2 >= _BIG:
        return first
    second = leaf if a2 == 1 else (jamb if a2 == 0 or plane_z > 0.0 else floor)
    if second == first:
        return first
    t1 = t_wall + s1
    qu, qv = _hit_gradients(t1, a1, d, du, dv)
    q2 = p[a2] + s1 * d[a2]
    plane2 = leaf_y if a2 == 1 else (plane_x if a2 == 0 else plane_z)
    # signed distance of the first exit point from the second face's plane, inside the box positive
    toward = 1.0 if d[a2] > 0.0 else -1.0
    c = _coverage(toward * (plane2 - q2), -toward * qu[a2], -toward * qv[a2])
    return second + (first - second) * c


@_kernel
def _irradiance(pool, gain, range_m, sc):
    """Light falling on a plane: ambient plus the fittings' pools, dimmed with distance."""
    ambient = sc[SC_AMBIENT]
    r2 = range_m * range_m
    d2 = sc[SC_FALLOFF_DISTANCE] * sc[SC_FALLOFF_DISTANCE]
    return gain * (ambient + (1.0 - ambient) * pool) * (1.0 - sc[SC_FALLOFF_DEPTH] * r2 / (r2 + d2))


@_kernel
def _cell(x, sc):
    n = int(sc[SC_N_CELLS])
    c = int((x - sc[SC_X_MIN]) / sc[SC_CELL])
    return min(max(c, 0), n - 1)


@_kernel
def _surface_plane(surface, sc):
    """(axis, plane coordinate, +1 if the corridor interior lies at larger coordinates)."""
    if surface == FLOOR:
        return 2, 0.0, 1.0
    if surface == CEILING:
        return 2, sc[SC_HEIGHT], -1.0
    if surface == LEFT:
        return 1, sc[SC_HALF_WIDTH], -1.0
    if surface == RIGHT:
        return 1, -sc[SC_HALF_WIDTH], 1.0
    if surface == END_NEAR:
        return 0, sc[SC_X_MIN], 1.0
    return 0, sc[SC_X_MAX], -1.0


@_kernel
def _two_nearest_planes(c, d, sc):
    """The nearest and second-nearest planes along the ray: (t1, surface1, t2, surface2)."""
    t1 = _BIG
    t2 = _BIG
    s1 = _NO_SURFACE
    s2 = _NO_SURFACE
    for axis in range(3):
        if d[axis] > 0.0:
            surface = END_FAR if axis == 0 else (LEFT if axis == 1 else CEILING)
        elif d[axis] < 0.0:
            surface = END_NEAR if axis == 0 else (RIGHT if axis == 1 else FLOOR)
        else:
            continue
        _, plane, _ = _surface_plane(surface, sc)
        t = (plane - c[axis]) / d[axis]
        if t < t1:
            t2, s2 = t1, s1
            t1, s1 = t, surface
        elif t < t2:
            t2, s2 = t, surface
    return t1, s1, t2, s2


@_kernel
def _first_share(c, d, t1, pu, pv, s2, sc):
    """Share of the (sub-)pixel footprint on the nearest plane (hit at t1 with pixel gradients
    pu, pv), the rest being on the second plane ``s2``."""
    if s2 == _NO_SURFACE:
        return 1.0
    axis2, plane2, inward2 = _surface_plane(s2, sc)
    h = inward2 * (c[axis2] + t1 * d[axis2] - plane2)
    return _coverage(h, inward2 * pu[axis2], inward2 * pv[axis2])


@_kernel
def render_into(out, rays_x, rays_y, supersample, rotation, centre, scale, sc, walls, wall_start,
                wall_items, lights, light_start, light_items, pool_table, texture_table):
    """Render into ``out`` (H, W) uint8.

    Parameters
    ----------
    out : ndarray, (H, W) uint8
    rays_x, rays_y : ndarray, (H k + 2, W k + 2) float64
        Normalised camera-frame ray coordinates (x/z, y/z) of every sub-pixel centre, with a
        one-sample border so central differences give the ray differentials everywhere.
    supersample : int
        k: k x k rays per pixel, averaged.
    rotation : ndarray, (3, 3)
        Corridor-from-camera rotation.
    centre : ndarray, (3,)
        Optical centre in the corridor frame, metres.
    scale : float
        Grey level of radiance 1.0 (255 x exposure gain).
    sc : tuple of float
        Scene parameters, indices ``SC_*``.
    walls, wall_start, wall_items : ndarray
        Wall rectangles (columns ``WR_*``) and their cell index (left wall keys first).
    lights, light_start, light_items : ndarray
        Ceiling lights (columns ``LT_*``) and their cell index.
    pool_table : ndarray, (n,) float64
        Light pools of the fittings in [0, 1] every ``sc[SC_POOL_STEP]`` metres from ``SC_X_MIN``.
    texture_table : ndarray, (n, n) float64
        Lattice values in [-1, 1] of the value-noise texture, one every ``sc[SC_TEXTURE_SCALE]``
        metres, repeating every n (a power of two).
    """
    height, width = out.shape
    k = supersample
    r = rotation
    c = (centre[0], centre[1], centre[2])
    norm = scale / (k * k)
    n_cells = int(sc[SC_N_CELLS])
    lit = sc[SC_AMBIENT] < 1.0
    x_min = sc[SC_X_MIN]
    pool_step = sc[SC_POOL_STEP]
    pool_last = pool_table.shape[0] - 1
    amplitude = sc[SC_TEXTURE_AMPLITUDE]
    texel_m = sc[SC_TEXTURE_SCALE]
    texel_mask = texture_table.shape[0] - 1      # the table's size is a power of two
    for v in range(height):
        for u in range(width):
            total = 0.0
            for j in range(k):
                row = 1 + v * k + j
                for i in range(k):
                    col = 1 + u * k + i
                    x = rays_x[row, col]
                    y = rays_y[row, col]
                    xu = 0.5 * (rays_x[row, col + 1] - rays_x[row, col - 1])
                    yu = 0.5 * (rays_y[row, col + 1] - rays_y[row, col - 1])
                    xv = 0.5 * (rays_x[row + 1, col] - rays_x[row - 1, col])
                    yv = 0.5 * (rays_y[row + 1, col] - rays_y[row - 1, col])
                    d = (r[0, 0] * x + r[0, 1] * y + r[0, 2],
                         r[1, 0] * x + r[1, 1] * y + r[1, 2],
                         r[2, 0] * x + r[2, 1] * y + r[2, 2])
                    du = (r[0, 0] * xu + r[0, 1] * yu,
                          r[1, 0] * xu + r[1, 1] * yu,
                          r[2, 0] * xu + r[2, 1] * yu)
                    dv = (r[0, 0] * xv + r[0, 1] * yv,
                          r[1, 0] * xv + r[1, 1] * yv,
                          r[2, 0] * xv + r[2, 1] * yv)
                    d_norm = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
                    t1, s1, t2, s2 = _two_nearest_planes(c, d, sc)
                    axis1, _, _ = _surface_plane(s1, sc)
                    pu1, pv1 = _hit_gradients(t1, axis1, d, du, dv)
                    share = _first_share(c, d, t1, pu1, pv1, s2, sc)
                    # the nearest plane, then the second one where the footprint reaches a corner
                    for layer in range(2):
                        if layer == 0:
                            surface, t, weight, axis, pu, pv = s1, t1, share, axis1, pu1, pv1
                        elif share < 1.0:
                            surface, t, weight = s2, t2, 1.0 - share
                            axis, _, _ = _surface_plane(surface, sc)
                            pu, pv = _hit_gradients(t, axis, d, du, dv)
                        else:
                            break
                        p = (c[0] + t * d[0], c[1] + t * d[1], c[2] + t * d[2])
                        cell = _cell(p[0], sc)
                        # value noise: the table's lattice values, smoothly interpolated, in the
                        # plane's own coordinates (each plane reads its own part of the table)
                        texture = 0.0
                        if amplitude > 0.0:
                            a = 0 if axis == 0 else 1
                            b = 1 if axis == 2 else 2
                            reach = 0.5 * max(abs(pu[a]) + abs(pv[a]), abs(pu[b]) + abs(pv[b]))
                            if reach < texel_m:
                                fa = p[a] / texel_m + 17.0 * surface
                                fb = p[b] / texel_m + 29.0 * surface
                                ia = math.floor(fa)
                                ib = math.floor(fb)
                                wa = fa - ia
                                wb = fb - ib
                                wa = wa * wa * (3.0 - 2.0 * wa)
                                wb = wb * wb * (3.0 - 2.0 * wb)
                                i0 = ia & texel_mask
                                i1 = (ia + 1) & texel_mask
                                j0 = ib & texel_mask
                                j1 = (ib + 1) & texel_mask
                                near = texture_table[j0, i0] + (texture_table[j0, i1] - texture_table[j0, i0]) * wa
                                far = texture_table[j1, i0] + (texture_table[j1, i1] - texture_table[j1, i0]) * wa
                                # fade out where one pixel spans a texel: no aliasing shimmer
                                texture = amplitude * (1.0 - reach / texel_m) * (near + (far - near) * wb)
                        pool = 0.0
                        if lit:
                            # the fittings' light at this x, interpolated in the table
                            f = min(max((p[0] - x_min) / pool_step, 0.0), pool_last)
                            below = min(int(f), pool_last - 1)
                            pool = (pool_table[below]
                                    + (pool_table[below + 1] - pool_table[below]) * (f - below))
                        range_m = t * d_norm
                        if surface == FLOOR:
                            value = (_floor_albedo(p[0], p[1], pu[0], pv[0], pu[1], pv[1], texture, sc)
                                     * _irradiance(pool, sc[SC_FLOOR_GAIN], range_m, sc))
                        elif surface == CEILING:
                            value = (_ceiling_albedo(p[0], p[1], pu[0], pv[0], pu[1], pv[1], texture, sc)
                                     * _irradiance(pool, sc[SC_CEILING_GAIN], range_m, sc))
                            for m in range(light_start[cell], light_start[cell + 1]):
                                n = light_items[m]
                                cover = _interval(p[0], lights[n, LT_X0], lights[n, LT_X1], pu[0], pv[0])
                                if cover > 0.0:
                                    cover *= _interval(p[1], lights[n, LT_Y0], lights[n, LT_Y1],
                                                       pu[1], pv[1])
                                    value += (lights[n, LT_RADIANCE] - value) * cover
                        elif surface == LEFT or surface == RIGHT:
                            side = 1 if surface == LEFT else -1
                            albedo = _wall_albedo(p[2], pu[2], pv[2], sc[SC_WALL_ALBEDO], texture, sc)
                            key = (0 if side > 0 else n_cells) + cell
                            for m in range(wall_start[key], wall_start[key + 1]):
                                n = wall_items[m]
                                cover = _interval(p[0], walls[n, WR_X0], walls[n, WR_X1], pu[0], pv[0])
                                if cover <= 0.0:
                                    continue
                                cover *= _interval(p[2], walls[n, WR_Z0], walls[n, WR_Z1], pu[2], pv[2])
                                if cover <= 0.0:
                                    continue
                                if walls[n, WR_RECESS] > 0.0:
                                    paint = sc[SC_RECESS_GAIN] * _recess_albedo(
                                        p, t, side, walls[n, WR_X0], walls[n, WR_X1], walls[n, WR_Z1],
                                        walls[n, WR_RECESS], walls[n, WR_ALBEDO],
                                        walls[n, WR_JAMB_ALBEDO], d, du, dv, sc)
                                else:
                                    paint = walls[n, WR_ALBEDO]
                                albedo += (paint - albedo) * cover
                            value = albedo * _irradiance(pool, sc[SC_WALL_GAIN], range_m, sc)
                        else:
                            albedo = _wall_albedo(p[2], pu[2], pv[2], sc[SC_END_ALBEDO], texture, sc)
                            door = SC_START_DOOR if surface == END_NEAR else SC_END_DOOR
                            albedo = _end_door_albedo(albedo, p[1], p[2], pu[1], pv[1], pu[2], pv[2], door, sc)
                            value = albedo * _irradiance(pool, sc[SC_WALL_GAIN], range_m, sc)
                        total += weight * value
            value = total * norm + 0.5
            if value <= 0.0:
                out[v, u] = 0
            elif value >= 255.0:
                out[v, u] = 255
            else:
                out[v, u] = np.uint8(value)
