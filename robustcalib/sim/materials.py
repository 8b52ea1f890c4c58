"""Materials: what a surface looks like to the camera (albedo + procedural texture) and to the LiDAR
(reflectivity, retro-reflection, dropout), related realistically but deliberately not identically.

Every material is one row of a small table (:data:`MATERIALS`). A hit point's appearance is computed from
its material and its **world** position (procedural value noise), so the camera and the LiDAR, looking at the
same point from different places, see the same surface. The two channels use *different* noise fields and
*different* base values: lane paint and signs are bright in both, asphalt is dark in both, foliage is
middling and noisy in both, but bright car paint and posters are bright in the image and dark to the LiDAR,
and glass is dark-ish in the image and mostly returns nothing.

Reflectivity is in [0, 1], the scale of KITTI's (calibrated) remission; see ``docs/simulator.md`` for the
resulting intensity histogram and the recommended binary-label threshold (:data:`INTENSITY_THRESHOLD`).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numba import njit

#: Recommended threshold on simulated intensity in [0, 1] for the paper's binary intensity label
#: (the paper uses 30 on KITTI's 0-255 scale = 0.118). Measured by ``benchmarks/bench_sim.py --histogram``.
INTENSITY_THRESHOLD = 0.12

# texture kinds
PLAIN, ROAD, BRICK, TILES, FOLIAGE, STRIPES = range(6)

# name: (albedo rgb, texture kind, texture scale [1/m], texture amplitude, reflectivity, reflectivity noise,
#        retro-reflective, glass-like dropout probability)
_TABLE = {
    "asphalt":      ((0.22, 0.22, 0.23), ROAD, 2.0, 0.25, 0.08, 0.40, False, 0.05),
    "lane_paint":   ((0.85, 0.85, 0.80), PLAIN, 6.0, 0.10, 0.70, 0.15, True, 0.0),
    "curb":         ((0.60, 0.58, 0.55), PLAIN, 4.0, 0.20, 0.30, 0.20, False, 0.0),
    "sidewalk":     ((0.55, 0.52, 0.50), TILES, 2.0, 0.15, 0.28, 0.25, False, 0.0),
    "grass":        ((0.25, 0.38, 0.15), FOLIAGE, 3.0, 0.40, 0.35, 0.50, False, 0.05),
    "plaster":      ((0.75, 0.70, 0.62), PLAIN, 1.5, 0.15, 0.36, 0.20, False, 0.0),
    "brick":        ((0.55, 0.27, 0.20), BRICK, 1.0, 0.25, 0.30, 0.25, False, 0.0),
    "concrete":     ((0.58, 0.58, 0.56), PLAIN, 1.0, 0.20, 0.32, 0.20, False, 0.0),
    "dark_panel":   ((0.18, 0.18, 0.20), PLAIN, 1.0, 0.10, 0.36, 0.20, False, 0.0),   # dark yet reflective
    "glass":        ((0.20, 0.25, 0.30), PLAIN, 0.5, 0.30, 0.05, 0.30, False, 0.75),
    "car_glass":    ((0.16, 0.19, 0.22), PLAIN, 0.5, 0.30, 0.08, 0.30, False, 0.20),   # returns from the cabin
    "window_frame": ((0.90, 0.90, 0.88), PLAIN, 2.0, 0.05, 0.40, 0.10, False, 0.0),
    "wood_door":    ((0.40, 0.25, 0.12), STRIPES, 8.0, 0.20, 0.22, 0.20, False, 0.0),
    "poster":       ((0.90, 0.20, 0.15), STRIPES, 1.5, 0.60, 0.07, 0.30, False, 0.0),  # bright colour, low refl.
    "metal_pole":   ((0.45, 0.46, 0.48), PLAIN, 3.0, 0.10, 0.36, 0.20, False, 0.0),
    "sign_face":    ((0.85, 0.85, 0.85), PLAIN, 4.0, 0.05, 0.95, 0.05, True, 0.0),
    "sign_red":     ((0.80, 0.08, 0.08), PLAIN, 4.0, 0.05, 0.85, 0.05, True, 0.0),
    "sign_blue":    ((0.10, 0.25, 0.70), PLAIN, 4.0, 0.05, 0.80, 0.05, True, 0.0),
    "bark":         ((0.30, 0.22, 0.15), STRIPES, 10.0, 0.30, 0.26, 0.30, False, 0.0),
    "foliage":      ((0.20, 0.36, 0.12), FOLIAGE, 4.0, 0.55, 0.30, 0.60, False, 0.25),
    "car_paint":    ((0.50, 0.50, 0.50), PLAIN, 2.0, 0.04, 0.10, 0.30, False, 0.05),   # colour per car
    "tyre":         ((0.06, 0.06, 0.06), PLAIN, 4.0, 0.10, 0.04, 0.30, False, 0.30),
    "plate":        ((0.92, 0.92, 0.85), PLAIN, 8.0, 0.05, 0.90, 0.05, True, 0.0),
}
NAMES = list(_TABLE)
INDEX = {name: i for i, name in enumerate(NAMES)}


@lru_cache(maxsize=1)
def material_arrays() -> dict:
    """The material table as arrays indexed by material id (``albedo (M, 3)``, ``reflectivity (M,)`` ...)."""
    rows = list(_TABLE.values())
    return {
        "albedo": np.array([r[0] for r in rows], np.float32),
        "texture": np.array([r[1] for r in rows], np.int32),
        "tex_scale": np.array([r[2] for r in rows], np.float32),
        "tex_amp": np.array([r[3] for r in rows], np.float32),
        "reflectivity": np.array([r[4] for r in rows], np.float32),
        "refl_noise": np.array([r[5] for r in rows], np.float32),
        "retro": np.array([r[6] for r in rows], bool),
        "glass_dropout": np.array([r[7] for r in rows], np.float32),
    }


def value_noise(p: np.ndarray, scale, seed: int) -> np.ndarray:
    """Smooth 3-D value noise in [0, 1] at world points ``p (N, 3)``; ``scale`` in cells per metre (N,) or scalar.

    Deterministic in ``(p, scale, seed)``: trilinear interpolation of lattice values drawn from a seeded
    permutation table (Perlin's hashing), float32.

    >>> n = value_noise(np.zeros((2, 3)) + 0.3, 1.0, 7)
    >>> bool(n[0] == n[1]) and 0.0 <= float(n[0]) <= 1.0
    True
    """
    perm, values = _lattice(int(seed))
    scale = np.asarray(scale, np.float32).reshape(-1)
    if scale.size not in (1, len(p)):
        raise ValueError(f"value_noise: scale must be a scalar or hold one value per point, got {scale.size} for {len(p)}")
    return _value_noise(np.ascontiguousarray(p), scale, perm, values, np.empty(len(p), np.float32))


@njit(cache=True)
def _value_noise(p, scale, perm, values, out):
    """:func:`value_noise`'s loop, one point at a time (:func:`_noise_at`)."""
    per_point = scale.shape[0] > 1
    for i in range(p.shape[0]):
        out[i] = _noise_at(p[i, 0], p[i, 1], p[i, 2], scale[i] if per_point else scale[0], perm, values)
    return out


@njit(cache=True, inline="always")
def _noise_at(x, y, z, s, perm, values):
    """Value noise at one point: the float32 steps of the former numpy version (``q = float32(p) * scale``,
    ``f = q - floor(q)``, ``f * f * (3 - 2 * f)``, lerps ``a + (c - a) * t``; no fused multiply-adds: numba
    leaves fast-math off), so the same bits, ~5x faster (no temporaries). ``s``: float32 cells per metre."""
    three, two = np.float32(3.0), np.float32(2.0)
    qx, qy, qz = np.float32(x) * s, np.float32(y) * s, np.float32(z) * s
    bx, by, bz = np.floor(qx), np.floor(qy), np.floor(qz)
    fx, fy, fz = qx - bx, qy - by, qz - bz
    fx = fx * fx * (three - two * fx)
    fy = fy * fy * (three - two * fy)
    fz = fz * fz * (three - two * fz)
    x0, y0, z0 = np.int64(bx) & 255, np.int64(by) & 255, np.int64(bz) & 255
    yz0 = yz1 = np.float32(0.0)
    for dx in range(2):
        px = perm[x0 + dx]
        p0, p1 = perm[px + y0], perm[px + y0 + 1]
        lo = values[perm[p0 + z0]] + (values[perm[p0 + z0 + 1]] - values[perm[p0 + z0]]) * fz
        hi = values[perm[p1 + z0]] + (values[perm[p1 + z0 + 1]] - values[perm[p1 + z0]]) * fz
        if dx == 0:
            yz0 = lo + (hi - lo) * fy
        else:
            yz1 = lo + (hi - lo) * fy
    return yz0 + (yz1 - yz0) * fx


@lru_cache(maxsize=64)
def _lattice(seed: int):
    """Seeded permutation table (doubled, 1024 entries so sums of two indices need no wrap) and values."""
    rng = np.random.default_rng([seed, 0x901])
    perm = rng.permutation(256)
    return np.tile(perm, 4).astype(np.int64), rng.random(256).astype(np.float32)


def surface_at(mat: np.ndarray, p: np.ndarray, tint: np.ndarray, road: dict, seed: int,
               sensor: str = "both", footprint: np.ndarray | None = None) -> dict:
    """Appearance of hit points for both sensors.

    Args:
        mat: ``(N,)`` material ids; p: ``(N, 3)`` world hit points (m, x along the road, z up).
        tint: ``(N, 3)`` per-object colour multiplier (car colours, facade variations).
        road: lane-marking layout ``{"half_width", "edge_line", "lane_width", "dash", "gap"}`` (m).
        seed: scene seed for the noise fields.
        sensor: ``"camera"`` (albedo only), ``"lidar"`` (reflectivity only) or ``"both"``.
        footprint: ``(N,)`` size of the camera pixel on the surface (m); texture detail smaller than a few
            pixels fades to its mean (a cheap mip-map) so that distant brick and tile patterns do not alias.

    Returns:
        ``{"albedo" (N, 3) in [0, 1], "reflectivity" (N,) in [0, 1], "retro" (N,) bool,
        "glass_dropout" (N,)}``. Lane paint on the road surface is resolved here from ``p``.
    """
    if sensor == "lidar" and p.dtype == np.float64:  # the sweep's hits (float64 world points)
        return _lidar_surface(mat, p, road, seed)
    if (sensor == "camera" and p.dtype == np.float64 and footprint is not None and footprint.dtype == np.float64
            and tint.dtype == np.float32):  # the camera's hits
        return _camera_surface(mat, p, tint, road, seed, footprint)
    t = material_arrays()
    mat = mat.copy()
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    on_road = t["texture"][mat] == ROAD
    if on_road.any():
        hw, lw = road["half_width"], road["lane_width"]
        dashed = (np.abs(y) < 0.075) & (np.mod(x, road["dash"] + road["gap"]) < road["dash"])
        edge = np.abs(np.abs(y) - road.get("edge_line", hw - 0.35)) < 0.09
        lanes = np.zeros_like(dashed)
        for k in range(1, int(road.get("edge_line", hw) // lw)):  # dashed lane dividers on wide roads
            lanes |= (np.abs(np.abs(y) - k * lw) < 0.07) & (np.mod(x + 3.0, 12.0) < 3.0)
        paint = on_road & (dashed | edge | lanes) & (np.abs(y) < hw)
        paint[paint] = value_noise(p[paint], 3.0, seed + 11) > 0.25  # paint wears off in places
        mat[paint] = INDEX["lane_paint"]
        tint = tint.copy()
        tint[paint] = 1.0
    kind = t["texture"][mat]
    scale = t["tex_scale"][mat]
    out = {"retro": t["retro"][mat], "glass_dropout": t["glass_dropout"][mat]}
    brick = kind == BRICK
    mortar = np.zeros(len(p), bool)
    if brick.any():  # mortar lines every 0.075 m in height and 0.25 m along the wall (either wall axis)
        row = np.floor(z / 0.075)
        along = (x + y) + 0.125 * np.mod(row, 2)
        mortar = brick & ((np.mod(z, 0.075) < 0.012) | (np.mod(along, 0.25) < 0.015))
    if sensor in ("camera", "both"):
        fp = np.full(len(p), 1e-4, np.float32) if footprint is None else np.maximum(footprint, 1e-6)

        def detail(period):  # 1 when a pattern period spans >= 4 pixels, 0 at <= 1 pixel
            return np.clip((period / fp - 1.0) / 3.0, 0.0, 1.0)
        n1 = value_noise(p, scale, seed + 1) - 0.5
        n2 = value_noise(p, scale * 4.0, seed + 2) - 0.5
        tex = 0.65 * n1 * detail(1.0 / scale) + 0.35 * n2 * detail(0.25 / scale)
        pattern = np.ones(len(p), np.float32)
        if mortar.any():
            w = detail(0.075)
            pattern[brick] = 1.0 + 0.08 * (1 - w[brick])       # far: the mean of brick and mortar
            pattern[mortar] = 1.0 + 0.5 * w[mortar] + 0.08 * (1 - w[mortar])
        tiles = kind == TILES
        if tiles.any():
            joint = tiles & ((np.mod(x, 0.5) < 0.02) | (np.mod(y, 0.5) < 0.02))
            pattern[joint] = 1.0 - 0.25 * detail(0.5)[joint]
        stripes = kind == STRIPES
        if stripes.any():
            w = detail(2 * np.pi / (scale * 3.0))[stripes]
            pattern[stripes] *= 1.0 + 0.4 * w * np.sin((x + y + z)[stripes] * scale[stripes] * 3.0)
        albedo = t["albedo"][mat] * tint * (pattern * (1.0 + 2.0 * t["tex_amp"][mat] * tex))[:, None]
        out["albedo"] = np.clip(albedo, 0.0, 1.0).astype(np.float32)
    if sensor in ("lidar", "both"):
        # The LiDAR sees a partly different noise field of the same surface: related to, not a copy of, the image;
        # half of it is the albedo's own large-scale texture (worn, lighter asphalt also reflects more)
        r_noise = 0.5 * (value_noise(p, scale, seed + 1) - 0.5) + 0.5 * (value_noise(p, scale * 2.0, seed + 3) - 0.5)
        refl = t["reflectivity"][mat] * (1.0 + 2.0 * t["refl_noise"][mat] * r_noise)
        refl = refl * np.where(mortar, 1.3, 1.0)
        out["reflectivity"] = np.clip(refl, 0.0, 1.0).astype(np.float32)
    return out


def _lidar_surface(mat: np.ndarray, p: np.ndarray, road: dict, seed: int) -> dict:
    """:func:`surface_at` for ``sensor="lidar"``: one compiled pass (:func:`_lidar_surface_loop`) instead of ~40
    numpy temporaries over the sweep's ~140k hits; the same float operations, so the same bits
    (``tests/test_sim_speed.py`` compares it with the numpy code path)."""
    t = material_arrays()
    road_f, n_lanes = _road_params(road)
    tabs = (t["texture"], t["tex_scale"], t["reflectivity"], t["refl_noise"], t["retro"], t["glass_dropout"])
    lattices = [_lattice(int(seed) + k) for k in (11, 1, 3)]
    mat = np.ascontiguousarray(mat)
    refl, retro, glass = np.empty(len(mat), np.float32), np.empty(len(mat), np.bool_), np.empty(len(mat), np.float32)
    _lidar_surface_loop(mat, np.ascontiguousarray(p), road_f, n_lanes, *tabs,
                        *(a for lat in lattices for a in lat), INDEX["lane_paint"], refl, retro, glass)
    return {"retro": retro, "glass_dropout": glass, "reflectivity": refl}


def _road_params(road: dict) -> tuple:
    hw, lw = float(road["half_width"]), float(road["lane_width"])
    n_lanes = int(road.get("edge_line", hw) // lw)
    return np.array([hw, lw, road.get("edge_line", hw - 0.35), road["dash"] + road["gap"], road["dash"]], np.float64), n_lanes


def _camera_surface(mat, p, tint, road, seed, footprint) -> dict:
    """:func:`surface_at` for ``sensor="camera"`` in two compiled passes around numpy's ``np.sin`` of the stripe
    points (numpy's own SIMD sine: kept, for its bits); the same float operations as the numpy code, so the same
    bits (``tests/test_sim_speed.py``)."""
    t = material_arrays()
    road_f, n_lanes = _road_params(road)
    n = len(mat)
    mat = np.ascontiguousarray(mat)
    m_out, flags, sarg = np.empty(n, np.int32), np.empty(n, np.uint8), np.zeros(n, np.float64)
    _camera_pass1(mat, p, road_f, n_lanes, t["texture"], t["tex_scale"], *_lattice(int(seed) + 11),
                  INDEX["lane_paint"], m_out, flags, sarg)
    stripes = np.flatnonzero(t["texture"][m_out] == STRIPES)
    sinv = np.zeros(n, np.float64)
    if len(stripes):
        sinv[stripes] = np.sin(sarg[stripes])
    albedo = np.empty((n, 3), np.float32)
    _camera_pass2(m_out, flags, p, np.ascontiguousarray(tint), np.maximum(footprint, 1e-6), sinv, t["texture"],
                  t["tex_scale"], t["tex_amp"], t["albedo"], *_lattice(int(seed) + 1), *_lattice(int(seed) + 2),
                  albedo)
    return {"retro": t["retro"][m_out], "glass_dropout": t["glass_dropout"][m_out], "albedo": albedo}


@njit(cache=True)
def _resolve_paint(m, x, y, z, road_f, n_lanes, texture, perm_paint, val_paint, lane_paint):
    """The material after lane paint (see :func:`surface_at`); returns ``(material, painted)``."""
    if texture[m] != ROAD:
        return m, False
    hw, lw, edge_line, period, dash = road_f[0], road_f[1], road_f[2], road_f[3], road_f[4]
    ay = np.abs(y)
    dashed = ay < 0.075 and _pymod(x, period) < dash
    edge = np.abs(ay - edge_line) < 0.09
    lanes = False
    for k in range(1, n_lanes):
        lanes |= (np.abs(ay - k * lw) < 0.07) and (_pymod(x + 3.0, 12.0) < 3.0)
    if (dashed or edge or lanes) and ay < hw:
        if _noise_at(x, y, z, np.float32(3.0), perm_paint, val_paint) > np.float32(0.25):
            return lane_paint, True
    return m, False


@njit(cache=True)
def _is_mortar(x, y, z):
    row = np.floor(z / 0.075)
    along = (x + y) + 0.125 * _pymod(row, 2.0)
    return (_pymod(z, 0.075) < 0.012) or (_pymod(along, 0.25) < 0.015)


@njit(cache=True)
def _camera_pass1(mat, p, road_f, n_lanes, texture, tex_scale, perm_paint, val_paint, lane_paint, m_out, flags, sarg):
    """Per hit: material after paint, flags (1: painted, 2: mortar, 4: some hit of the call is mortar) and the
    stripes' sine argument ``(x + y + z) * scale * 3.0`` (float64)."""
    any_mortar = False
    for i in range(mat.shape[0]):
        x, y, z = p[i, 0], p[i, 1], p[i, 2]
        m, painted = _resolve_paint(mat[i], x, y, z, road_f, n_lanes, texture, perm_paint, val_paint, lane_paint)
        f = 1 if painted else 0
        if texture[m] == BRICK and _is_mortar(x, y, z):
            f |= 2
            any_mortar = True
        m_out[i] = m
        flags[i] = f
        if texture[m] == STRIPES:
            sarg[i] = ((x + y) + z) * np.float64(tex_scale[m]) * 3.0
    if any_mortar:
        for i in range(mat.shape[0]):
            flags[i] |= 4


@njit(cache=True)
def _detail(period, fp):
    """``clip((period / fp - 1.0) / 3.0, 0, 1)`` in float64."""
    return min(max((period / fp - 1.0) / 3.0, 0.0), 1.0)


@njit(cache=True)
def _camera_pass2(m_arr, flags, p, tint, fp_arr, sinv, texture, tex_scale, tex_amp, albedo_t, perm1, val1, perm2, val2,
                  albedo):
    """Albedo ``albedo[mat] * tint * pattern * (1 + 2 tex_amp tex)`` with the numpy code's dtypes: the noise and
    its weights float32, the detail fades float64, the pattern stored as float32 between its steps."""
    half, four = np.float32(0.5), np.float32(4.0)
    for i in range(m_arr.shape[0]):
        m = m_arr[i]
        x, y, z = p[i, 0], p[i, 1], p[i, 2]
        fp = fp_arr[i]
        s = tex_scale[m]
        n1 = _noise_at(x, y, z, s, perm1, val1) - half
        n2 = _noise_at(x, y, z, s * four, perm2, val2) - half
        tex = (np.float32(0.65) * n1) * _detail(np.float64(np.float32(1.0) / s), fp) \
            + (np.float32(0.35) * n2) * _detail(np.float64(np.float32(0.25) / s), fp)
        pattern = np.float32(1.0)
        kind = texture[m]
        if kind == BRICK and flags[i] & 4:
            w = _detail(0.075, fp)
            if flags[i] & 2:
                pattern = np.float32(1.0 + 0.5 * w + 0.08 * (1 - w))
            else:
                pattern = np.float32(1.0 + 0.08 * (1 - w))
        elif kind == TILES:
            if _pymod(x, 0.5) < 0.02 or _pymod(y, 0.5) < 0.02:
                pattern = np.float32(1.0 - 0.25 * _detail(0.5, fp))
        elif kind == STRIPES:
            w = _detail(np.float64(np.float32(2 * np.pi) / (s * np.float32(3.0))), fp)
            pattern = np.float32(np.float64(pattern) * (1.0 + 0.4 * w * sinv[i]))
        factor = np.float64(pattern) * (1.0 + np.float64(np.float32(2.0) * tex_amp[m]) * tex)
        painted = flags[i] & 1
        for c in range(3):
            tc = np.float32(1.0) if painted else tint[i, c]
            a = np.float64(albedo_t[m, c] * tc) * factor
            albedo[i, c] = np.float32(min(max(a, 0.0), 1.0))


@njit(cache=True)
def _pymod(a, b):
    """``np.mod`` of two floats (the sign of the divisor, as numpy's ``npy_divmod``)."""
    m = np.fmod(a, b)
    if m != 0:
        if (b < 0) != (m < 0):
            m += b
    else:
        m = np.copysign(0.0, b)
    return m


@njit(cache=True)
def _lidar_surface_loop(mat, p, road_f, n_lanes, texture, tex_scale, reflectivity, refl_noise, retro_t, glass_t,
                        perm_paint, val_paint, perm1, val1, perm3, val3, lane_paint, refl_out, retro_out, glass_out):
    """Per hit: lane paint on the road (worn where the seed+11 noise is <= 0.25), mortar on brick, then the
    reflectivity ``refl * (1 + 2 * refl_noise * r_noise)`` (float32), x 1.3 on mortar (float64, as
    ``np.where(mortar, 1.3, 1.0)`` promotes it), clipped to [0, 1]. ``p`` float64 world points."""
    half, one, two = np.float32(0.5), np.float32(1.0), np.float32(2.0)
    for i in range(mat.shape[0]):
        x, y, z = p[i, 0], p[i, 1], p[i, 2]
        m, _ = _resolve_paint(mat[i], x, y, z, road_f, n_lanes, texture, perm_paint, val_paint, lane_paint)
        mortar = texture[m] == BRICK and _is_mortar(x, y, z)
        s = tex_scale[m]
        r_noise = half * (_noise_at(x, y, z, s, perm1, val1) - half) + half * (_noise_at(x, y, z, s * two, perm3, val3) - half)
        refl = reflectivity[m] * (one + two * refl_noise[m] * r_noise)
        r64 = np.float64(refl) * (1.3 if mortar else 1.0)
        refl_out[i] = np.float32(min(max(r64, 0.0), 1.0))
        retro_out[i] = retro_t[m]
        glass_out[i] = glass_t[m]
