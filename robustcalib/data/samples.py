"""From frames to network inputs: one (frame, camera, perturbation) -> one sample; batching with padding.

A sample holds what PoseNet and the losses need, at the network resolution, as tensors:

=================  =================  =====================================================================
key                shape / dtype      meaning
=================  =================  =====================================================================
``rgb``            (3, H, W) float32  image resized to the network size, in [0, 1]
``points``         (M, 4) float32     LiDAR-frame x, y, z (m), intensity [0, 1]; pre-filtered, see below
``K``              (3, 3) float32     intrinsics scaled to (H, W) (:func:`~robustcalib.geometry.projection.resize_intrinsics`)
``distortion``     (5,) float32       OpenCV k1, k2, p1, p2, k3 (zeros = none)
``T_gt``           (4, 4) float32     ground-truth (or, at inference, unknown -> equal to T_init) extrinsic
``T_init``         (4, 4) float32     ``pose_to_matrix(perturbation) @ T_gt``
``perturbation``   (6,) float32       the decalibration applied
=================  =================  =====================================================================

Batches (:func:`collate_samples`) pad ``points`` to the longest cloud and add ``point_mask (B, M)`` bool.

Point pre-filtering uses **only** ``T_init`` (never the ground truth, which is unknown at run time): points
in front of the camera whose projection falls inside the image grown by ``margin`` on every side, so that
points which are just outside under ``T_init`` but inside under ``T_gt`` still reach the losses. Then at
most ``max_points`` are kept by a seeded random subset (dense LiDARs give far more than a 256x512 image
needs; LCCNet keeps all, we cap for speed and memory).
"""

from __future__ import annotations

import numpy as np
import torch

from robustcalib.data.frame import Frame
from robustcalib.errors import fail
from robustcalib.geometry.perturbation import apply_perturbation, sample_perturbations
from robustcalib.geometry.projection import project_lidar, resize_image, resize_intrinsics


def make_sample(frame: Frame, camera_name: str, perturbation, image_size: tuple[int, int],
                max_points: int | None = None, margin: float = 0.1, max_depth: float = 80.0,
                rng: np.random.Generator | int | None = 0, T_gt=None) -> dict:
    """Build one sample (see the module docstring for keys and shapes).

    Args:
        frame: the frame; camera_name: which camera.
        perturbation: ``(6,)`` decalibration ``(tx, ty, tz, rx, ry, rz)``; zeros at inference, where the
            camera's ``T_cam_lidar`` already is the (possibly wrong) initial extrinsic.
        image_size: network input ``(H, W)``.
        max_points: cap on the number of points kept (``None``: all).
        margin: fraction of the image size by which the pre-filter window is grown on each side.
        rng: seed or generator for the point subset.
        T_gt: override of the camera's ``T_cam_lidar`` as ground truth (rarely needed).
    """
    cam = frame.camera(camera_name)
    image = frame.image(camera_name)
    T_gt = cam.T_cam_lidar if T_gt is None else np.asarray(T_gt, dtype=np.float64)
    T_init = apply_perturbation(T_gt, perturbation)
    H, W = image_size
    rgb = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div_(255.0)
    rgb = resize_image(rgb[None], (H, W))[0].clamp_(0.0, 1.0)
    K = resize_intrinsics(torch.from_numpy(cam.K), cam.image_size, (H, W)).float()
    dist = torch.zeros(5, dtype=torch.float32)
    dist[: cam.distortion.size] = torch.from_numpy(cam.distortion).float()

    points = torch.from_numpy(np.ascontiguousarray(frame.points, dtype=np.float32))
    proj = project_lidar(points[None], torch.from_numpy(T_init).float()[None], K[None], dist[None],
                         image_size=None, max_depth=max_depth + 1.0)
    uv = proj["uv"][0]
    mu, mv = margin * W, margin * H
    keep = proj["valid"][0] & (uv[:, 0] >= -mu) & (uv[:, 0] < W + mu) & (uv[:, 1] >= -mv) & (uv[:, 1] < H + mv)
    idx = keep.nonzero(as_tuple=True)[0]
    if len(idx) == 0:
        raise fail(frame.name, f"no point in front of camera {camera_name} (within {max_depth:g} m, near its image)")
    if max_points is not None and len(idx) > max_points:
        gen = np.random.default_rng(rng)
        idx = idx[torch.from_numpy(np.sort(gen.choice(len(idx), max_points, replace=False)))]
    return {
        "rgb": rgb,
        "points": points[idx],
        "K": K,
        "distortion": dist,
        "T_gt": torch.from_numpy(T_gt).float(),
        "T_init": torch.from_numpy(T_init).float(),
        "perturbation": torch.as_tensor(np.asarray(perturbation, dtype=np.float32)),
        "frame": frame.name,
        "camera": camera_name,
    }


