"""Ray casting against the scene's triangles with Intel Embree (``embreex``).

Why Embree: a KITTI-like frame needs ~0.6 M rays (466 k camera pixels + 144 k LiDAR beams) plus shadow rays
against ~50 k triangles. Embree does that in well under a second on two cores from a 15 MB wheel; analytic
primitives in numpy would cost O(rays x primitives) without a BVH, and Open3D's RaycastingScene (which also
wraps Embree) is a ~400 MB install. See ``docs/simulator.md``.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh


class RayCaster:
    """Closest-hit and occlusion queries against a fixed set of triangles ``(T, 3, 3)`` (world frame, metres).

    Not picklable on purpose (Embree scenes are native objects): build one per process from the scene.
    """

    def __init__(self, triangles: np.ndarray, groups: list | None = None):
        """``groups``: optional sizes of consecutive triangle groups (objects, e.g. the moving cars): their
        bounding boxes (``boxes (G, 2, 3)``, padded by :data:`BOX_MARGIN`) let :class:`LayeredCaster` skip rays
        that pass by every object."""
        self._scene = rtcore_scene.EmbreeScene()
        self._mesh = TriangleMesh(self._scene, np.ascontiguousarray(triangles, dtype=np.float32))
        self.n_triangles = len(triangles)
        self.boxes = None
        if groups is not None and self.n_triangles:
            if sum(groups) != self.n_triangles:
                raise ValueError(f"RayCaster: groups cover {sum(groups)} of {self.n_triangles} triangles")
            verts = np.asarray(triangles, np.float64).reshape(-1, 9)
            start = np.cumsum([0] + list(groups))[:-1]
            lo = np.minimum.reduceat(verts, start, axis=0).reshape(-1, 3, 3).min(1)
            hi = np.maximum.reduceat(verts, start, axis=0).reshape(-1, 3, 3).max(1)
            self.boxes = np.stack([lo - BOX_MARGIN, hi + BOX_MARGIN], 1)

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


#: padding (m) of :attr:`RayCaster.boxes`: far above the rounding of Embree's hit test and of the slab test
BOX_MARGIN = 0.05


@njit(cache=True)
def _segments_meet_boxes(o, d, t_max, boxes):
    """``(N,)`` bool: whether ray segment ``o + s d``, ``0 <= s <= t_max`` (inf: unbounded) meets any box
    ``(G, 2, 3)`` (slab test in float64). Conservative by the boxes' padding: a ray it rejects cannot hit a
    triangle inside them, so casting only the others changes no result (each ray is cast on its own)."""
    n, g = o.shape[0], boxes.shape[0]
    out = np.zeros(n, np.bool_)
    for i in range(n):
        for b in range(g):
            lo_s, hi_s = 0.0, np.float64(t_max[i])
            ok = True
            for k in range(3):
                dk, ox = np.float64(d[i, k]), np.float64(o[i, k])
                if dk == 0.0:
                    if ox < boxes[b, 0, k] or ox > boxes[b, 1, k]:
                        ok = False
                        break
                    continue
                s1, s2 = (boxes[b, 0, k] - ox) / dk, (boxes[b, 1, k] - ox) / dk
                if s1 > s2:
                    s1, s2 = s2, s1
                lo_s, hi_s = max(lo_s, s1), min(hi_s, s2)
                if lo_s > hi_s:
                    ok = False
                    break
            if ok:
                out[i] = True
                break
    return out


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
            rows = None
            if layer.boxes is not None:  # only the rays that pass through an object's box before the best hit
                o = np.broadcast_to(origins, directions.shape)
                rows = np.flatnonzero(_segments_meet_boxes(np.ascontiguousarray(o, np.float32),
                                                           np.ascontiguousarray(directions, np.float32),
                                                           best["t"], layer.boxes))
                if not len(rows):
                    continue
                res = layer.intersect(o[rows], directions[rows], t_max=best["t"][rows])
            else:
                res = layer.intersect(origins, directions, t_max=best["t"])  # only hits nearer than the best so far
            closer = res["hit"]
            at = closer if rows is None else rows[closer]
            best["hit"][at] = True
            best["t"][at] = res["t"][closer]
            best["triangle"][at] = res["triangle"][closer] + off
            best["normal"][at] = res["normal"][closer]
        return best

    def occluded(self, origins, directions) -> np.ndarray:
        out = np.zeros(len(origins), bool)
        for layer in self.layers:
            out |= layer.occluded(origins, directions)
        return out
