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

    def intersect(self, origins: np.ndarray, directions: np.ndarray) -> dict:
        """Closest hits of rays ``(N, 3)`` (directions need not be unit; ``t`` is in units of ``|d|``).

        Returns ``{"hit" (N,) bool, "t" (N,) float32, "triangle" (N,) int (-1 = miss), "normal" (N, 3)}`` with
        the geometric normal normalised and flipped to face the ray origin.
        """
        o = np.ascontiguousarray(np.broadcast_to(origins, directions.shape), dtype=np.float32)
        d = np.ascontiguousarray(directions, dtype=np.float32)
        res = self._scene.run(o, d, output=1)
        tri = res["primID"].astype(np.int64)
        hit = res["geomID"] >= 0
        tri[~hit] = -1
        n = res["Ng"].astype(np.float32)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        flip = np.einsum("ij,ij->i", n, d) > 0
        n[flip] *= -1
        return {"hit": hit, "t": res["tfar"].astype(np.float32), "triangle": tri, "normal": n}

    def occluded(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """``(N,)`` bool: whether anything lies along each ray (shadow rays towards the sun)."""
        o = np.ascontiguousarray(origins, dtype=np.float32)
        d = np.ascontiguousarray(directions, dtype=np.float32)
        return self._scene.run(o, d, query="OCCLUDED") >= 0
