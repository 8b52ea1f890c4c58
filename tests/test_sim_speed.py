"""The simulator's speed-ups keep its output: the compiled value noise gives the bits of the former numpy
version, and a frame rendered with numpy's BLAS on one thread equals one rendered with its default threads."""

from __future__ import annotations

import numpy as np
import pytest

from robustcalib.sim.materials import _lattice, value_noise
from robustcalib.sim.source import SimulatedSource


def numpy_value_noise(p, scale, seed):
    """The former vectorised implementation (the reference)."""
    perm, values = _lattice(int(seed))
    q = p.astype(np.float32) * np.asarray(scale, np.float32).reshape(-1, 1)
    base = np.floor(q)
    f = q - base
    f = f * f * (3 - 2 * f)
    b = base.astype(np.int64) & 255
    x0, y0, z0 = b[:, 0], b[:, 1], b[:, 2]
    px = (perm[x0], perm[x0 + 1])
    yz = []
    for dx in (0, 1):
        c = [(values[perm[perm[px[dx] + y0 + dy] + z0]], values[perm[perm[px[dx] + y0 + dy] + z0 + 1]]) for dy in (0, 1)]
        lo, hi = (a + (e - a) * f[:, 2] for a, e in c)
        yz.append(lo + (hi - lo) * f[:, 1])
    return (yz[0] + (yz[1] - yz[0]) * f[:, 0]).astype(np.float32)


def test_value_noise_matches_the_numpy_reference_bit_for_bit():
    rng = np.random.default_rng(0)
    for dtype in (np.float32, np.float64):
        p = rng.normal(0, 60, (5000, 3)).astype(dtype)
        p[:10] = rng.integers(-3, 3, (10, 3))  # lattice corners: f = 0 exactly
        for scale in (3.0, rng.uniform(0.2, 12, 5000).astype(np.float32), rng.uniform(0.2, 12, 5000)):
            ours, ref = value_noise(p, scale, 5), numpy_value_noise(p, scale, 5)
            assert ours.dtype == np.float32 and np.array_equal(ours, ref)
    assert value_noise(np.zeros((0, 3)), 1.0, 5).shape == (0,)
    assert not np.array_equal(value_noise(p, 3.0, 5), value_noise(p, 3.0, 6))  # the seed matters
    with pytest.raises(ValueError, match="one value per point"):
        value_noise(p, np.ones(7), 5)


def test_frame_is_the_same_with_blas_threads_limited():
    """Rendering (inside one_blas_thread) vs the same calls with the BLAS threads the process had."""
    from threadpoolctl import threadpool_limits

    import robustcalib.sim.source as source

    a = SimulatedSource(seed=3, n_frames=2, render_scale=0.08, frames_per_scene=2)[1]
    orig = source.one_blas_thread
    try:
        source.one_blas_thread = lambda: threadpool_limits(limits=2, user_api="blas")
        b = SimulatedSource(seed=3, n_frames=2, render_scale=0.08, frames_per_scene=2)[1]
    finally:
        source.one_blas_thread = orig
    assert np.array_equal(a.points, b.points) and len(a.points) > 100
    assert all(np.array_equal(a.images[k], b.images[k]) for k in a.images)
