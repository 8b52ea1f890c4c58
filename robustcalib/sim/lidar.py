"""The simulated spinning multi-beam LiDAR.

LiDAR frame: x forward, y left, z up (metres). One sweep casts every beam (ring) at every azimuth step;
points are returned **in scan order, ring by ring**: ring 0 (the highest beam) first, and within a ring
along the sweep, starting behind the sensor (azimuth +180 deg) and turning clockwise seen from above
(azimuth decreasing), like a Velodyne. The ring index of each point is returned alongside.

Intensity (in [0, 1]) = surface reflectivity x incidence term (``0.45 + 0.55 cos``: rough surfaces scatter
widely; retro-reflective paint and signs barely depend on it) x a mild range fall-off, plus noise. Returns drop out with a
probability that grows on dark, far, grazing and glass-like hits; the sky returns nothing. Range noise is
Gaussian along the beam (sigma 2 cm by default).

Motion distortion: given one sensor pose per azimuth step (``world_T_lidar`` of shape ``(A, 4, 4)``, the
sensor where it was when it fired that column), each ray leaves from its own pose and its point is returned in
the sensor frame *of that moment*, as a spinning LiDAR that is not motion-compensated delivers it (KITTI raw).
A single ``(4, 4)`` pose is the instantaneous sweep (no distortion).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from robustcalib.sim.materials import surface_at
from robustcalib.sim.raycast import RayCaster


@dataclass
class LidarModel:
    """A spinning LiDAR. ``elevations_deg``: per ring, top first; ``azimuth_step_deg``; ranges in metres."""

    name: str
    elevations_deg: np.ndarray
    azimuth_step_deg: float
    max_range: float
    min_range: float = 0.9
    range_noise: float = 0.02
    mount_height: float = 1.73
    tilt_deg: tuple = (0.0, 0.0)  # sensor roll (about x) and pitch (about y) against the ego frame, degrees

    def mount(self) -> np.ndarray:
        """``ego <- LiDAR`` rotation (4, 4) of the tilt (identity for an upright sensor)."""
        from scipy.spatial.transform import Rotation

        T = np.eye(4)
        if any(self.tilt_deg):
            T[:3, :3] = Rotation.from_euler("xy", self.tilt_deg, degrees=True).as_matrix()
        return T

    @property
    def n_rings(self) -> int:
        return len(self.elevations_deg)

    def directions(self) -> tuple[np.ndarray, np.ndarray]:
        """Unit LiDAR-frame directions ``(rings * steps, 3)`` in scan order, and the ring of each."""
        az = np.radians(180.0 - np.arange(0.0, 360.0, self.azimuth_step_deg))
        el = np.radians(np.asarray(self.elevations_deg, np.float64))
        E, A = np.meshgrid(el, az, indexing="ij")
        d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
        ring = np.repeat(np.arange(len(el)), len(az))
        return d, ring


def hdl64(azimuth_step_deg: float = 0.16) -> LidarModel:
    """Velodyne HDL-64E-like (KITTI): 64 rings from +2 deg to -24.9 deg (upper block 1/3 deg apart,
    lower block 1/2 deg apart), 120 m, mounted 1.73 m high."""
    el = np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.87, -24.9, 32)])
    return LidarModel("hdl64", el, azimuth_step_deg, 120.0, mount_height=1.73)


def hdl32(azimuth_step_deg: float = 0.33) -> LidarModel:
    """Velodyne HDL-32E-like (nuScenes): 32 rings from +10.67 deg to -30.67 deg, 70 m, mounted 1.84 m high."""
    return LidarModel("hdl32", np.linspace(10.67, -30.67, 32), azimuth_step_deg, 70.0, mount_height=1.84)


MODELS = {"hdl64": hdl64, "hdl32": hdl32}


def scan(caster: RayCaster, scene, tints_mats, model: LidarModel, world_T_lidar: np.ndarray,
         rng: np.random.Generator, directions=None) -> dict:
    """One sweep from ``world_T_lidar``: ``(4, 4)``, or ``(A, 4, 4)`` one pose per azimuth step (motion
    distortion, module doc).

    Returns ``{"points" (N, 4) float32 (x, y, z LiDAR frame, intensity [0, 1]), "ring" (N,) int16}`` in scan
    order (see module doc).
    """
    mats, tints = tints_mats
    d_lidar, ring = model.directions() if directions is None else directions
    world_T_lidar = np.asarray(world_T_lidar)
    if world_T_lidar.ndim == 3:  # rays in scan order are ring-major, so ray i fired at azimuth step i % A
        if len(d_lidar) % len(world_T_lidar):
            raise ValueError(f"{len(world_T_lidar)} sweep poses do not divide {len(d_lidar)} rays")
        col = np.arange(len(d_lidar)) % len(world_T_lidar)
        R, t = world_T_lidar[col, :3, :3], world_T_lidar[col, :3, 3]
        d_world = np.einsum("nij,nj->ni", R, d_lidar).astype(np.float32)
        res = caster.intersect(np.ascontiguousarray(t, np.float32), d_world)
    else:
        R, t = world_T_lidar[:3, :3], world_T_lidar[:3, 3]
        d_world = (d_lidar @ R.T).astype(np.float32)
        res = caster.intersect(np.broadcast_to(t.astype(np.float32), d_world.shape), d_world)
        if FAST and _fast_ok(model, t, d_lidar):
            return _returns_fast(res, d_world, d_lidar, ring, t, mats, scene, model, rng)
    rng_ = res["t"]
    keep = res["hit"] & (rng_ < model.max_range) & (rng_ > model.min_range)
    idx = np.nonzero(keep)[0]
    tri = res["triangle"][idx]
    r = rng_[idx]
    p = (t if t.ndim == 1 else t[idx]) + d_world[idx] * r[:, None]
    surf = surface_at(mats[tri], p, tints[tri], scene.road, scene.seed, "lidar")
    cos_inc = np.abs(np.einsum("ij,ij->i", res["normal"][idx], d_world[idx]))
    refl = surf["reflectivity"]
    # rough surfaces scatter widely: a soft incidence law (measured remission falls off far slower than cos)
    incidence = np.where(surf["retro"], 0.85 + 0.15 * cos_inc, 0.45 + 0.55 * cos_inc)
    falloff = 1.0 - 0.3 * (r / model.max_range)
    intensity = refl * incidence * falloff
    intensity = intensity * (1 + rng.normal(0, 0.08, len(idx))) + rng.normal(0, 0.01, len(idx))
    # dropout: weak returns (dark / far / grazing) and glass
    energy = refl * np.maximum(cos_inc, 0.02) / (1 + (r / 40.0) ** 2)
    p_drop = 0.02 + 0.6 * np.exp(-energy / 0.01) + surf["glass_dropout"] + 0.5 * (cos_inc < 0.06)
    p_drop += 0.6 * np.clip((r - 0.75 * model.max_range) / (0.25 * model.max_range), 0, 1)
    survive = rng.random(len(idx)) >= p_drop
    r_noisy = r + rng.normal(0, model.range_noise, len(idx)).astype(np.float32)
    pts = d_lidar[idx] * r_noisy[:, None]
    out = np.column_stack([pts, np.clip(intensity, 0, 1)]).astype(np.float32)[survive]
    return {"points": out, "ring": ring[idx][survive].astype(np.int16)}


def _fast_ok(model: LidarModel, t: np.ndarray, d_lidar: np.ndarray) -> bool:
    """The compiled returns (:func:`_returns_fast`) reproduce the numpy code above for the types it meets in
    practice: ranges given as Python numbers (numpy converts them to float32 against float32 arrays), a float64
    pose and float64 directions. Anything else takes the numpy code."""
    return (all(type(v) in (int, float) for v in (model.max_range, model.min_range)) and t.dtype == np.float64
            and d_lidar.dtype == np.float64)


#: set to False to render with the numpy code of :func:`scan` (tests compare the two)
FAST = True


def _returns_fast(res, d_world, d_lidar, ring, t, mats, scene, model, rng) -> dict:
    """The rest of :func:`scan` with its element-wise arithmetic in three compiled passes; what numpy computes
    differently from a plain loop stays in numpy: the random draws (same calls, same order), ``np.exp`` (its
    SIMD float32 exp) and the ``einsum`` of the incidence cosine (on every ray, then gathered: row by row the
    same sums)."""
    cos_all = np.abs(np.einsum("ij,ij->i", res["normal"], d_world))
    f32 = np.float32
    max_r, min_r = model.max_range, model.min_range
    lim = np.array([max_r, min_r, 0.75 * max_r, 0.25 * max_r], np.float32)  # Python arithmetic, then float32
    idx = np.flatnonzero(_keep(res["hit"], res["t"], lim))
    n = len(idx)
    r, p, cos_inc = np.empty(n, f32), np.empty((n, 3)), np.empty(n, f32)
    _gather(idx, res["t"], d_world, t, cos_all, r, p, cos_inc)
    surf = surface_at(mats[res["triangle"][idx]], p, None, scene.road, scene.seed, "lidar")
    refl = surf["reflectivity"]
    intensity0, neg_e = np.empty(n, f32), np.empty(n, f32)
    _intensity(refl, surf["retro"], cos_inc, r, lim, intensity0, neg_e)
    a1, a2 = rng.normal(0, 0.08, n), rng.normal(0, 0.01, n)
    e = np.exp(neg_e)
    u = rng.random(n)
    noise = rng.normal(0, model.range_noise, n).astype(np.float32)
    out = np.empty((n, 4), f32)
    ring_out = np.empty(n, np.int16)
    m = _finish(idx, e, surf["glass_dropout"], cos_inc, r, lim, u, noise, d_lidar, intensity0, a1, a2, ring,
                out, ring_out)
    return {"points": out[:m], "ring": ring_out[:m]}


@njit(cache=True)
def _keep(hit, t, lim):
    """``hit & (t < max_range) & (t > min_range)`` (float32 comparisons)."""
    keep = np.empty(hit.shape[0], np.bool_)
    for i in range(hit.shape[0]):
        keep[i] = hit[i] and t[i] < lim[0] and t[i] > lim[1]
    return keep


@njit(cache=True)
def _gather(idx, t_all, d_world, origin, cos_all, r, p, cos_inc):
    """``r = t[idx]``, world points ``p = origin + float32(d * r)`` (float64), the cosine of the kept rays."""
    for k in range(idx.shape[0]):
        i = idx[k]
        ri = t_all[i]
        r[k] = ri
        for j in range(3):
            p[k, j] = origin[j] + np.float64(d_world[i, j] * ri)
        cos_inc[k] = cos_all[i]


@njit(cache=True)
def _intensity(refl, retro, cos_inc, r, lim, intensity0, neg_e):
    """``refl * incidence * falloff`` and ``-energy / 0.01`` (float32, numpy's operation order)."""
    one = np.float32(1.0)
    max_r = lim[0]
    for k in range(r.shape[0]):
        c = cos_inc[k]
        if retro[k]:
            inc = np.float32(0.85) + np.float32(0.15) * c
        else:
            inc = np.float32(0.45) + np.float32(0.55) * c
        falloff = one - np.float32(0.3) * (r[k] / max_r)
        intensity0[k] = refl[k] * inc * falloff
        q = r[k] / np.float32(40.0)
        energy = refl[k] * max(c, np.float32(0.02)) / (one + q * q)
        neg_e[k] = -energy / np.float32(0.01)


@njit(cache=True)
def _finish(idx, e, glass, cos_inc, r, lim, u, noise, d_lidar, intensity0, a1, a2, ring, out, ring_out):
    """Dropout probability (float32 terms, then float64 as numpy promotes ``0.5 * (cos < 0.06)``), survival
    ``u >= p_drop``, noisy range (float32), LiDAR-frame point (float64, then float32) and clipped intensity;
    returns the number of points written."""
    m = 0
    for k in range(idx.shape[0]):
        pd = np.float32(0.02) + np.float32(0.6) * e[k] + glass[k]
        p_drop = np.float64(pd) + (0.5 if cos_inc[k] < np.float32(0.06) else 0.0)
        far = (r[k] - lim[2]) / lim[3]
        far = min(max(far, np.float32(0.0)), np.float32(1.0))
        p_drop = p_drop + np.float64(np.float32(0.6) * far)
        if not u[k] >= p_drop:
            continue
        rn = r[k] + noise[k]
        i = idx[k]
        for j in range(3):
            out[m, j] = np.float32(d_lidar[i, j] * np.float64(rn))
        inten = np.float64(intensity0[k]) * (1.0 + a1[k]) + a2[k]
        out[m, 3] = np.float32(min(max(inten, 0.0), 1.0))
        ring_out[m] = ring[i]
        m += 1
    return m
