"""The one projection: LiDAR points -> pixels (the camera's model, :mod:`robustcalib.geometry.camera_models`:
pinhole + OpenCV distortion, OpenCV fisheye, Mei unified), z-buffered splatting,
and the 7-channel pseudo-image (paper Sec. 3.2). Used by data preparation, the losses, evaluation, the
classical baseline and every visualisation.

Conventions:

* Pixel coordinates ``(u, v)``: ``u`` to the right, ``v`` down, the **centre** of the top-left pixel at
  ``(0, 0)`` (OpenCV). A point lands in pixel ``(round(u), round(v))``; it is inside the image when
  ``-0.5 <= u < W - 0.5`` and ``-0.5 <= v < H - 0.5``. ``grid_sample(..., align_corners=True)`` uses the
  same convention (see :func:`pixels_to_grid`).
* ``K`` is ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``; ``distortion`` is OpenCV's ``(k1, k2, p1, p2[, k3])``
  applied to the normalised coordinates ``(x/z, y/z)``, exactly as ``cv2.projectPoints``, for the default
  ``model=None`` (pinhole); with ``model="fisheye"`` / ``"mei"`` (or a ``(B,)`` tensor of model codes) it is that
  model's parameter vector (:mod:`~robustcalib.geometry.camera_models`). Every function that projects takes
  ``model``; a :class:`~robustcalib.data.frame.Camera` gives both (``camera.params``, ``camera.model``).
* Camera frame: x right, y down, z forward (depth = z, metres).
* Resizing an image from ``(H, W)`` to ``(H', W')`` scales ``K`` per axis about pixel centres:
  ``fx' = fx * W'/W``, ``cx' = (cx + 0.5) * W'/W - 0.5`` (and likewise for y) -- see :func:`resize_intrinsics`.
  This is the project's resize policy (no crop, aspect ratio may change; the network size is a config value).
"""

from __future__ import annotations

import threading

import numpy as np
import torch
import torch.nn.functional as F

from robustcalib.errors import fail
from robustcalib.geometry.camera_models import _radtan, is_pinhole, model_code, normalized
from robustcalib.geometry.shapes import expect_shapes
from robustcalib.geometry.transforms import transform_points

#: ImageNet statistics used to normalise the RGB channels of the pseudo-image.
RGB_MEAN = (0.485, 0.456, 0.406)
RGB_STD = (0.229, 0.224, 0.225)
#: Channel order of the pseudo-image.
PSEUDO_IMAGE_CHANNELS = ("r", "g", "b", "x", "y", "z", "intensity")


def _check_distortion(where: str, distortion, model=None) -> None:
    """``distortion`` is ``None`` or ``(B, D)`` with ``D`` in {0, 4, 5} (shapes themselves: :func:`expect_shapes`);
    for a fisheye / Mei ``model`` it holds that model's 4 / 5 parameters (5 when ``model`` is a code tensor)."""
    if not is_pinhole(model):
        need = 5 if torch.is_tensor(model) else {1: 4, 2: 5}[model_code(model, where)]
        if distortion is None or distortion.shape[-1] < need:
            raise fail(where, f"camera model {model if isinstance(model, str) else 'codes'} needs {need} "
                              f"parameters, got {None if distortion is None else tuple(distortion.shape)}")
        return
    if distortion is not None and distortion.shape[-1] not in (0, 4, 5):
        raise fail(where, f"distortion must hold 0, 4 or 5 OpenCV coefficients (k1 k2 p1 p2 [k3]), got shape "
                          f"{tuple(distortion.shape)}")


def distort_normalized(xy: torch.Tensor, distortion: torch.Tensor | None):
    """Apply OpenCV distortion to normalised coordinates.

    Args:
        xy: ``(B, N, 2)`` undistorted normalised coordinates ``(x/z, y/z)``.
        distortion: ``(B, D)`` with ``D`` in {0, 4, 5}: ``(k1, k2, p1, p2[, k3])``, or ``None``.

    Returns:
        ``(xy_distorted (B, N, 2), monotonic (B, N) bool)``. ``monotonic`` is False where the radial model
        folds back (``d r_d / d r <= 0``): such points would be projected to a wrong place and must be dropped.
    """
    if distortion is None or distortion.shape[-1] == 0:
        return xy, torch.ones(xy.shape[:-1], dtype=torch.bool, device=xy.device)
    xd, yd, monotonic = _distort_xy(xy[..., 0], xy[..., 1], distortion.to(xy.dtype)[:, None])
    return torch.stack([xd, yd], dim=-1), monotonic


