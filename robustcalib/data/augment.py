"""Homography rigs: a real frame seen by a rotated camera is a new rig, exactly.

A pure rotation ``R`` of the camera about its centre (``p_cam' = R p_cam``) changes no depth order and needs no
3-D scene: every pixel of the new image looks along a ray of the old camera, so the image is warped by the
homography ``H = K R K^-1`` (undistorted pixels) and the extrinsic becomes ``T_gt' = R4 @ T_gt`` with
``R4 = [[R, 0], [0, 1]]``. On frames of a single real rig this makes the ground-truth extrinsic vary
(tilt, roll, yaw) far more than the decalibration does, so that the LiDAR channels stop telling the
decalibration (see :mod:`robustcalib.evaluation.shortcut`).

Lens distortion is handled exactly: for each output pixel, undistort (OpenCV's fixed-point iteration on the
normalised coordinates), rotate the ray by ``R^T`` into the old camera, distort and sample there (bilinear,
``torch.nn.functional.grid_sample``). The new camera keeps ``K``, the distortion and the image size. Output
pixels whose ray leaves the old image, points behind the old camera, or falls outside the distortion model's
monotonic range are black. A translation of the camera would need depth: never applied here.

The simulator's ray-cast ``extras["depth"]`` map of a rotated camera is dropped (its z-depths change with ``R``).

Mirror rigs: the mirror image of a scene is a scene too. Reflect the LiDAR points across their x-z plane
(``M_l = diag(1, -1, 1)``: y -> -y) and every camera's view flips left-right (``M_c = diag(-1, 1, 1)``), so the
frame seen by ``T' = M_c T M_l`` -- a proper rigid transform (two reflections), the camera on the mirrored side
of the LiDAR -- is exactly the horizontally flipped image, with ``cx' = W - 1 - cx``, skew and the tangential
coefficient ``p2`` negated (``p1`` and the radial terms are even in x). It doubles the scenes and rigs a handful
of real frames give, and it needs no depth, no resampling and no rotation range.

Zoom rigs: a window of an image is the image of another camera, exactly. The camera that sees only the pixels
``[x0, x0 + w) x [y0, y0 + h)`` has the same focal lengths and distortion (both act on normalised coordinates),
the principal point moved to ``(cx - x0, cy - y0)`` and the size ``(w, h)``; points and extrinsic are unchanged.
Resized to the network's input, a window of a fraction ``s`` of the width is a camera with ``1 / s`` times the
focal length in input pixels: the one real drive of the training mix is then seen through many fields of view
(the held-out rigs' focal lengths range from 0.5 to 0.8 image widths; KITTI's is 0.58).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
import torch.nn.functional as F

from robustcalib.data.frame import Camera, Frame
from robustcalib.data.samples import frame_cameras
from robustcalib.errors import fail
from robustcalib.geometry.projection import distort_normalized, pixels_to_grid
from robustcalib.geometry.transforms import euler_to_matrix_np


def undistort_normalized(xy_d: torch.Tensor, distortion: torch.Tensor, iterations: int = 20):
    """Invert OpenCV distortion on normalised coordinates ``(N, 2)`` (``distortion (D,)``, D in {0, 4, 5}).

    Fixed-point iteration as ``cv2.undistortPoints`` (which stops at 5 iterations by default; 20 here).
    Returns ``(xy (N, 2), ok (N,) bool)``: ``ok`` where re-distorting lands within 1e-6 of ``xy_d`` inside the
    monotonic range of the radial model.
    """
    if distortion.numel() == 0 or not torch.any(distortion != 0):
        return xy_d, torch.ones(len(xy_d), dtype=torch.bool)
    d = torch.zeros(5, dtype=xy_d.dtype)
    d[: distortion.numel()] = distortion.to(xy_d.dtype)
    k1, k2, p1, p2, k3 = d
    x, y = xy_d[:, 0].clone(), xy_d[:, 1].clone()
    for _ in range(iterations):
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x, y = (xy_d[:, 0] - dx) / radial, (xy_d[:, 1] - dy) / radial
    xy = torch.stack([x, y], dim=-1)
    back, monotonic = distort_normalized(xy[None], d[None])
    ok = monotonic[0] & torch.isfinite(xy).all(dim=1) & ((back[0] - xy_d).abs().max(dim=1).values < 1e-6)
    return xy, ok


def rotation_grid(camera: Camera, R: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """Where each pixel of the rotated camera looks in the original image.

    Returns ``(uv (H, W, 2) float64 pixel coordinates in the original image, valid (H, W) bool)``.
    """
    if camera.model != "pinhole":
        raise fail(f"camera {camera.name}", f"the rotation augmentation handles pinhole cameras only, not {camera.model}")
    H, W = camera.height, camera.width
    K = torch.as_tensor(camera.K, dtype=torch.float64)
    dist = torch.as_tensor(camera.distortion, dtype=torch.float64)
    Rt = torch.as_tensor(np.asarray(R, dtype=np.float64)).T  # new ray -> old ray
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    yd = (v.reshape(-1) - K[1, 2]) / K[1, 1]
    xd = (u.reshape(-1) - K[0, 2] - K[0, 1] * yd) / K[0, 0]
    xy, ok = undistort_normalized(torch.stack([xd, yd], dim=-1), dist)
    rays = torch.cat([xy, torch.ones(len(xy), 1, dtype=torch.float64)], dim=1) @ Rt.T
    in_front = rays[:, 2] > 1e-6
    old = rays[:, :2] / torch.where(in_front, rays[:, 2], torch.ones_like(rays[:, 2]))[:, None]
    old_d, monotonic = distort_normalized(old[None], dist[None] if dist.numel() else None)
    old_d = old_d[0]
    uo = K[0, 0] * old_d[:, 0] + K[0, 1] * old_d[:, 1] + K[0, 2]
    vo = K[1, 1] * old_d[:, 1] + K[1, 2]
    valid = ok & in_front & monotonic[0]
    return torch.stack([uo, vo], dim=-1).reshape(H, W, 2), valid.reshape(H, W)


def rotated_frame(frame: Frame, camera: str, R) -> Frame:
    """``frame`` with ``camera`` rotated by ``R (3, 3)`` (``p_cam' = R p_cam``): warped image (bilinear, black
    outside), ``T_cam_lidar' = R4 @ T_cam_lidar``; the LiDAR points and the other cameras are unchanged."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0:
        raise fail(frame.name, f"rotated_frame needs a 3x3 rotation matrix for camera {camera}, got {R.tolist()}")
    cam = frame.camera(camera)
    image = frame.image(camera)
    uv, valid = rotation_grid(cam, R)
    src = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1)[None].float()
    grid = pixels_to_grid(uv.reshape(1, -1, 2), cam.image_size).reshape(1, cam.height, cam.width, 2).float()
    out = F.grid_sample(src, grid, mode="bilinear", padding_mode="zeros", align_corners=True)[0]
    out = out * valid[None].float()
    warped = out.round().clamp(0, 255).to(torch.uint8).permute(1, 2, 0).numpy()
    R4 = np.eye(4)
    R4[:3, :3] = R
    cameras = dict(frame.cameras)
    cameras[camera] = dataclasses.replace(cam, T_cam_lidar=R4 @ cam.T_cam_lidar)
    extras = dict(frame.extras)
    if isinstance(extras.get("depth"), dict) and camera in extras["depth"]:
        extras["depth"] = {k: v for k, v in extras["depth"].items() if k != camera}
    return dataclasses.replace(frame, images=dict(frame.images, **{camera: warped}), cameras=cameras, extras=extras)


