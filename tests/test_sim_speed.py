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


def former_box_triangles(lo, hi, taper=(0.0, 0.0)):
    """The former per-corner implementation of :func:`box_triangles` (the reference)."""
    lo, hi = np.asarray(lo, np.float32), np.asarray(hi, np.float32)
    c = np.array([[lo[0] if i & 1 == 0 else hi[0], lo[1] if i & 2 == 0 else hi[1], lo[2] if i & 4 == 0 else hi[2]]
                  for i in range(8)], np.float32)
    for i in range(4, 8):
        c[i, 0] += taper[0] if i & 1 == 0 else -taper[0]
        c[i, 1] += taper[1] if i & 2 == 0 else -taper[1]
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    return np.array([[c[a], c[b], c[cc]] for q in quads for a, b, cc in ((q[0], q[1], q[2]), (q[0], q[2], q[3]))])


def test_box_triangles_match_the_former_loop_bit_for_bit():
    """Python-float and numpy-float64 tapers (float32 vs float64 additions), zero tapers on -0.0 corners."""
    from robustcalib.sim.scene import box_triangles

    rng = np.random.default_rng(0)
    for i in range(600):
        lo = rng.normal(0, 50, 3)
        hi = lo + rng.uniform(0, 5, 3)
        lo = tuple(float(v) for v in lo) if i % 3 == 0 else lo
        taper = (0.0, 0.0) if i % 2 else (rng.uniform(0.3, 0.6), rng.uniform(0.15, 0.3))  # Python floats
        taper = tuple(np.float64(v) for v in taper) if i % 4 == 0 else taper
        lo = (lo[0], -0.0, 0) if i % 7 == 0 else lo
        ours, ref = box_triangles(lo, hi, taper), former_box_triangles(lo, hi, taper)
        assert ours.dtype == ref.dtype == np.float32 and ours.shape == (12, 3, 3) and ours.tobytes() == ref.tobytes()


def test_mesh_builder_expands_parts_like_per_part_arrays():
    from robustcalib.sim.materials import INDEX
    from robustcalib.sim.scene import MeshBuilder

    mb = MeshBuilder()
    mb.box((0, 0, 0), (1, 2, 3), "brick", (0.5, 0.6, 0.7))
    mb.add_arrays(np.ones((2, 3, 3)), np.array([INDEX["tyre"], INDEX["plate"]]), np.full((2, 3), 0.25))
    mb.cylinder((0, 0, 0), 0.2, 2.0, "metal_pole", sides=4)
    tris, mats, tints = mb.arrays()
    assert tris.shape == (26, 3, 3) and mats.dtype == np.int32 and tints.dtype == np.float32
    assert (mats[:12] == INDEX["brick"]).all() and np.allclose(tints[:12], [0.5, 0.6, 0.7])
    assert mats[12:14].tolist() == [INDEX["tyre"], INDEX["plate"]] and (tints[12:14] == 0.25).all()
    assert (mats[14:] == INDEX["metal_pole"]).all() and (tints[14:] == 1.0).all()


