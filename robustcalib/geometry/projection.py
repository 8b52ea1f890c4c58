"""The one projection: LiDAR points -> pixels (pinhole + optional OpenCV distortion), z-buffered splatting,
and the 7-channel pseudo-image (paper Sec. 3.2). Used by data preparation, the losses, evaluation, the
classical baseline and every visualisation.

Conventions:

* Pixel coordinates ``(u, v)``: ``u`` to the right, ``v`` down, the **centre** of the top-left pixel at
  ``(0, 0)`` (OpenCV). A point lands in pixel ``(round(u), round(v))``; it is inside the image when
  ``-0.5 <= u < W - 0.5`` and ``-0.5 <= v < H - 0.5``. ``grid_sample(..., align_corners=True)`` uses the
  same convention (see :func:`pixels_to_grid`).
* ``K`` is ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``; ``distortion`` is OpenCV's ``(k1, k2, p1, p2[, k3])``
  applied to the normalised coordinates ``(x/z, y/z)``, exactly as ``cv2.projectPoints``.
* Camera frame: x right, y down, z forward (depth = z, metres).
* Resizing an image from ``(H, W)`` to ``(H', W')`` scales ``K`` per axis about pixel centres:
  ``fx' = fx * W'/W``, ``cx' = (cx + 0.5) * W'/W - 0.5`` (and likewise for y) -- see :func:`resize_intrinsics`.
  This is the project's resize policy (no crop, aspect ratio may change; the network size is a config value).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from robustcalib.errors import fail
from robustcalib.geometry.shapes import expect_shapes
from robustcalib.geometry.transforms import transform_points

#: ImageNet statistics used to normalise the RGB channels of the pseudo-image.
RGB_MEAN = (0.485, 0.456, 0.406)
RGB_STD = (0.229, 0.224, 0.225)
#: Channel order of the pseudo-image.
PSEUDO_IMAGE_CHANNELS = ("r", "g", "b", "x", "y", "z", "intensity")


def _check_distortion(where: str, distortion) -> None:
    """``distortion`` is ``None`` or ``(B, D)`` with ``D`` in {0, 4, 5} (shapes themselves: :func:`expect_shapes`)."""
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
    d = distortion.to(xy.dtype)
    k1, k2, p1, p2 = (d[:, i:i + 1] for i in range(4))
    k3 = d[:, 4:5] if d.shape[-1] > 4 else torch.zeros_like(k1)
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    monotonic = (1 + r2 * (3 * k1 + r2 * (5 * k2 + r2 * 7 * k3))) > 0
    return torch.stack([xd, yd], dim=-1), monotonic


def project_points(points_cam: torch.Tensor, K: torch.Tensor, distortion: torch.Tensor | None = None,
                   min_depth: float = 1e-3):
    """Project camera-frame points to pixels (differentiable).

    Args:
        points_cam: ``(B, N, 3)`` points in the camera frame (metres).
        K: ``(B, 3, 3)`` intrinsics.
        distortion: ``(B, D)`` OpenCV coefficients or ``None``.
        min_depth: points with ``z <= min_depth`` are marked invalid (their ``uv`` is finite but meaningless).

    Returns:
        ``uv (B, N, 2)`` pixel coordinates, ``depth (B, N)`` (= z) and ``valid (B, N)`` bool
        (in front of the camera and inside the distortion model's monotonic range; not yet the image bounds).

    >>> K = torch.tensor([[[100.0, 0, 50], [0, 100.0, 25], [0, 0, 1]]])
    >>> uv, z, ok = project_points(torch.tensor([[[1.0, 0.5, 10.0], [0, 0, -1.0]]]), K)
    >>> uv[0, 0].tolist(), z[0].tolist(), ok[0].tolist()
    ([60.0, 30.0], [10.0, -1.0], [True, False])
    """
    expect_shapes("project_points", points_cam=(points_cam, "B,N,3"), K=(K, "B,3,3"), distortion=(distortion, "B,D"))
    _check_distortion("project_points", distortion)
    z = points_cam[..., 2]
    in_front = z > min_depth
    xy = points_cam[..., :2] / torch.where(in_front, z, torch.ones_like(z)).unsqueeze(-1)
    xy, monotonic = distort_normalized(xy, distortion)
    K = K.to(points_cam.dtype)
    u = K[:, None, 0, 0] * xy[..., 0] + K[:, None, 0, 1] * xy[..., 1] + K[:, None, 0, 2]
    v = K[:, None, 1, 1] * xy[..., 1] + K[:, None, 1, 2]
    return torch.stack([u, v], dim=-1), z, in_front & monotonic


def project_lidar(points_lidar: torch.Tensor, T_cam_lidar: torch.Tensor, K: torch.Tensor,
                  distortion: torch.Tensor | None = None, image_size: tuple[int, int] | None = None,
                  max_depth: float = 80.0, min_depth: float = 0.1, point_mask: torch.Tensor | None = None):
    """LiDAR points -> camera frame -> pixels, with the standard filters (differentiable in ``T_cam_lidar``).

    Args:
        points_lidar: ``(B, N, >=3)`` LiDAR-frame points (extra columns such as intensity are ignored).
        T_cam_lidar: ``(B, 4, 4)`` LiDAR -> camera extrinsic.
        K: ``(B, 3, 3)``; distortion: ``(B, D)`` or ``None``.
        image_size: ``(H, W)``; when given, points outside the image are marked invalid.
        max_depth, min_depth: depth range kept (metres; the paper's / LCCNet's 80 m default).
        point_mask: ``(B, N)`` bool, False for padding points.

    Returns:
        dict with ``"points_cam" (B, N, 3)``, ``"uv" (B, N, 2)``, ``"depth" (B, N)``, ``"valid" (B, N)`` bool.
    """
    expect_shapes("project_lidar", points_lidar=(points_lidar, "B,N,>=3"), T_cam_lidar=(T_cam_lidar, "B,4,4"),
                  K=(K, "B,3,3"), distortion=(distortion, "B,D"), point_mask=(point_mask, "B,N"))
    _check_distortion("project_lidar", distortion)
    points_cam = transform_points(T_cam_lidar.to(points_lidar.dtype), points_lidar[..., :3])
    uv, depth, valid = project_points(points_cam, K, distortion, min_depth=min_depth)
    valid = valid & (depth < max_depth)
    if image_size is not None:
        valid = valid & inside_image(uv, image_size)
    if point_mask is not None:
        valid = valid & point_mask
    return {"points_cam": points_cam, "uv": uv, "depth": depth, "valid": valid}


def inside_image(uv: torch.Tensor, image_size: tuple[int, int]) -> torch.Tensor:
    """``(B, N)`` bool: pixel coordinates ``(B, N, 2)`` that fall in an ``(H, W)`` image (pixel-centre convention)."""
    H, W = image_size
    u, v = uv[..., 0], uv[..., 1]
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
    B = depth.shape[0]
    H, W = image_size
    N = depth.shape[1]
    idx = valid.reshape(-1).nonzero(as_tuple=True)[0]  # flat b * N + n: index_select beats 2-D fancy indexing
    b_idx, n_idx = idx // N, idx % N
    px = torch.round(uv.detach().reshape(-1, 2).index_select(0, idx)).long()
    flat = (b_idx * H + px[:, 1].clamp_(0, H - 1)) * W + px[:, 0].clamp_(0, W - 1)
    # One int64 key per point: the float32 bit pattern of a positive depth orders like the depth itself,
    # so (depth bits << 32 | point index) reduced with amin picks the nearest point (then the lowest index).
    depth_bits = depth.detach().reshape(-1).index_select(0, idx).float().clamp_min(0).view(torch.int32).long()
    key = (depth_bits << 32) | n_idx
    sentinel = torch.iinfo(torch.int64).max
    best = torch.full((B * H * W,), sentinel, dtype=torch.int64, device=uv.device)
    best.scatter_reduce_(0, flat, key, reduce="amin", include_self=True)
    won = (best.index_select(0, flat) == key).nonzero(as_tuple=True)[0]  # keys are unique: one winner per pixel
    return b_idx[won], flat[won] % (H * W), n_idx[won]


def normalize_rgb(rgb: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
    """``(B, 3, H, W)`` RGB in [0, 1] -> ImageNet-normalised (written into ``out`` when given)."""
    mean = torch.tensor(RGB_MEAN, dtype=rgb.dtype, device=rgb.device).view(1, 3, 1, 1)
    std = torch.tensor(RGB_STD, dtype=rgb.dtype, device=rgb.device).view(1, 3, 1, 1)
    if out is None:
        return (rgb - mean) / std
    return out.copy_(rgb).sub_(mean).div_(std)  # in place: no temporary full-size tensors


def build_pseudo_image(rgb: torch.Tensor, points: torch.Tensor, T_cam_lidar: torch.Tensor, K: torch.Tensor,
                       distortion: torch.Tensor | None = None, point_mask: torch.Tensor | None = None,
                       max_depth: float = 80.0, min_depth: float = 0.1) -> torch.Tensor:
    """The paper's N = 7 channel pseudo-image: normalised RGB + camera-frame x, y, z + intensity.

    Points are projected with ``T_cam_lidar`` (the *initial*, possibly wrong, extrinsic at run time) at the
    resolution of ``rgb`` (``K`` must already match it, see :func:`resize_intrinsics`) and z-buffered
    (nearest point wins). Pixels without a point hold 0 in the four LiDAR channels.

    Args:
        rgb: ``(B, 3, H, W)`` float in [0, 1].
        points: ``(B, N, 4)`` LiDAR-frame ``x, y, z`` (m) and intensity in [0, 1].
        T_cam_lidar: ``(B, 4, 4)``; K: ``(B, 3, 3)``; distortion: ``(B, D)`` or ``None``.
        point_mask: ``(B, N)`` bool, False for padding.

    Returns:
        ``(B, 7, H, W)`` with channels :data:`PSEUDO_IMAGE_CHANNELS` (x, y, z in metres, intensity in [0, 1]).
    """
    expect_shapes("build_pseudo_image", rgb=(rgb, "B,3,H,W"), points=(points, "B,N,>=4"),
                  T_cam_lidar=(T_cam_lidar, "B,4,4"), K=(K, "B,3,3"), point_mask=(point_mask, "B,N"))
    B, _, H, W = rgb.shape
    proj = project_lidar(points, T_cam_lidar, K, distortion, (H, W), max_depth, min_depth, point_mask)
    out = torch.empty(B, 7, H, W, dtype=rgb.dtype, device=rgb.device)
    normalize_rgb(rgb, out=out[:, :3])
    out[:, 3:] = 0
    b_idx, pix, n_idx = zbuffer_winners(proj["uv"], proj["depth"], proj["valid"], (H, W))
    # Gather only the winners' values (camera-frame x, y, z and intensity) and write them in place.
    values = torch.cat([proj["points_cam"][b_idx, n_idx], points[b_idx, n_idx, 3:4]], dim=-1).to(rgb.dtype)
    out.view(B, 7, H * W)[b_idx, 3:, pix] = values
    return out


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