def intensity_to_median(points: np.ndarray, median: float) -> np.ndarray:
    """``(N, 4)`` points with intensities ``i`` in [0, 1] raised to the power that puts their median at ``median``
    (a copy; geometry and order kept). A diagnostic of a model's dependence on the sensor's intensity scale
    (``benchmarks/image_reliance.py --intensity-median``); inside a model the same idea is
    ``model.posenet.intensity_median`` (:class:`~robustcalib.models.backbone.PseudoImageNorm`).

    >>> p = np.array([[0, 0, 0, 0.01], [0, 0, 0, 0.04], [0, 0, 0, 0.5]], np.float32)
    >>> [round(float(v), 3) for v in intensity_to_median(p, 0.2)[:, 3]]  # median 0.04 -> 0.2: power 1/2
    [0.1, 0.2, 0.707]
    """
    if not 0.0 < median < 1.0:
        raise fail("intensity_to_median", f"median must be in (0, 1), got {median!r}")
    out = np.array(points, dtype=np.float32, copy=True)
    i = np.clip(out[:, 3], 1e-6, 1.0)
    med = float(np.median(i)) if len(i) else 0.0
    g = np.clip(np.log(median) / np.log(np.clip(med, 1e-4, 0.9999)), 0.25, 4.0) if len(i) else 1.0
    out[:, 3] = i ** g
    return out


