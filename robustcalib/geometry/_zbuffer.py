"""Numba kernel of :func:`robustcalib.geometry.projection.lidar_channels` on the CPU: one pass over the points
that filters, projects, z-buffers and writes (imported on first use, so that importing the projection does not
import numba).

Why one pass: the torch path builds a chain of ``(M,)`` temporaries (selection, gathers, pixel keys, a packed
``depth | index`` key, one ``scatter_reduce`` over a full-size key buffer, the winners' gather and an indexed
copy); here every point is read once and only the pixels that get a point are written. The z-buffer is the
output's own z channel: ``out`` is zeroed first and every kept depth is ``> min_depth >= 0``, so 0 marks an
empty pixel and no scratch buffer is needed.

Bit-identity with the torch path (``tests/test_zbuffer_kernel.py``): every step is the same IEEE operation in the
same order and the same dtype as :func:`~robustcalib.geometry.projection._project_xyz` /
:func:`~robustcalib.geometry.projection._distort_xy` (constants are taken from an array of the points' dtype, so
that float32 arithmetic stays float32; numba does not contract ``a * b + c`` into an FMA without fastmath), the
rotation itself comes from torch's matmul (the caller's), pixels are ``rint`` (half to even, as ``torch.round``)
and the nearest point wins with ties to the lower point index (points are visited in ascending index order and
only a strictly nearer point replaces a pixel's).
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: layout of ``consts`` (all in the points' dtype)
MIN_DEPTH, MAX_DEPTH, LO, U_HI, V_HI, ZERO, ONE, TWO, THREE, FIVE, SEVEN = range(11)


def make_consts(dtype, min_depth: float, max_depth: float, H: int, W: int) -> np.ndarray:
    """The comparison limits and literals of the projection in ``dtype``: ``z > min_depth`` etc. compare in the
    points' dtype, as numpy and torch do for a float32 array against a Python float."""
    return np.array([min_depth, max_depth, -0.5, W - 0.5, H - 0.5, 0, 1, 2, 3, 5, 7], dtype)


@njit(cache=True)
def splat_lidar_channels(rot, t, pts, mask, has_mask, K, dist, consts, out):
    """Write the four LiDAR channels of every item into ``out`` (already zeroed).

    Args:
        rot: ``(B, N, 3)`` rotated LiDAR points ``p @ R^T`` (the translation is added here, per column).
        t: ``(B, 3)`` translation; pts: ``(B, N, >=4)`` the points (column 3: intensity).
        mask: ``(B, N)`` bool, read only when ``has_mask``.
        K: ``(B, 3, 3)``; dist: ``(B, D)``, ``D`` in {0, 4, 5} (0: pinhole); both in the points' dtype.
        consts: :func:`make_consts`.
        out: ``(B, 4, H, W)`` zeroed, of the points' dtype or wider (so that its z channel orders like the depth).

    Returns:
        The number of hit pixels.
    """
    B, N = rot.shape[0], rot.shape[1]
    H, W = out.shape[2], out.shape[3]
    min_d, max_d, lo, u_hi, v_hi = consts[MIN_DEPTH], consts[MAX_DEPTH], consts[LO], consts[U_HI], consts[V_HI]
    zero, one, two, three, five, seven = consts[ZERO], consts[ONE], consts[TWO], consts[THREE], consts[FIVE], consts[SEVEN]
    D = dist.shape[1]
    hits = 0
    for b in range(B):
        tx, ty, tz = t[b, 0], t[b, 1], t[b, 2]
        fx, s, cx, fy, cy = K[b, 0, 0], K[b, 0, 1], K[b, 0, 2], K[b, 1, 1], K[b, 1, 2]
        k1 = k2 = p1 = p2 = k3 = zero
        if D > 0:
            k1, k2, p1, p2 = dist[b, 0], dist[b, 1], dist[b, 2], dist[b, 3]
            k3 = dist[b, 4] if D > 4 else zero
        for n in range(N):
            z = rot[b, n, 2] + tz
            if not (z > min_d and z < max_d):
                continue
            if has_mask and not mask[b, n]:
                continue
            x = rot[b, n, 0] + tx
            y = rot[b, n, 1] + ty
            xn = x / z
            yn = y / z
            if D > 0:  # _distort_xy, operation by operation
                r2 = xn * xn + yn * yn
                radial = one + r2 * (k1 + r2 * (k2 + r2 * k3))
                xd = xn * radial + two * p1 * xn * yn + p2 * (r2 + two * xn * xn)
                yd = yn * radial + p1 * (r2 + two * yn * yn) + two * p2 * xn * yn
                if not (one + r2 * (three * k1 + r2 * (five * k2 + r2 * seven * k3))) > zero:
                    continue  # the radial model folds back here
                xn, yn = xd, yd
            u = fx * xn + s * yn + cx
            v = fy * yn + cy
            if not (u >= lo and u < u_hi and v >= lo and v < v_hi):
                continue
            pu = min(max(int(np.rint(u)), 0), W - 1)
            pv = min(max(int(np.rint(v)), 0), H - 1)
            cur = out[b, 2, pv, pu]
            if cur == 0:
                hits += 1
            elif not z < cur:
                continue  # a nearer point, or as near with a lower index, holds the pixel
            out[b, 0, pv, pu] = x
            out[b, 1, pv, pu] = y
            out[b, 2, pv, pu] = z
            out[b, 3, pv, pu] = pts[b, n, 3]
    return hits