def _distort_xy(x: torch.Tensor, y: torch.Tensor, d: torch.Tensor):
    """:func:`distort_normalized` on columns: ``x, y`` of any shape, ``d (..., D)`` broadcasting against them
    once indexed (``d[..., i]``). Returns ``(xd, yd, monotonic)``; every step elementwise, so a subset of
    points gives the same bits as the whole set. The formula's one home is the camera models' radtan."""
    return _radtan(x, y, d)


def _project_xyz(x: torch.Tensor, y: torch.Tensor, z: torch.Tensor, K: torch.Tensor, distortion: torch.Tensor | None,
                 min_depth: float | None, model=None):
    """:func:`project_points` on columns: camera-frame ``x, y, z`` of one shape, ``K (..., 3, 3)`` and
    ``distortion (..., D)`` broadcasting against them once indexed. Returns ``(u, v, valid)``; elementwise.
    ``min_depth=None``: every point is known to be in front (then ``valid`` is None without distortion).
    ``model``: None / a name / a code, or an int tensor of codes broadcasting like ``distortion[..., 0]``."""
    if min_depth is None:
        valid = None
    else:
        valid = z > min_depth
        z = torch.where(valid, z, torch.ones_like(z))
    if not is_pinhole(model):
        x, y, ok = normalized(x, y, z, distortion, model)
        valid = ok if valid is None else valid & ok
    else:
        x, y = x / z, y / z
    if is_pinhole(model) and distortion is not None and distortion.shape[-1] > 0:
        x, y, monotonic = _distort_xy(x, y, distortion.to(x.dtype))
        valid = monotonic if valid is None else valid & monotonic
    u = K[..., 0, 0] * x + K[..., 0, 1] * y + K[..., 0, 2]
    v = K[..., 1, 1] * y + K[..., 1, 2]
    return u, v, valid


def project_points(points_cam: torch.Tensor, K: torch.Tensor, distortion: torch.Tensor | None = None,
                   min_depth: float = 1e-3, model=None):
    """Project camera-frame points to pixels (differentiable).

    Args:
        points_cam: ``(B, N, 3)`` points in the camera frame (metres).
        K: ``(B, 3, 3)`` intrinsics.
        distortion: ``(B, D)`` OpenCV coefficients or ``None`` (the model's parameters for another ``model``).
        min_depth: points with ``z <= min_depth`` are marked invalid (their ``uv`` is finite but meaningless).
        model: ``None`` (pinhole), ``"pinhole"``, ``"fisheye"``, ``"mei"`` or ``(B,)`` int64 model codes.

    Returns:
        ``uv (B, N, 2)`` pixel coordinates, ``depth (B, N)`` (= z) and ``valid (B, N)`` bool
        (in front of the camera and inside the distortion model's monotonic range; not yet the image bounds).

    >>> K = torch.tensor([[[100.0, 0, 50], [0, 100.0, 25], [0, 0, 1]]])
    >>> uv, z, ok = project_points(torch.tensor([[[1.0, 0.5, 10.0], [0, 0, -1.0]]]), K)
    >>> uv[0, 0].tolist(), z[0].tolist(), ok[0].tolist()
    ([60.0, 30.0], [10.0, -1.0], [True, False])
    """
    expect_shapes("project_points", points_cam=(points_cam, "B,N,3"), K=(K, "B,3,3"), distortion=(distortion, "B,D"))
    _check_distortion("project_points", distortion, model)
    z = points_cam[..., 2]
    K = K.to(points_cam.dtype)[:, None]
    u, v, valid = _project_xyz(points_cam[..., 0], points_cam[..., 1], z, K,
                               None if distortion is None else distortion[:, None], min_depth,
                               model[:, None] if torch.is_tensor(model) else model)
    return torch.stack([u, v], dim=-1), z, valid