class IntensityMedianSource:
    """A source whose frames' intensities are put to ``median`` (:func:`intensity_to_median`)."""

    def __init__(self, source, median: float):
        if not 0.0 < median < 1.0:
            raise fail("intensity median", f"must be in (0, 1), got {median!r}")
        self.source, self.median = source, float(median)
        self.camera_names = list(source.camera_names)

    def frame_cameras(self, index: int) -> list:
        return frame_cameras(self.source, index)

    def __len__(self):
        return len(self.source)

    def __getitem__(self, index: int) -> Frame:
        f = self.source[index]
        return dataclasses.replace(f, points=intensity_to_median(f.points, self.median))


class PerEpochRigSource:
    """Base of the sources that give every frame a fresh random rig per epoch: ``set_epoch(e)`` selects the epoch
    (``CalibrationDataset.set_epoch`` forwards it); draws depend only on ``(seed, epoch, index, ...)``, so a resumed
    run sees the same rigs; the per-(frame, camera) view cache of the dataset is dropped for them
    (:meth:`varies_per_epoch`)."""

    def __init__(self, source, seed: int = 0):
        self.source, self.seed, self.epoch = source, int(seed), 0
        self.camera_names = list(source.camera_names)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)
        # and the sources inside: a mirror over a mix whose real part is a homography rig (configs/crossmodal_real.yaml
        # with data.train.mirror) must redraw the rotations too (before session 10 they stayed at epoch 0)
        getattr(self.source, "set_epoch", lambda e: None)(epoch)

    def frame_cameras(self, index: int) -> list:
        return frame_cameras(self.source, index)

    def varies_per_epoch(self, index: int) -> bool:
        """Always: each epoch draws anew (so a per-(frame, camera) cache must be dropped)."""
        return True

    def __len__(self):
        return len(self.source)


class HomographyRigSource(PerEpochRigSource):
    """A frame source whose cameras are rotated by a fresh random rotation per (frame, epoch, camera): uniform in
    ``+-max_deg`` degrees about each camera axis (intrinsic XYZ, the project's Euler convention).

    ``set_epoch(e)`` selects the epoch (``CalibrationDataset.set_epoch`` forwards it); the draw depends only on
    ``(seed, epoch, index, camera)``, so a resumed run sees the same rigs. Frames go through
    :func:`rotated_frame`. ``max_deg`` is a number or one per axis ``[rx, ry, rz]``.
    """

    def __init__(self, source, max_deg, seed: int = 0):
        deg = np.broadcast_to(np.asarray(max_deg, dtype=np.float64), (3,)).copy()
        if not np.all(np.isfinite(deg)) or np.any(deg < 0) or np.any(deg > 30):
            raise fail("homography_deg", f"must be a number or 3 numbers in [0, 30] degrees, got {max_deg}")
        super().__init__(source, seed)
        self.max_deg = deg

    def rotation(self, index: int, camera: str) -> np.ndarray:
        """The rotation ``(3, 3)`` camera ``camera`` of frame ``index`` gets in the current epoch."""
        k = self.camera_names.index(camera) if camera in self.camera_names else len(self.camera_names)
        rng = np.random.default_rng([self.seed, self.epoch, int(index), k, 0x40])
        return euler_to_matrix_np(np.radians(rng.uniform(-self.max_deg, self.max_deg)))

    def __getitem__(self, index: int) -> Frame:
        frame = self.source[index]
        for cam in frame.images:
            frame = rotated_frame(frame, cam, self.rotation(index, cam))
        return frame


def cropped_frame(frame: Frame, camera: str, box) -> Frame:
    """``frame`` with ``camera``'s image cut to ``box = (x0, y0, w, h)`` (whole pixels inside the image): its
    camera becomes the one that sees that window (module doc), its depth map (if any) is cut alike; the points,
    the extrinsic and the other cameras are unchanged."""
    cam = frame.camera(camera)
    x0, y0, w, h = (int(v) for v in box)
    if not (0 <= x0 and 0 <= y0 and w >= 1 and h >= 1 and x0 + w <= cam.width and y0 + h <= cam.height):
        raise fail(frame.name, f"crop box {tuple(box)} of camera {camera} is not inside its {cam.width}x{cam.height} image")
    K = np.array(cam.K, dtype=np.float64)
    K[0, 2], K[1, 2] = K[0, 2] - x0, K[1, 2] - y0
    cameras = dict(frame.cameras, **{camera: dataclasses.replace(cam, K=K, width=w, height=h)})
    extras = dict(frame.extras)
    if isinstance(extras.get("depth"), dict) and camera in extras["depth"]:
        extras["depth"] = dict(extras["depth"], **{camera: np.asarray(extras["depth"][camera])[y0:y0 + h, x0:x0 + w]})
    image = np.ascontiguousarray(np.asarray(frame.image(camera))[y0:y0 + h, x0:x0 + w])
    return dataclasses.replace(frame, images=dict(frame.images, **{camera: image}), cameras=cameras, extras=extras)


