"""Ray casting against the scene's triangles with Intel Embree (``embreex``).

Why Embree: a KITTI-like frame needs ~0.6 M rays (466 k camera pixels + 144 k LiDAR beams) plus shadow rays
against ~50 k triangles. Embree does that in well under a second on two cores from a 15 MB wheel; analytic
primitives in numpy would cost O(rays x primitives) without a BVH, and Open3D's RaycastingScene (which also
wraps Embree) is a ~400 MB install. See ``docs/simulator.md``.
"""

from __future__ import annotations

import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh


class RayCaster:
    """Closest-hit and occlusion queries against a fixed set of triangles ``(T, 3, 3)`` (world frame, metres).

    Not picklable on purpose (Embree scenes are native objects): build one per process from the scene.
    """

    def __init__(self, triangles: np.ndarray):
        self._scene = rtcore_scene.EmbreeScene()
        self._mesh = TriangleMesh(self._scene, np.ascontiguousarray(triangles, dtype=np.float32))
        self.n_triangles = len(triangles)

    def intersect(self, origins: np.ndarray, directions: np.ndarray, t_max: np.ndarray | None = None) -> dict:
        """Closest hits of rays ``(N, 3)`` (directions need not be unit; ``t`` is in units of ``|d|``), nearer
        than ``t_max (N,)`` when given.

        Returns ``{"hit" (N,) bool, "t" (N,) float32, "triangle" (N,) int (-1 = miss), "normal" (N, 3)}`` with
        the geometric normal normalised and flipped to face the ray origin.
        """
        o = np.ascontiguousarray(np.broadcast_to(origins, directions.shape), dtype=np.float32)
        d = np.ascontiguousarray(directions, dtype=np.float32)
        dists = None if t_max is None else np.ascontiguousarray(t_max, dtype=np.float32)
        res = self._scene.run(o, d, dists=dists, output=1)
        hit = res["geomID"] >= 0
        tri = np.where(hit, res["primID"], -1).astype(np.int64)
        n = res["Ng"]
        if 2 * np.count_nonzero(hit) > len(hit):
            # mostly hits (a LiDAR sweep, a street image): normalise every row in place, then zero the misses
            # (row by row the same operations as on the gathered hits below, without the gather and scatter)
            with np.errstate(all="ignore"):  # misses hold whatever Embree left there
                _face_origin(n, d)
            return {"hit": hit, "t": res["tfar"], "triangle": tri, "normal": np.where(hit[:, None], n, np.float32(0))}
        nh, dh = n[hit], d[hit]
        _face_origin(nh, dh)
        n = np.zeros_like(n)
        n[hit] = nh
        return {"hit": hit, "t": res["tfar"], "triangle": tri, "normal": n}

    def occluded(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """``(N,)`` bool: whether anything lies along each ray (shadow rays towards the sun)."""
        o = np.ascontiguousarray(origins, dtype=np.float32)
        d = np.ascontiguousarray(directions, dtype=np.float32)
        return self._scene.run(o, d, query="OCCLUDED") >= 0


def _face_origin(n: np.ndarray, d: np.ndarray) -> None:
    """Normalise geometric normals ``n (M, 3)`` in place and flip them to face the origin of rays ``d (M, 3)``."""
    n /= np.maximum(np.sqrt(np.einsum("ij,ij->i", n, n)), 1e-12)[:, None]
    n *= -np.sign(np.einsum("ij,ij->i", n, d))[:, None]


class LayeredCaster:
    """Several :class:`RayCaster` layers queried as one (closest hit wins): a static street built once per
    scene plus the frame's moving cars, so the big BVH is not rebuilt every frame. Triangle ids are offset
    by the sizes of the preceding layers (the order of :meth:`Scene.triangles_at`)."""

    def __init__(self, layers: list):
        self.layers = [layer for layer in layers if layer.n_triangles]
        self.offsets = np.cumsum([0] + [layer.n_triangles for layer in self.layers])[:-1]
        self.n_triangles = int(sum(layer.n_triangles for layer in self.layers))

    def intersect(self, origins, directions) -> dict:
        best = None
        for layer, off in zip(self.layers, self.offsets):
            if best is None:
                best = layer.intersect(origins, directions)
                continue
            res = layer.intersect(origins, directions, t_max=best["t"])  # only hits nearer than the best so far
            closer = res["hit"]
            best["hit"] |= closer
            best["t"][closer] = res["t"][closer]
            best["triangle"][closer] = res["triangle"][closer] + off
            best["normal"][closer] = res["normal"][closer]
        return best

    def occluded(self, origins, directions) -> np.ndarray:
        out = np.zeros(len(origins), bool)
        for layer in self.layers:
            out |= layer.occluded(origins, directions)
        return out