def project_lidar(points_lidar: torch.Tensor, T_cam_lidar: torch.Tensor, K: torch.Tensor,
                  distortion: torch.Tensor | None = None, image_size: tuple[int, int] | None = None,
                  max_depth: float = 80.0, min_depth: float = 0.1, point_mask: torch.Tensor | None = None,
                  model=None):
    """LiDAR points -> camera frame -> pixels, with the standard filters (differentiable in ``T_cam_lidar``).

    Args:
        points_lidar: ``(B, N, >=3)`` LiDAR-frame points (extra columns such as intensity are ignored).
        T_cam_lidar: ``(B, 4, 4)`` LiDAR -> camera extrinsic.
        K: ``(B, 3, 3)``; distortion: ``(B, D)`` or ``None``.
        image_size: ``(H, W)``; when given, points outside the image are marked invalid.
        max_depth, min_depth: depth range kept (metres; the paper's / LCCNet's 80 m default).
        point_mask: ``(B, N)`` bool, False for padding points.
        model: the camera model (see :func:`project_points`).

    Returns:
        dict with ``"points_cam" (B, N, 3)``, ``"uv" (B, N, 2)``, ``"depth" (B, N)``, ``"valid" (B, N)`` bool.
    """
    expect_shapes("project_lidar", points_lidar=(points_lidar, "B,N,>=3"), T_cam_lidar=(T_cam_lidar, "B,4,4"),
                  K=(K, "B,3,3"), distortion=(distortion, "B,D"), point_mask=(point_mask, "B,N"))
    _check_distortion("project_lidar", distortion, model)
    points_cam = transform_points(T_cam_lidar.to(points_lidar.dtype), points_lidar[..., :3])
    uv, depth, valid = project_points(points_cam, K, distortion, min_depth=min_depth, model=model)
    valid = valid & (depth < max_depth)
    if image_size is not None:
        valid = valid & inside_image(uv, image_size)
    if point_mask is not None:
        valid = valid & point_mask
    return {"points_cam": points_cam, "uv": uv, "depth": depth, "valid": valid}


def inside_image(uv: torch.Tensor, image_size: tuple[int, int]) -> torch.Tensor:
    """``(B, N)`` bool: pixel coordinates ``(B, N, 2)`` that fall in an ``(H, W)`` image (pixel-centre convention)."""
    return _inside(uv[..., 0], uv[..., 1], image_size)


def _inside(u: torch.Tensor, v: torch.Tensor, image_size: tuple[int, int]) -> torch.Tensor:
    H, W = image_size
    return (u >= -0.5) & (u < W - 0.5) & (v >= -0.5) & (v < H - 0.5)


def pixels_to_grid(uv: torch.Tensor, image_size: tuple[int, int]) -> torch.Tensor:
    """Pixel coordinates ``(B, N, 2)`` -> ``grid_sample`` grid ``(B, N, 1, 2)`` in [-1, 1] (``align_corners=True``)."""
    H, W = image_size
    gx = uv[..., 0] * (2.0 / max(W - 1, 1)) - 1.0
    gy = uv[..., 1] * (2.0 / max(H - 1, 1)) - 1.0
    return torch.stack([gx, gy], dim=-1).unsqueeze(2)


def sample_at_pixels(image: torch.Tensor, uv: torch.Tensor, mode: str = "bilinear",
                     padding_mode: str = "zeros") -> torch.Tensor:
    """Bilinearly sample ``image (B, C, H, W)`` at ``uv (B, N, 2)`` -> ``(B, N, C)``; differentiable in ``uv``.

    Positions outside the image read zeros (``padding_mode="zeros"``; callers mask them out) or the nearest
    border pixel (``"border"``).
    """
    expect_shapes("sample_at_pixels", image=(image, "B,C,H,W"), uv=(uv, "B,N,2"))
    grid = pixels_to_grid(uv.to(image.dtype), image.shape[-2:])
    out = F.grid_sample(image, grid, mode=mode, padding_mode=padding_mode, align_corners=True)
    return out.squeeze(-1).transpose(1, 2)