class ZoomRigSource(PerEpochRigSource):
    """A frame source whose cameras see a random window of their image per (frame, epoch, camera): the window keeps
    the image's aspect, its width is a fraction ``s`` uniform in ``scale = [lo, hi]`` (``0 < lo <= hi <= 1``) of the
    image's, its position uniform (:func:`cropped_frame`; draws from ``(seed, epoch, index, camera)``, as
    :class:`HomographyRigSource`)."""

    def __init__(self, source, scale, seed: int = 0):
        ok = (isinstance(scale, (list, tuple)) and len(scale) == 2
              and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in scale))
        if not ok or not 0 < scale[0] <= scale[1] <= 1:
            raise fail("zoom", f"must be [lo, hi] with 0 < lo <= hi <= 1 (the window's share of the width), got {scale!r}")
        super().__init__(source, seed)
        self.scale = (float(scale[0]), float(scale[1]))

    def box(self, index: int, camera: str, width: int, height: int) -> tuple:
        """The window ``(x0, y0, w, h)`` of camera ``camera`` of frame ``index`` in the current epoch."""
        k = self.camera_names.index(camera) if camera in self.camera_names else len(self.camera_names)
        rng = np.random.default_rng([self.seed, self.epoch, int(index), k, 0x5A])
        s = rng.uniform(*self.scale)
        w, h = max(1, round(s * width)), max(1, round(s * height))
        return int(rng.integers(0, width - w + 1)), int(rng.integers(0, height - h + 1)), w, h

    def __getitem__(self, index: int) -> Frame:
        frame = self.source[index]
        for cam in frame.images:
            c = frame.camera(cam)
            frame = cropped_frame(frame, cam, self.box(index, cam, c.width, c.height))
        return frame


#: ``M_l``: the reflection of the LiDAR frame (y -> -y); ``M_c``: of the camera frame (x -> -x)
MIRROR_LIDAR, MIRROR_CAMERA = np.diag([1.0, -1.0, 1.0, 1.0]), np.diag([-1.0, 1.0, 1.0, 1.0])


def mirrored_camera(cam: Camera) -> Camera:
    """The camera that sees the mirrored scene as the left-right flipped image (module doc): same size and
    focal lengths, ``cx' = W - 1 - cx``, skew and ``p2`` negated (pinhole, Mei; the fisheye model is radial only),
    ``T' = M_c T M_l``."""
    K = np.array(cam.K, dtype=np.float64)
    K[0, 1], K[0, 2] = -K[0, 1], cam.width - 1 - K[0, 2]
    dist = np.array(cam.distortion, dtype=np.float64)
    if dist.size and cam.model != "fisheye":
        dist[3] = -dist[3]
    return dataclasses.replace(cam, K=K, distortion=dist, T_cam_lidar=MIRROR_CAMERA @ cam.T_cam_lidar @ MIRROR_LIDAR)


def mirrored_frame(frame: Frame) -> Frame:
    """``frame`` reflected (module doc): points y -> -y, every image and per-camera depth map flipped
    left-right, every camera :func:`mirrored_camera`, the ego pose reflected alike (``M_l P M_l``)."""
    points = np.array(frame.points, copy=True)
    points[:, 1] = -points[:, 1]
    flip = lambda a: np.ascontiguousarray(np.asarray(a)[:, ::-1])  # noqa: E731
    extras = dict(frame.extras)
    if isinstance(extras.get("depth"), dict):
        extras["depth"] = {k: flip(v) for k, v in extras["depth"].items()}
    ego = None if frame.ego_pose is None else MIRROR_LIDAR @ np.asarray(frame.ego_pose) @ MIRROR_LIDAR
    return dataclasses.replace(frame, points=points, images={k: flip(v) for k, v in frame.images.items()},
                               cameras={k: mirrored_camera(c) for k, c in frame.cameras.items()}, ego_pose=ego,
                               extras=extras, name=f"{frame.name} (mirrored)")


class MirrorRigSource(PerEpochRigSource):
    """A frame source whose frames are mirrored (:func:`mirrored_frame`) with probability 1/2, drawn afresh per
    (frame, epoch) from ``seed`` (:class:`PerEpochRigSource`)."""

    def mirrored(self, index: int) -> bool:
        """Whether frame ``index`` is mirrored in the current epoch."""
        return bool(np.random.default_rng([self.seed, self.epoch, int(index), 0x4D]).random() < 0.5)

    def __getitem__(self, index: int) -> Frame:
        frame = self.source[index]
        return mirrored_frame(frame) if self.mirrored(index) else frame
