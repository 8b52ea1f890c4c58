"""Numba kernel of :func:`robustcalib.geometry.projection.build_pseudo_image` on the CPU (imported on first use,
so that importing the projection does not import numba)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def fill_pseudo_image(rgb, mean, std, out):
    """``out (B, 7, H, W)`` <- ImageNet-normalised ``rgb (B, 3, H, W)`` in channels 0-2 (``(x - mean) / std``:
    one subtraction, one division, as torch does them) and 0 in channels 3-6, row by row (one pass)."""
    B, _, H, W = rgb.shape
    zero = np.zeros(1, out.dtype)[0]
    for b in range(B):
        for c in range(3):
            m, s = mean[c], std[c]
            for i in range(H):
                src, dst = rgb[b, c, i], out[b, c, i]
                for j in range(W):
                    dst[j] = (src[j] - m) / s
        for c in range(3, out.shape[1]):
            for i in range(H):
                dst = out[b, c, i]
                for j in range(W):
                    dst[j] = zero