def collate_samples(samples: list) -> dict:
    """Stack samples into a batch; ``points`` padded with zeros to ``(B, M_max, 4)`` plus ``point_mask``."""
    batch = {}
    for key in ("rgb", "K", "distortion", "T_gt", "T_init", "perturbation"):
        batch[key] = torch.stack([s[key] for s in samples])
    m = max(1, max(len(s["points"]) for s in samples))
    pts = torch.zeros(len(samples), m, 4)
    mask = torch.zeros(len(samples), m, dtype=torch.bool)
    for i, s in enumerate(samples):
        pts[i, : len(s["points"])] = s["points"]
        mask[i, : len(s["points"])] = True
    batch["points"], batch["point_mask"] = pts, mask
    batch["frame"] = [s["frame"] for s in samples]
    batch["camera"] = [s["camera"] for s in samples]
    return batch


class CalibrationDataset(torch.utils.data.Dataset):
    """(frame, camera) pairs of one or more frame sources, each decalibrated afresh or from a fixed table.

    Index ``i`` maps to pair ``i % len(pairs)``; the perturbation comes from ``perturbations[i]`` when a
    fixed table is given (evaluation), else it is drawn from ``seed``, ``epoch`` and ``i``, so that every
    epoch sees new decalibrations and a resumed run sees exactly the ones it would have seen.

    Args:
        source: a frame source (``len``, ``[i] -> Frame``); cameras: names to use (``None``: every camera
            of each frame that has an image).
        image_size: network ``(H, W)``; max_points: see :func:`make_sample`.
        max_translation, max_rotation_deg: decalibration range (m, deg).
        perturbations: optional fixed ``(n, 6)`` table (n must be >= len(self)).
        seed: base seed.
    """

    def __init__(self, source, image_size, cameras=None, max_points=None, max_translation=0.10,
                 max_rotation_deg=1.0, perturbations=None, seed=0, max_depth=80.0):
        self.source, self.image_size, self.max_points = source, tuple(image_size), max_points
        self.max_translation, self.max_rotation_deg, self.seed = max_translation, max_rotation_deg, seed
        self.max_depth, self.epoch = max_depth, 0
        names = list(cameras) if cameras else list(source.camera_names)
        self.pairs = [(i, c) for i in range(len(source)) for c in names]
        self.perturbations = None if perturbations is None else np.asarray(perturbations, dtype=np.float64)
        if self.perturbations is not None and len(self.perturbations) < len(self.pairs):
            raise ValueError(f"perturbation table has {len(self.perturbations)} rows, need {len(self.pairs)}")

    def set_epoch(self, epoch: int):
        self.epoch = int(epoch)
        getattr(self.source, "set_epoch", lambda e: None)(self.epoch)  # per-epoch sources (data.augment)

    def __len__(self):
        return len(self.pairs)

    def perturbation(self, index: int) -> np.ndarray:
        if self.perturbations is not None:
            return self.perturbations[index]
        rng = np.random.default_rng([self.seed, self.epoch, index])
        return sample_perturbations(1, self.max_translation, self.max_rotation_deg, rng)[0]

    def __getitem__(self, index):
        frame_idx, cam = self.pairs[index]
        frame = self.source[frame_idx]
        return make_sample(frame, cam, self.perturbation(index), self.image_size, self.max_points,
                           max_depth=self.max_depth, rng=[self.seed, self.epoch, index, 1])