def zbuffer_splat(uv: torch.Tensor, depth: torch.Tensor, values: torch.Tensor, valid: torch.Tensor,
                  image_size: tuple[int, int]):
    """Write per-point values into an image; where several points land in one pixel, **the nearest wins**.

    Deterministic: ties in depth go to the lower point index. Not differentiable in ``uv`` (it rounds).

    Args:
        uv: ``(B, N, 2)`` pixel coordinates; depth: ``(B, N)`` positive depths.
        values: ``(B, N, C)`` values to write; valid: ``(B, N)`` bool (points to consider; must be inside).
        image_size: ``(H, W)``.

    Returns:
        ``image (B, C, H, W)`` (zeros where no point landed) and ``hit (B, H, W)`` bool.

    >>> uv = torch.tensor([[[1.0, 0.0], [1.2, 0.1], [0.0, 0.0]]])
    >>> img, hit = zbuffer_splat(uv, torch.tensor([[5.0, 2.0, 3.0]]), torch.tensor([[[1.0], [2.0], [3.0]]]),
    ...                          torch.ones(1, 3, dtype=torch.bool), (1, 2))
    >>> img[0, 0].tolist(), hit[0].tolist()
    ([[3.0, 2.0]], [[True, True]])
    """
    expect_shapes("zbuffer_splat", uv=(uv, "B,N,2"), depth=(depth, "B,N"), values=(values, "B,N,C"), valid=(valid, "B,N"))
    B = depth.shape[0]
    H, W = image_size
    C = values.shape[-1]
    b_idx, pix, n_idx = zbuffer_winners(uv, depth, valid, image_size)
    img = torch.zeros(B, H * W, C, dtype=values.dtype, device=values.device)
    img[b_idx, pix] = values[b_idx, n_idx]
    hit = torch.zeros(B, H * W, dtype=torch.bool, device=uv.device)
    hit[b_idx, pix] = True
    return img.view(B, H, W, C).permute(0, 3, 1, 2), hit.view(B, H, W)


def zbuffer_winners(uv: torch.Tensor, depth: torch.Tensor, valid: torch.Tensor, image_size: tuple[int, int]):
    """The nearest point per pixel: ``(batch index, flat pixel index v * W + u, point index)``, each ``(M,)``
    int64, one entry per hit pixel (ties in depth go to the lower point index). See :func:`zbuffer_splat`."""
    B, N = depth.shape
    H, W = image_size
    idx = flat_nonzero(valid.reshape(-1))  # flat b * N + n: index_select beats 2-D fancy indexing
    b_idx, n_idx = idx // N, idx % N
    flat = _flat_pixels(uv.detach().reshape(-1, 2).index_select(0, idx), b_idx, image_size)
    won = _nearest_wins(flat, depth.detach().reshape(-1).index_select(0, idx), n_idx, B * H * W)
    return b_idx[won], flat[won] % (H * W), n_idx[won]


def flat_nonzero(mask: torch.Tensor) -> torch.Tensor:
    """Ascending int64 indices of the True entries of a 1-D bool tensor (``mask.nonzero()``, but on the CPU
    through numpy, which is ~4x faster than torch's nonzero here; on CUDA torch's own)."""
    if mask.device.type == "cpu":
        return torch.from_numpy(np.flatnonzero(mask.numpy()))
    return mask.nonzero(as_tuple=True)[0]


def _select(mask: torch.Tensor | None, *ranges) -> torch.Tensor:
    """Ascending flat indices where ``mask`` (or all, if None) and every ``(x, lo, hi[, closed_lo])`` holds:
    ``lo < x < hi`` (``lo <= x < hi`` when ``closed_lo``). On the CPU the comparisons run in numpy (the same
    float32 comparisons; torch's bool-output kernels are several times slower here), on CUDA in torch."""
    cpu = all(r[0].device.type == "cpu" for r in ranges)
    keep = None if mask is None else (mask.reshape(-1).numpy() if cpu else mask.reshape(-1))
    for x, lo, hi, *closed in ranges:
        x = x.detach().reshape(-1)
        x = x.numpy() if cpu else x
        k = ((x >= lo) if closed and closed[0] else (x > lo)) & (x < hi)
        keep = k if keep is None else keep & k
    return torch.from_numpy(np.flatnonzero(keep)) if cpu else keep.nonzero(as_tuple=True)[0]