def test_lidar_surface_kernel_matches_the_numpy_path():
    """The compiled ``surface_at(..., "lidar")`` against the numpy code (``sensor="both"``) on road points near
    the lane markings, brick walls (mortar) and every other material of a generated street."""
    from robustcalib.sim.materials import INDEX, surface_at
    from robustcalib.sim.scene import generate_scene

    rng = np.random.default_rng(1)
    sc = generate_scene(4)
    n = 40_000
    tri = rng.integers(0, len(sc.mats), n)
    p = sc.tris[tri].mean(1).astype(np.float64) + rng.normal(0, 0.3, (n, 3))
    road = slice(0, n // 2)
    p[road, 0] = rng.uniform(-80, 200, n // 2)
    p[road, 1] = rng.uniform(-sc.road["half_width"] - 1, sc.road["half_width"] + 1, n // 2)
    p[road, 2] = 0.0
    mat = sc.mats[tri].copy()
    mat[road] = INDEX["asphalt"]
    mat[n // 2: n // 2 + 5000] = INDEX["brick"]
    p[:40, 0] = -(np.arange(40) * 0.075)  # exact multiples: the signed zeros of np.mod
    ref = surface_at(mat, p, np.ones((n, 3), np.float32), sc.road, sc.seed, "both")
    ours = surface_at(mat, p, None, sc.road, sc.seed, "lidar")
    assert set(ours) == {"retro", "glass_dropout", "reflectivity"}
    for k in ours:
        assert ours[k].dtype == ref[k].dtype and np.array_equal(ours[k], ref[k]), k
    assert (ours["reflectivity"][road] > 0.6).sum() > 100  # lane paint was resolved on the road


def test_compiled_sweep_matches_the_numpy_sweep():
    """``scan`` with its compiled returns vs its numpy code: same points, rings and images, bit for bit."""
    import robustcalib.sim.lidar as lidar

    def render(fast, rig):
        lidar.FAST = fast
        try:
            return SimulatedSource(seed=6, n_frames=2, render_scale=0.06, frames_per_scene=2, rig=rig)[1]
        finally:
            lidar.FAST = True
    for rig in ("kitti", "random"):
        a, b = render(False, rig), render(True, rig)
        assert len(a.points) > 10_000 and a.points.tobytes() == b.points.tobytes() and a.points.dtype == b.points.dtype
        assert a.extras["ring"].tobytes() == b.extras["ring"].tobytes() and a.extras["ring"].dtype == np.int16


def test_ray_normals_same_on_every_row_or_on_the_hits():
    """RayCaster.intersect's two normal paths (mostly hits: every row then masked; else the gathered hits)."""
    from robustcalib.sim.raycast import RayCaster, _face_origin
    from robustcalib.sim.scene import generate_scene

    sc = generate_scene(2)
    caster = RayCaster(sc.tris)
    rng = np.random.default_rng(3)
    d = np.column_stack([rng.uniform(-1, 1, 20_000), rng.uniform(-1, 1, 20_000), rng.uniform(-0.6, 0.1, 20_000)])
    o = np.array([0.0, -1.5, 1.7], np.float32)
    for dz in (0.0, 2.0):  # mostly down (hits) / mostly up (misses)
        res = caster.intersect(o, (d + [0, 0, dz]).astype(np.float32))
        raw = caster._scene.run(np.ascontiguousarray(np.broadcast_to(o, d.shape), np.float32),
                                (d + [0, 0, dz]).astype(np.float32), output=1)
        hit = raw["geomID"] >= 0
        nh = raw["Ng"][hit]
        _face_origin(nh, (d + [0, 0, dz]).astype(np.float32)[hit])
        assert np.array_equal(res["hit"], hit) and res["normal"][hit].tobytes() == nh.tobytes()
        assert (res["normal"][~hit] == 0).all() and (dz == 0.0) == (hit.mean() > 0.5)


def test_camera_surface_kernel_matches_the_numpy_path():
    """The compiled ``surface_at(..., "camera")`` against the numpy code (``sensor="both"``): paint and its
    tint, brick with and without mortar in the call, tile joints, stripes (numpy's sine), fading detail."""
    from robustcalib.sim.materials import INDEX, surface_at
    from robustcalib.sim.scene import generate_scene

    rng = np.random.default_rng(2)
    sc = generate_scene(5)
    n = 30_000
    tri = rng.integers(0, len(sc.mats), n)
    p = sc.tris[tri].mean(1).astype(np.float64) + rng.normal(0, 0.3, (n, 3))
    p[: n // 3, 0] = rng.uniform(-80, 200, n // 3)
    p[: n // 3, 1] = rng.uniform(-sc.road["half_width"] - 1, sc.road["half_width"] + 1, n // 3)
    p[: n // 3, 2] = 0.0
    mat = sc.mats[tri].copy()
    mat[: n // 3] = INDEX["asphalt"]
    for j, name in enumerate(("brick", "sidewalk", "wood_door", "poster", "bark")):
        mat[n // 3 + j * 2000: n // 3 + (j + 1) * 2000] = INDEX[name]
    tint = rng.uniform(0.7, 1.3, (n, 3)).astype(np.float32)
    fp = np.exp(rng.uniform(np.log(1e-5), np.log(0.5), n))  # from sharp texture to fully faded
    brick_only = np.full(200, INDEX["brick"])
    p_brick = np.column_stack([0.1 + 0.25 * rng.integers(0, 9, 200), np.full(200, 0.02),
                               0.03 + 0.075 * rng.integers(0, 30, 200)])  # off every mortar line
    for m, q, tn, f in ((mat, p, tint, fp), (brick_only, p_brick, tint[:200], fp[:200])):
        ref = surface_at(m, q, tn, sc.road, sc.seed, "both", f)
        ours = surface_at(m, q, tn, sc.road, sc.seed, "camera", f)
        assert set(ours) == {"retro", "glass_dropout", "albedo"}
        for k in ours:
            assert ours[k].dtype == ref[k].dtype and np.array_equal(ours[k], ref[k]), k


def test_layered_caster_box_culling_changes_no_ray():
    """The moving cars' layer cast only on the rays through a car's box gives every ray's result of casting all."""
    from robustcalib.sim.lidar import hdl64
    from robustcalib.sim.raycast import LayeredCaster, RayCaster
    from robustcalib.sim.scene import generate_scene

    sc = generate_scene(7)
    static = RayCaster(sc.tris)
    cars = sc.triangles_at(1.0, static=False)[0]
    culled = RayCaster(cars, groups=[len(m.tris) for m in sc.movers])
    d = hdl64(0.5).directions()[0].astype(np.float32)
    o = np.array([5.0, -1.5, 1.73], np.float32)
    a = LayeredCaster([static, RayCaster(cars)]).intersect(o, d)
    b = LayeredCaster([static, culled]).intersect(o, d)
    n_cars = (a["triangle"] >= static.n_triangles).sum()
    assert culled.boxes.shape == (len(sc.movers), 2, 3) and n_cars > 20
    assert all(a[k].tobytes() == b[k].tobytes() for k in a)
    with pytest.raises(ValueError, match="groups cover"):
        RayCaster(cars, groups=[1])
