"""From frames to network inputs: one (frame, camera, perturbation) -> one sample; batching with padding.

A sample holds what PoseNet and the losses need, at the network resolution, as tensors:

=================  =================  =====================================================================
key                shape / dtype      meaning
=================  =================  =====================================================================
``rgb``            (3, H, W) float32  image resized to the network size, in [0, 1]
``points``         (M, 4) float32     LiDAR-frame x, y, z (m), intensity [0, 1]; pre-filtered, see below
``K``              (3, 3) float32     intrinsics scaled to (H, W) (:func:`~robustcalib.geometry.projection.resize_intrinsics`)
``distortion``     (5,) float32       OpenCV k1, k2, p1, p2, k3 (zeros = none); another camera model's parameters
``model``          () int64           only for a fisheye / Mei camera: its model code (``Camera.model_code``)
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

:class:`CalibrationDataset` caches, per (frame, camera), what does not depend on the perturbation
(:func:`prepare_view`: resized image, K, distortion, and the points any decalibration of its range can bring
near the image), so that a sample costs one projection of that superset; the samples are the same as
:func:`make_sample`'s from the full frame. The superset is bounded around ``T_gt``, but it contains every point
the ``T_init`` pre-filter can keep, so nothing of ``T_gt`` reaches a sample.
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
    return sample_from_prepared(prepare_view(frame, camera_name, image_size, T_gt), perturbation, max_points,
                                margin, max_depth, rng)


def prepare_view(frame: Frame, camera_name: str, image_size: tuple[int, int], T_gt=None,
                 superset: tuple[float, float, float, float] | None = None) -> dict:
    """What a sample of ``(frame, camera)`` needs that does not depend on the perturbation: the image resized
    to ``image_size`` in [0, 1], the scaled ``K``, the distortion, ``T_gt`` and the points.

    ``superset = (max_translation_norm m, max_rotation_angle rad, margin, max_depth)``: keep only the points
    that can pass :func:`sample_from_prepared`'s pre-filter under **some** decalibration within that range
    (a conservative bound, so a sample built from the kept points equals one built from all of them; it is
    what :class:`CalibrationDataset` caches per (frame, camera)). ``None``: every point.
    """
    cam = frame.camera(camera_name)
    image = frame.image(camera_name)
    T_gt = cam.T_cam_lidar if T_gt is None else np.asarray(T_gt, dtype=np.float64)
    H, W = image_size
    rgb = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div_(255.0)
    rgb = resize_image(rgb[None], (H, W))[0].clamp_(0.0, 1.0)
    K = resize_intrinsics(torch.from_numpy(cam.K), cam.image_size, (H, W)).float()
    dist = torch.zeros(5, dtype=torch.float32)
    dist[: cam.params.size] = torch.from_numpy(cam.params).float()
    points = np.ascontiguousarray(frame.points, dtype=np.float32)
    if superset is not None:
        points = points[_reachable(points, T_gt, K.double().numpy(),
                                   bool(dist.abs().sum() > 0) or cam.model != "pinhole", image_size, *superset)]
    out = {"rgb": rgb, "points": torch.from_numpy(points), "K": K, "distortion": dist, "T_gt": T_gt,
           "frame": frame.name, "camera": camera_name}
    if cam.model != "pinhole":
        out["model"] = torch.tensor(cam.model_code)
    return out


def _reachable(points: np.ndarray, T_gt: np.ndarray, K: np.ndarray, distorted: bool, image_size, t_max: float,
               angle_max: float, margin: float, max_depth: float) -> np.ndarray:
    """``(N,)`` bool: points that a decalibration ``T_init = dT @ T_gt`` with ``|dt| <= t_max`` and rotation angle
    ``<= angle_max`` can bring in front of the camera (``0.1 < z < max_depth + 1``) and, for a pinhole camera,
    into the image grown by ``margin`` (interval bounds; with distortion only the depth test is applied).

    A camera-frame point ``p`` moves to ``dR p + dt``, at most ``e = angle_max |p| + t_max`` away
    (``|dR p - p| = 2 sin(angle / 2) |p|``); ``x / z`` then lies between the corner ratios of
    ``[x - e, x + e] / [z - e, z + e]`` when ``z - e > 0``, else is unbounded (kept).
    """
    H, W = image_size
    p = points[:, :3].astype(np.float64) @ T_gt[:3, :3].T + T_gt[:3, 3]
    e = (angle_max * np.linalg.norm(p, axis=1) + t_max) * 1.001 + 1e-4  # slack for float32 rounding
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    keep = (z + e > 0.1) & (z - e < max_depth + 1.0)
    if distorted:
        return keep
    lo_z, hi_z = z - e, z + e
    bounded = lo_z > 1e-6
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = lambda a: np.stack([(a - e) / lo_z, (a - e) / hi_z, (a + e) / lo_z, (a + e) / hi_z])  # noqa: E731
        rx, ry = ratios(x), ratios(y)
    xn_lo, xn_hi, yn_lo, yn_hi = rx.min(0), rx.max(0), ry.min(0), ry.max(0)
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    u_lo = fx * xn_lo + np.minimum(s * yn_lo, s * yn_hi) + cx
    u_hi = fx * xn_hi + np.maximum(s * yn_lo, s * yn_hi) + cx
    v_lo, v_hi = fy * yn_lo + cy, fy * yn_hi + cy
    mu, mv = margin * W, margin * H
    in_window = (u_hi >= -mu - 1) & (u_lo < W + mu + 1) & (v_hi >= -mv - 1) & (v_lo < H + mv + 1)
    return keep & (~bounded | in_window)


def sample_from_prepared(view: dict, perturbation, max_points: int | None = None, margin: float = 0.1,
                         max_depth: float = 80.0, rng: np.random.Generator | int | None = 0) -> dict:
    """One sample of a :func:`prepare_view` result under ``perturbation`` (see :func:`make_sample`)."""
    H, W = view["rgb"].shape[-2:]
    T_gt = view["T_gt"]
    T_init = apply_perturbation(T_gt, perturbation)
    points, K, dist = view["points"], view["K"], view["distortion"]
    model = view.get("model")
    proj = project_lidar(points[None], torch.from_numpy(T_init).float()[None], K[None], dist[None],
                         image_size=None, max_depth=max_depth + 1.0, model=None if model is None else model[None])
    uv = proj["uv"][0]
    mu, mv = margin * W, margin * H
    keep = proj["valid"][0] & (uv[:, 0] >= -mu) & (uv[:, 0] < W + mu) & (uv[:, 1] >= -mv) & (uv[:, 1] < H + mv)
    idx = keep.nonzero(as_tuple=True)[0]
    if len(idx) == 0:
        raise fail(view["frame"], f"no point in front of camera {view['camera']} (within {max_depth:g} m, near its image)")
    if max_points is not None and len(idx) > max_points:
        gen = np.random.default_rng(rng)
        idx = idx[torch.from_numpy(np.sort(gen.choice(len(idx), max_points, replace=False)))]
    return {
        **({} if model is None else {"model": model}),
        "rgb": view["rgb"],
        "points": points[idx],
        "K": K,
        "distortion": dist,
        "T_gt": torch.from_numpy(T_gt).float(),
        "T_init": torch.from_numpy(T_init).float(),
        "perturbation": torch.as_tensor(np.asarray(perturbation, dtype=np.float32)),
        "frame": view["frame"],
        "camera": view["camera"],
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
    if any("model" in s for s in samples):  # a fisheye / Mei camera: (B,) model codes (0 = pinhole)
        batch["model"] = torch.stack([s.get("model", torch.tensor(0)) for s in samples])
    if any("image_matches" in s for s in samples):  # data.mismatch: False where the image is another pair's
        batch["image_matches"] = torch.stack([s.get("image_matches", torch.tensor(True)) for s in samples])
    batch["frame"] = [s["frame"] for s in samples]
    batch["camera"] = [s["camera"] for s in samples]
    return batch


def frame_cameras(source, index: int) -> list:
    """The cameras of frame ``index``: a mixed source (``data.build.ConcatSource``, and wrappers around one) names
    them per frame; any other source has the same ``camera_names`` for every frame."""
    per_frame = getattr(source, "frame_cameras", None)
    return list(per_frame(index)) if per_frame is not None else list(source.camera_names)


def varies_per_epoch(source, index: int) -> bool:
    """Whether frame ``index`` changes with ``set_epoch`` (homography rigs draw new rotations each epoch)."""
    varies = getattr(source, "varies_per_epoch", None)
    return bool(varies(index)) if varies is not None else False


def _pair_cameras(source, index: int, cameras) -> list:
    """The cameras frame ``index`` is paired with: a source that names cameras per frame (a mix, or a wrapper
    around any source) gives that frame's own, in the order of ``cameras`` when given; a bare source gives
    ``cameras`` (or its ``camera_names``) for every frame, and a name a frame lacks fails when its sample is made."""
    if not hasattr(source, "frame_cameras"):
        return list(cameras or source.camera_names)
    own = frame_cameras(source, index)
    return [c for c in (cameras or own) if c in own]


class CalibrationDataset(torch.utils.data.Dataset):
    """(frame, camera) pairs of one or more frame sources, each decalibrated afresh or from a fixed table.

    Index ``i`` maps to pair ``i % len(pairs)``; the perturbation comes from ``perturbations[i]`` when a
    fixed table is given (evaluation), else it is drawn from ``seed``, ``epoch`` and ``i``, so that every
    epoch sees new decalibrations and a resumed run sees exactly the ones it would have seen.

    ``fast_path`` (``data.fast_path``, default on): the part of a sample that does not depend on the
    perturbation -- resized image, scaled K, distortion and the points that any decalibration of the range can
    bring near the image (:func:`prepare_view`'s ``superset``, typically a fifth of a 360-degree scan) -- is
    computed once per pair and kept (per process: each DataLoader worker holds its own); every sample then
    only projects that superset. The samples are those of the legacy path (``fast_path=False``: everything
    from the full frame each time), point for point (``tests/test_fast_path.py``).

    Args:
        source: a frame source (``len``, ``[i] -> Frame``); cameras: names to use (``None``: every camera
            of each frame that has an image).
        image_size: network ``(H, W)``; max_points: see :func:`make_sample`.
        max_translation, max_rotation_deg: decalibration range (m, deg).
        perturbations: optional fixed ``(n, 6)`` table (n must be >= len(self)).
        seed: base seed.
        color_jitter: ``[brightness, contrast, saturation, hue]`` of torchvision's ColorJitter applied to each
            sample's image (training: sim-to-real appearance; ``None``: off).
        intensity_gamma: ``[lo, hi]``: each sample's point intensities ``i`` in [0, 1] become ``i ** g``, ``g``
            log-uniform in ``[lo, hi]`` (training: LiDAR intensity scales differ between sensors; a power keeps
            [0, 1] and the order of the points; ``None``: off).
        mismatch: share of samples (drawn per seed, epoch and index) whose image is another pair's, flagged
            ``image_matches = False``: the losses then ask for *no correction* (see
            :class:`~robustcalib.losses.consistency.ConsistencyCriterion`). Training only: a network that cannot
            match the image should leave ``T_init`` alone rather than answer from the LiDAR (issue 10).
        sharpness: ``[lo, hi]``: each sample's image gets torchvision's ``adjust_sharpness`` with a factor uniform
            in ``[lo, hi]`` (0: smoothed, 1: as is, 2: sharpened; training: real lenses, demosaicing and
            resampling differ from the renderer's; ``None``: off).
        noise_std: each sample's image gets Gaussian pixel noise of a standard deviation uniform in
            ``[0, noise_std]``, clipped to [0, 1] (training: sensor noise and the fine texture rendered streets
            lack; 0: off).
    """

    def __init__(self, source, image_size, cameras=None, max_points=None, max_translation=0.10,
                 max_rotation_deg=1.0, perturbations=None, seed=0, max_depth=80.0, fast_path=True, color_jitter=None,
                 intensity_gamma=None, mismatch=0.0, sharpness=None, noise_std=0.0):
        self.source, self.image_size, self.max_points = source, tuple(image_size), max_points
        self.max_translation, self.max_rotation_deg, self.seed = max_translation, max_rotation_deg, seed
        self.max_depth, self.epoch, self.fast_path = max_depth, 0, bool(fast_path)
        self.color_jitter = None
        if color_jitter is not None:  # torchvision's, on the network-size image (the LiDAR channels are untouched)
            from torchvision.transforms import v2

            self.color_jitter = v2.ColorJitter(*(float(v) for v in color_jitter))
        self.intensity_gamma = None if intensity_gamma is None else tuple(float(v) for v in intensity_gamma)
        self.mismatch = float(mismatch)
        self.sharpness = None if sharpness is None else tuple(float(v) for v in sharpness)
        self.noise_std = float(noise_std)
        if self.sharpness is not None and not 0.0 <= self.sharpness[0] <= self.sharpness[1]:
            raise fail("data.sharpness", f"must be [lo, hi] with 0 <= lo <= hi, got {sharpness!r}")
        if not 0.0 <= self.noise_std <= 0.5:
            raise fail("data.noise_std", f"must be in [0, 0.5], got {noise_std!r}")
        if not 0.0 <= self.mismatch <= 0.5:
            raise fail("data.mismatch", f"must be in [0, 0.5], got {mismatch!r}")
        self.pairs = [(i, c) for i in range(len(source)) for c in _pair_cameras(source, i, cameras)]
        missing = sorted(set(cameras or ()) - {c for _, c in self.pairs}) if len(source) else []
        if missing:
            raise fail("data.cameras", f"camera(s) {missing} are in no frame of the source (its cameras: "
                       f"{list(source.camera_names)})")
        self.perturbations = None if perturbations is None else np.asarray(perturbations, dtype=np.float64)
        if self.perturbations is not None and len(self.perturbations) < len(self.pairs):
            raise ValueError(f"perturbation table has {len(self.perturbations)} rows, need {len(self.pairs)}")
        self._views = {}

    def set_epoch(self, epoch: int):
        if int(epoch) != self.epoch:  # per-epoch sources (homography rigs): their cached views are stale
            self._views = {p: v for p, v in self._views.items() if not varies_per_epoch(self.source, self.pairs[p][0])}
        self.epoch = int(epoch)
        getattr(self.source, "set_epoch", lambda e: None)(self.epoch)  # per-epoch sources (data.augment)

    def __len__(self):
        return len(self.pairs)

    def __getstate__(self):  # DataLoader workers: ship the recipe, not the cache
        state = dict(self.__dict__)
        state["_views"] = {}
        return state

    def perturbation(self, index: int) -> np.ndarray:
        if self.perturbations is not None:
            return self.perturbations[index]
        rng = np.random.default_rng([self.seed, self.epoch, index])
        return sample_perturbations(1, self.max_translation, self.max_rotation_deg, rng)[0]

    def decalibration_bounds(self) -> tuple[float, float]:
        """``(max |dt| in m, max rotation angle in rad)`` over every perturbation this dataset can draw (the
        rotation angle of XYZ Euler angles is at most the sum of their magnitudes)."""
        if self.perturbations is not None:
            p = self.perturbations
            return float(np.linalg.norm(p[:, :3], axis=1).max()), float(np.abs(p[:, 3:]).sum(1).max())
        return float(np.sqrt(3) * self.max_translation), float(3 * np.radians(self.max_rotation_deg))

    def view(self, pair: int) -> dict:
        """The cached :func:`prepare_view` of pair ``pair``."""
        if pair not in self._views:
            frame_idx, cam = self.pairs[pair]
            t_max, angle_max = self.decalibration_bounds()
            self._views[pair] = prepare_view(self.source[frame_idx], cam, self.image_size,
                                             superset=(t_max, angle_max, 0.1, self.max_depth))
        return self._views[pair]

    def __getitem__(self, index):
        frame_idx, cam = self.pairs[index]
        rng = [self.seed, self.epoch, index, 1]
        if self.fast_path:
            sample = sample_from_prepared(self.view(index), self.perturbation(index), self.max_points,
                                          max_depth=self.max_depth, rng=rng)
        else:
            sample = make_sample(self.source[frame_idx], cam, self.perturbation(index), self.image_size,
                                 self.max_points, max_depth=self.max_depth, rng=rng)
        if self.mismatch > 0:
            sample.update(self.mismatched(index))
        if self.color_jitter is not None:
            sample["rgb"] = self.jitter(sample["rgb"], index)
        if self.sharpness is not None or self.noise_std > 0:
            sample["rgb"] = self.degrade(sample["rgb"], index)
        if self.intensity_gamma is not None:
            sample["points"] = self.gamma(sample["points"], index)
        return sample

    def mismatched(self, index: int) -> dict:
        """``{"image_matches": bool tensor}``, plus another pair's image when the draw says so (a pair of another
        frame where the source has more than one)."""
        rng = np.random.default_rng([self.seed, self.epoch, index, 4])
        if len(self.pairs) < 2 or rng.random() >= self.mismatch:
            return {"image_matches": torch.tensor(True)}
        others = [j for j in range(len(self.pairs)) if self.pairs[j][0] != self.pairs[index][0]] or \
            [j for j in range(len(self.pairs)) if j != index]
        j = others[int(rng.integers(len(others)))]
        return {"rgb": self.view(j)["rgb"], "image_matches": torch.tensor(False)}

    def gamma(self, points: torch.Tensor, index: int) -> torch.Tensor:
        """``intensity_gamma`` on ``points (N, 4)``: a new tensor (the cached view keeps its points), the power
        drawn from (seed, epoch, index) like the decalibration."""
        lo, hi = np.log(self.intensity_gamma)
        g = float(np.exp(np.random.default_rng([self.seed, self.epoch, index, 3]).uniform(lo, hi)))
        out = points.clone()
        out[:, 3] = out[:, 3].clamp(0.0, 1.0) ** g
        return out

    def degrade(self, rgb: torch.Tensor, index: int) -> torch.Tensor:
        """``sharpness`` then ``noise_std`` on ``rgb (3, H, W)`` in [0, 1] (a new tensor), the factor, the noise level
        and the noise itself drawn from (seed, epoch, index) like the decalibration."""
        from torchvision.transforms.v2 import functional as F

        rng = np.random.default_rng([self.seed, self.epoch, index, 5])
        lo, hi = self.sharpness or (1.0, 1.0)
        factor, level = rng.uniform(lo, hi), rng.uniform(0.0, self.noise_std)
        noise_seed = int(rng.integers(2**62))
        out = rgb if factor == 1.0 else F.adjust_sharpness(rgb, factor)
        if level > 0:
            noise = torch.randn(out.shape, generator=torch.Generator().manual_seed(noise_seed), dtype=out.dtype)
            out = (out + level * noise).clamp(0.0, 1.0)
        return out

    def jitter(self, rgb: torch.Tensor, index: int) -> torch.Tensor:
        """``color_jitter`` on ``rgb (3, H, W)`` in [0, 1], drawn from (seed, epoch, index) so that a resumed run
        and every DataLoader worker see the same images (torchvision draws from torch's global generator)."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(np.random.default_rng([self.seed, self.epoch, index, 2]).integers(2**62)))
            return self.color_jitter(rgb)