def _flat_pixels(uv: torch.Tensor, b_idx: torch.Tensor | None, image_size: tuple[int, int]) -> torch.Tensor:
    """``(M, 2)`` pixel coordinates (inside the image) of batch ``b_idx (M,)`` (``None``: all 0) -> flat
    ``(b * H + v) * W + u``."""
    H, W = image_size
    px = torch.round(uv).long()
    v = px[:, 1].clamp_(0, H - 1)
    return (v if b_idx is None else b_idx * H + v) * W + px[:, 0].clamp_(0, W - 1)


def _nearest_wins(flat: torch.Tensor, depth: torch.Tensor, n_idx: torch.Tensor, n_pixels: int) -> torch.Tensor:
    """Positions (into the ``M`` candidates) of the nearest point of each pixel, ties to the lower ``n_idx``.

    Args: ``flat (M,)`` int64 pixel of each candidate in ``[0, n_pixels)``, ``depth (M,)`` positive depths,
    ``n_idx (M,)`` int64 point index (< 2**31). One int64 key per point: the float32 bit pattern of a positive
    depth orders like the depth itself, so ``(depth bits << 32 | point index)`` reduced with ``amin`` picks the
    nearest point (then the lowest index) in a single scatter; keys are unique, so one winner per pixel.
    """
    depth_bits = depth.float().clamp_min(0).view(torch.int32).long()
    key = (depth_bits << 32) | n_idx
    best = _scratch_keys(n_pixels, flat.device)
    try:
        best.scatter_reduce_(0, flat, key, reduce="amin", include_self=True)
        won = flat_nonzero(best.index_select(0, flat) == key)
        best.index_fill_(0, flat, _EMPTY)  # back to all-empty: only the touched pixels
    except BaseException:
        _SCRATCH.keys = None  # never reuse a buffer left half-written
        raise
    return won


_EMPTY = torch.iinfo(torch.int64).max
_SCRATCH = threading.local()


def _scratch_keys(n: int, device) -> torch.Tensor:
    """A per-thread ``(n,)`` int64 buffer of ``_EMPTY``, reused across calls: filling a full-size z-buffer
    afresh each call (and faulting its pages in) cost more than the rest of the z-buffer."""
    buf = getattr(_SCRATCH, "keys", None)
    if buf is None or buf.device != torch.device(device) or buf.numel() < n:
        buf = torch.full((n,), _EMPTY, dtype=torch.int64, device=device)
        _SCRATCH.keys = buf
    return buf[:n]


def normalize_rgb(rgb: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
    """``(B, 3, H, W)`` RGB in [0, 1] -> ImageNet-normalised (written into ``out`` when given)."""
    mean = torch.tensor(RGB_MEAN, dtype=rgb.dtype, device=rgb.device).view(1, 3, 1, 1)
    std = torch.tensor(RGB_STD, dtype=rgb.dtype, device=rgb.device).view(1, 3, 1, 1)
    if out is None:
        return (rgb - mean) / std
    return torch.sub(rgb, mean, out=out).div_(std)  # two passes, no temporary (same bits as (rgb - mean) / std)


def build_pseudo_image(rgb: torch.Tensor, points: torch.Tensor, T_cam_lidar: torch.Tensor, K: torch.Tensor,
                       distortion: torch.Tensor | None = None, point_mask: torch.Tensor | None = None,
                       max_depth: float = 80.0, min_depth: float = 0.1, model=None) -> torch.Tensor:
    """The paper's N = 7 channel pseudo-image: normalised RGB + camera-frame x, y, z + intensity.

    Points are projected with ``T_cam_lidar`` (the *initial*, possibly wrong, extrinsic at run time) at the
    resolution of ``rgb`` (``K`` must already match it, see :func:`resize_intrinsics`) and z-buffered
    (nearest point wins, ties to the lower point index). Pixels without a point hold 0 in the four LiDAR
    channels. The result is exactly that of :func:`project_lidar` + :func:`zbuffer_splat` (``tests/
    test_projection.py`` checks it against that reference), computed faster: see :func:`lidar_channels`; on the
    CPU the RGB normalisation and the zero fill of the LiDAR channels are one pass (:func:`_fill_cpu`) and the
    LiDAR channels one more (:func:`_splat_cpu`).

    Args:
        rgb: ``(B, 3, H, W)`` float in [0, 1].
        points: ``(B, N, 4)`` LiDAR-frame ``x, y, z`` (m) and intensity in [0, 1].
        T_cam_lidar: ``(B, 4, 4)``; K: ``(B, 3, 3)``; distortion: ``(B, D)`` or ``None``.
        point_mask: ``(B, N)`` bool, False for padding.
        model: the camera model (see :func:`project_points`).

    Returns:
        ``(B, 7, H, W)`` with channels :data:`PSEUDO_IMAGE_CHANNELS` (x, y, z in metres, intensity in [0, 1]).
    """
    expect_shapes("build_pseudo_image", rgb=(rgb, "B,3,H,W"), points=(points, "B,N,>=4"),
                  T_cam_lidar=(T_cam_lidar, "B,4,4"), K=(K, "B,3,3"), point_mask=(point_mask, "B,N"))
    B, _, H, W = rgb.shape
    out = torch.empty(B, 7, H, W, dtype=rgb.dtype, device=rgb.device)
    zeroed = _fill_cpu(rgb, out)
    if not zeroed:
        normalize_rgb(rgb, out=out[:, :3])
    lidar_channels(points, T_cam_lidar, K, distortion, point_mask, max_depth, min_depth, out=out[:, 3:],
                   zeroed=zeroed, model=model)
    return out


def _fill_cpu(rgb: torch.Tensor, out: torch.Tensor) -> bool:
    """On the CPU, for float32/float64 ``rgb``: ``out[:, :3] = (rgb - mean) / std`` and ``out[:, 3:] = 0`` in one
    pass over memory (a numba loop: the same two IEEE operations per value as :func:`normalize_rgb`, so the same
    bits), instead of a zero fill plus two passes. Returns False (nothing written) elsewhere."""
    if rgb.device.type != "cpu" or rgb.dtype not in (torch.float32, torch.float64) or rgb.requires_grad:
        return False
    from robustcalib.geometry._fill import fill_pseudo_image

    dt = rgb.dtype
    mean = torch.tensor(RGB_MEAN, dtype=dt).numpy()
    std = torch.tensor(RGB_STD, dtype=dt).numpy()
    fill_pseudo_image(rgb.detach().numpy(), mean, std, out.numpy())
    return True


def lidar_channels(points: torch.Tensor, T_cam_lidar: torch.Tensor, K: torch.Tensor,
                   distortion: torch.Tensor | None = None, point_mask: torch.Tensor | None = None,
                   max_depth: float = 80.0, min_depth: float = 0.1, image_size: tuple[int, int] | None = None,
                   out: torch.Tensor | None = None, zeroed: bool = False, model=None) -> torch.Tensor:
    """The four LiDAR channels of :func:`build_pseudo_image` (camera-frame x, y, z, intensity), ``(B, 4, H, W)``,
    written into ``out`` when given (its ``(H, W)``; else ``image_size`` is needed; ``zeroed=True``: the caller
    has already zeroed ``out``). The RGB channels do not
    depend on the extrinsic: callers that rebuild the LiDAR channels (training, iterations) normalise once.

    Same result as :func:`project_lidar` + nearest-wins, bit for bit, but only the points that can land in the
    image are projected and splatted: the rotation runs on every point (the same matmul as
    :func:`~robustcalib.geometry.transforms.transform_points`, whose ``+ t`` is elementwise and so is applied
    per column afterwards with identical bits), the depth test picks the points in front, the rest of
    :func:`project_points` runs on those only (every step elementwise: identical bits on a subset), the image
    bounds pick the candidates (~15 % of a 360-degree scan), one ``scatter_reduce(amin)`` resolves the
    z-buffer and only the winners' pixels are written. All batch items at once, on any device.

    On the CPU without autograd everything after the rotation is one numba pass instead (:func:`_splat_cpu`:
    the same operations in the same order, the z-buffer kept in ``out``'s own z channel; timed by
    ``benchmarks/bench_projection.py``); ``tests/test_zbuffer_kernel.py`` checks the two agree bit
    for bit, including points next to pixel borders and at the depth limits. A fisheye or Mei ``model`` takes
    the torch path.
    """
    B, N = points.shape[:2]
    if out is None:
        if image_size is None:
            raise ValueError("lidar_channels needs out or image_size")
        out = torch.empty(B, 4, *image_size, dtype=points.dtype, device=points.device)
    H, W = out.shape[-2:]
    if not zeroed:
        out.zero_()
    if N == 0:
        return out
    T = T_cam_lidar.to(points.dtype)
    rotated = points[..., :3] @ T[..., :3, :3].transpose(-1, -2)  # transform_points before its "+ t"
    if is_pinhole(model):
        model = None
    elif distortion is None or not torch.is_tensor(model):
        _check_distortion("lidar_channels", distortion, model)
    if model is None and _splat_cpu(rotated, points, T, K, distortion, point_mask, max_depth, min_depth, out):
        return out
    t = T[:, :3, 3]
    z = rotated[..., 2] + t[:, 2:3]
    idx = _select(point_mask, (z, min_depth, max_depth))  # (M,) flat b * N + n, in front and in range
    xy = rotated.reshape(-1, 3).index_select(0, idx)  # one row gather (x, y; z is already complete)
    x, y = xy[:, 0], xy[:, 1]
    z = z.reshape(-1).index_select(0, idx)
    if B == 1:  # K, t and the distortion broadcast: nothing to gather
        b_idx, Kp, dp = None, K[0], None if distortion is None else distortion[0]
        mp = model[0] if torch.is_tensor(model) else model
        x, y = x + t[0, 0], y + t[0, 1]  # = transform_points(...)[..., i]: the same additions, the same bits
    else:  # each point with its item's K, t and distortion
        b_idx = idx // N
        Kp = K.index_select(0, b_idx)
        dp = None if distortion is None else distortion.index_select(0, b_idx)
        mp = model.index_select(0, b_idx) if torch.is_tensor(model) else model
        x, y = x + t[:, 0].index_select(0, b_idx), y + t[:, 1].index_select(0, b_idx)
    u, v, ok = _project_xyz(x, y, z, Kp.to(points.dtype), dp, None, mp)  # in front: selected above
    sel = _select(ok, (u, -0.5, W - 0.5, True), (v, -0.5, H - 0.5, True))
    values = torch.stack([x, y, z, u, v])  # (5, M): one gather per selection instead of one per column
    if sel.numel() < idx.numel():  # (often none is dropped: a scan cropped to the camera's view)
        idx, values = idx.index_select(0, sel), values.index_select(1, sel)
        b_idx = None if b_idx is None else b_idx.index_select(0, sel)
    u, v = values[3].detach(), values[4].detach()
    pix = torch.round(v).long().clamp_(0, H - 1) * W + torch.round(u).long().clamp_(0, W - 1)
    flat = pix if b_idx is None else b_idx * (H * W) + pix
    won = _nearest_wins(flat, values[2].detach(), idx if B == 1 else idx % N, B * H * W)
    intensity = points.reshape(B * N, -1)[:, 3].index_select(0, idx.index_select(0, won))
    values = torch.cat([values[:3].index_select(1, won), intensity[None]]).to(out.dtype)  # (4, M)
    flat = flat.index_select(0, won)
    if B == 1:  # only the hit pixels are written: one indexed copy for the four channels
        out[0].view(4, H * W).index_copy_(1, flat, values)
    else:
        for c in range(4):
            out[:, c].view(B, H * W).index_put_((flat // (H * W), flat % (H * W)), values[c])
    return out


def _splat_cpu(rotated, points, T, K, distortion, point_mask, max_depth, min_depth, out) -> bool:
    """On the CPU, without autograd: the rest of :func:`lidar_channels` in one numba pass over the points
    (:func:`robustcalib.geometry._zbuffer.splat_lidar_channels`: the same operations, so the same bits, and the
    z-buffer kept in ``out``'s zeroed z channel). Returns False (nothing written) where that does not apply: other
    devices, gradients, half precision, an ``out`` narrower than the points (its z channel must order like the
    depth), ``min_depth < 0`` (0 must mean "no point"), or inputs whose shapes the torch path rejects."""
    B, N = points.shape[:2]
    given = [x for x in (points, T, K, distortion, point_mask, out) if x is not None]
    if any(x.device.type != "cpu" for x in given) or (torch.is_grad_enabled() and any(x.requires_grad for x in given)):
        return False
    if points.dtype not in (torch.float32, torch.float64) or out.dtype not in (points.dtype, torch.float64):
        return False
    if not min_depth >= 0 or points.shape[-1] < 4 or tuple(K.shape) != (B, 3, 3) or tuple(T.shape) != (B, 4, 4):
        return False
    if distortion is not None and (distortion.dim() != 2 or distortion.shape[0] != B or distortion.shape[1] not in (0, 4, 5)):
        return False
    if point_mask is not None and (tuple(point_mask.shape) != (B, N) or point_mask.dtype != torch.bool):
        return False
    from robustcalib.geometry._zbuffer import make_consts, splat_lidar_channels

    dt = points.dtype
    np_dt = np.float32 if dt == torch.float32 else np.float64
    H, W = out.shape[-2:]
    dist = np.zeros((B, 0), np_dt) if distortion is None else distortion.detach().to(dt).numpy()
    mask = np.zeros((1, 1), np.bool_) if point_mask is None else point_mask.numpy()
    splat_lidar_channels(rotated.detach().numpy(), T.detach()[:, :3, 3].numpy(), points.detach().numpy(), mask,
                         point_mask is not None, K.detach().to(dt).numpy(), dist,
                         make_consts(np_dt, min_depth, max_depth, H, W), out.detach().numpy())
    return True


def resize_intrinsics(K: torch.Tensor, src_size: tuple[int, int], dst_size: tuple[int, int]) -> torch.Tensor:
    """Scale intrinsics ``(..., 3, 3)`` for an image resized from ``src_size`` to ``dst_size`` (both ``(H, W)``).

    >>> resize_intrinsics(torch.tensor([[100.0, 0, 49.5], [0, 100.0, 24.5], [0, 0, 1]]), (50, 100), (25, 50))
    tensor([[50.0000,  0.0000, 24.5000],
            [ 0.0000, 50.0000, 12.0000],
            [ 0.0000,  0.0000,  1.0000]])
    """
    expect_shapes("resize_intrinsics", K=(K, "...,3,3"))
    sy = dst_size[0] / src_size[0]
    sx = dst_size[1] / src_size[1]
    out = K.clone()
    out[..., 0, 0] = K[..., 0, 0] * sx
    out[..., 0, 1] = K[..., 0, 1] * sx
    out[..., 0, 2] = (K[..., 0, 2] + 0.5) * sx - 0.5
    out[..., 1, 1] = K[..., 1, 1] * sy
    out[..., 1, 2] = (K[..., 1, 2] + 0.5) * sy - 0.5
    return out


def resize_image(rgb: torch.Tensor, dst_size: tuple[int, int]) -> torch.Tensor:
    """Resize ``(B, 3, H, W)`` to ``dst_size`` (bilinear, antialiased; matches :func:`resize_intrinsics`)."""
    if tuple(rgb.shape[-2:]) == tuple(dst_size):
        return rgb
    return F.interpolate(rgb, size=dst_size, mode="bilinear", align_corners=False, antialias=True)
