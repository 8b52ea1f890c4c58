"""Config -> frame sources and datasets for training and validation.

``cfg["data"]`` (see :mod:`robustcalib.config`) names the source; its ``train`` / ``val`` sections hold the
split-specific keys, which override the shared ones:

==================  ===================================================================================
source              split keys
==================  ===================================================================================
``simulator``       ``seed``, ``n_frames``, ``rig`` (kitti | nuscenes | random | rig.yaml), ``render_scale``,
                    ``frames_per_scene``, ``shadows``, ``rig_ranges`` (random rig: see sim.rigs), ``cache_dir``,
                    ``route`` (straight | turn), ``dt`` (s between frames)
``rig``             ``path`` (rig.yaml or its folder, or any :func:`~robustcalib.data.sources.open_source` spec
                    such as ``kitti-raw:../shared/data/kitti_raw/2011_09_26``; default ``data.root``)
``kitti_odometry``  ``sequences`` (e.g. ``["01", ..., "21"]``) or ``split`` (train | test); ``root``
``nuscenes``        ``version`` (v1.0-trainval | v1.0-mini), ``scenes`` (names) or ``split`` (a devkit
                    split name: train | val | mini_train | mini_val), ``root``
``mix``             ``parts``: a list of split sections, each with its own ``source`` key (any source but
                    ``mix``), concatenated (:class:`ConcatSource`), e.g. simulated randomized rigs plus real
                    frames as homography rigs; ``repeat`` weighs a small part up
every source        ``stride`` (take every n-th frame), ``limit`` (at most this many frames),
                    ``cache`` (keep loaded frames in memory: small sets, e.g. the simulator on a CPU),
                    ``repeat`` (list every frame this many times per epoch; with ``homography_deg`` each copy
                    gets its own rotation),
                    ``homography_deg`` (rotate each camera by a fresh random rotation of up to this many
                    degrees about each axis per frame and epoch -- a new rig, exactly: image warped by
                    K R K^-1, T_gt' = R T_gt; :mod:`robustcalib.data.augment`; a number or [rx, ry, rz]),
                    ``mirror`` (true: half the frames, drawn per frame and epoch, reflected left-right -- the
                    points y -> -y, the images flipped, each camera on the mirrored side of the LiDAR)
                    ``zoom`` ([lo, hi]: each camera sees a random window of its image per frame and epoch, of
                    a share of the width uniform in [lo, hi] and the image's aspect -- a camera with a longer
                    focal length, exactly: principal point moved, size cut; :mod:`robustcalib.data.augment`)
==================  ===================================================================================
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path

import numpy as np

from robustcalib.data.samples import CalibrationDataset, frame_cameras, varies_per_epoch
from robustcalib.errors import RobustCalibError, fail

COMMON_KEYS = {"stride", "limit", "cache", "root", "homography_deg", "repeat", "mirror", "zoom"}
SOURCE_KEYS = {
    "simulator": {"seed", "n_frames", "rig", "render_scale", "frames_per_scene", "shadows", "rig_ranges", "cache_dir",
                  "route", "dt"},
    "rig": {"path"},
    "kitti_odometry": {"sequences", "split"},
    "nuscenes": {"version", "scenes", "split"},
    "mix": {"parts"},
}


class SubsetSource:
    """Frames ``indices`` of another source (same interface)."""

    def __init__(self, source, indices):
        self.source, self.indices = source, list(indices)
        self.camera_names = list(source.camera_names)

    def __len__(self):
        return len(self.indices)

    def __getitem__(self, i):
        return self.source[self.indices[i]]

    def frame_cameras(self, i):
        return frame_cameras(self.source, self.indices[i])

    def varies_per_epoch(self, i):
        return varies_per_epoch(self.source, self.indices[i])

    def set_epoch(self, epoch: int):
        getattr(self.source, "set_epoch", lambda e: None)(epoch)


class RepeatSource:
    """Every frame of another source listed ``repeat`` times (index ``i`` -> frame ``i % len(source)``)."""

    def __init__(self, source, repeat: int):
        self.source, self.repeat = source, int(repeat)
        self.camera_names = list(source.camera_names)

    def __len__(self):
        return len(self.source) * self.repeat

    def __getitem__(self, i):
        return self.source[i % len(self.source)]

    def frame_cameras(self, i):
        return frame_cameras(self.source, i % len(self.source))

    def varies_per_epoch(self, i):
        return varies_per_epoch(self.source, i % len(self.source))

    def set_epoch(self, epoch: int):
        getattr(self.source, "set_epoch", lambda e: None)(epoch)


class ConcatSource:
    """The frames of several sources one after the other (``data.source: mix``).

    Each frame keeps the cameras of its own part (:meth:`frame_cameras`; ``camera_names`` is their union), so a
    simulated ``cam`` and a KITTI ``image_02`` can share one training set. ``set_epoch`` and
    :meth:`varies_per_epoch` reach every part (homography rigs draw new rotations each epoch).
    """

    def __init__(self, parts):
        self.parts = list(parts)
        self._index = [(k, j) for k, part in enumerate(self.parts) for j in range(len(part))]
        self.camera_names = list(dict.fromkeys(c for part in self.parts for c in part.camera_names))

    def __len__(self):
        return len(self._index)

    def __getitem__(self, i):
        k, j = self._index[i]
        return self.parts[k][j]

    def frame_cameras(self, i) -> list:
        k, j = self._index[i]
        return frame_cameras(self.parts[k], j)

    def varies_per_epoch(self, i) -> bool:
        k, j = self._index[i]
        return varies_per_epoch(self.parts[k], j)

    def set_epoch(self, epoch: int) -> None:
        for part in self.parts:
            getattr(part, "set_epoch", lambda e: None)(epoch)


class CachedSource:
    """Keeps up to ``max_frames`` loaded frames in memory (per process; DataLoader workers each hold theirs)."""

    def __init__(self, source, max_frames: int = 100000):
        self.source, self.max_frames, self._cache = source, max_frames, OrderedDict()
        self.camera_names = list(source.camera_names)

    def __len__(self):
        return len(self.source)

    def frame_cameras(self, i):
        return frame_cameras(self.source, i)

    def __getitem__(self, i):
        if i not in self._cache:
            self._cache[i] = self.source[i]
            while len(self._cache) > self.max_frames:
                self._cache.popitem(last=False)
        return self._cache[i]


def split_spec(data_cfg: dict, split: str) -> dict:
    """The settings of one split: the split section merged over ``data.root``; unknown keys are errors."""
    if split not in ("train", "val"):
        raise ValueError(f"split must be 'train' or 'val', got {split!r}")
    source = data_cfg["source"]
    spec = {"root": data_cfg.get("root"), **(data_cfg.get(split) or {})}
    allowed = SOURCE_KEYS[source] | COMMON_KEYS
    unknown = sorted(set(spec) - allowed)
    if unknown:
        raise fail(data_cfg.get("_where", f"config data.{split}"),
                   f"unknown key(s) {unknown} for source '{source}' (allowed: {sorted(allowed)})")
    return spec


def build_source(data_cfg: dict, split: str):
    """A :class:`~robustcalib.data.frame.FrameSource` for ``split`` ("train" or "val")."""
    spec = split_spec(data_cfg, split)
    source = data_cfg["source"]
    where = data_cfg.get("_where", f"config data.{split}")
    if source == "simulator":
        from robustcalib.sim.source import SimulatedSource

        kw = {k: spec[k] for k in SOURCE_KEYS["simulator"] if k in spec}
        kw.setdefault("seed", 0 if split == "train" else 1)
        kw.setdefault("n_frames", 100)
        src = SimulatedSource(**kw)
    elif source == "rig":
        from robustcalib.data.sources import FORMATS, open_source

        path = spec.get("path") or spec.get("root")
        if not path:
            raise fail(where, "source 'rig' needs 'path' (rig.yaml) or data.root")
        fmt, colon, rest = str(path).partition(":")  # "kitti-raw:<folder>" etc., or a rig.yaml / its folder
        src = open_source(Path(rest).expanduser(), format=fmt) if colon and fmt in FORMATS else \
            open_source(Path(str(path)).expanduser())
    elif source == "mix":
        src = ConcatSource(build_source(_part(data_cfg, part, split, k), split) for k, part in
                           enumerate(_parts(spec.get("parts"), where)))
    elif source == "kitti_odometry":
        from robustcalib.data.kitti import read_kitti_odometry

        if not spec.get("root"):
            raise fail(where, "source 'kitti_odometry' needs data.root (the folder holding sequences/)")
        seqs = spec.get("sequences")
        seqs = [f"{int(s):02d}" if isinstance(s, int) else str(s) for s in seqs] if seqs else None
        src = read_kitti_odometry(spec["root"], sequences=seqs, split=spec.get("split"))
    elif source == "nuscenes":
        from robustcalib.data.nuscenes import read_nuscenes

        if not spec.get("root"):
            raise fail(where, "source 'nuscenes' needs data.root (the nuScenes dataroot)")
        scenes = spec.get("scenes")
        if spec.get("split"):
            try:
                from nuscenes.utils.splits import create_splits_scenes
            except ImportError:
                raise fail(where, "nuScenes splits need nuscenes-devkit (pip install robustcalib[nuscenes])") from None
            splits = create_splits_scenes()
            if spec["split"] not in splits:
                raise fail(where, f"unknown nuScenes split '{spec['split']}' (known: {sorted(splits)})")
            scenes = splits[spec["split"]]
        src = read_nuscenes(spec["root"], version=spec.get("version", "v1.0-trainval"),
                            cameras=data_cfg.get("cameras"), scenes=scenes)
    else:  # validated by the config already
        raise fail(where, f"unknown source '{source}'")
    stride, limit = int(spec.get("stride") or 1), spec.get("limit")
    if stride > 1 or limit:
        idx = list(range(0, len(src), stride))[: int(limit) if limit else None]
        src = SubsetSource(src, idx)
    if spec.get("cache"):
        src = CachedSource(src)
    if spec.get("repeat") is not None:  # after the cache (one copy in memory), before the homography (new rigs)
        if isinstance(spec["repeat"], bool) or not isinstance(spec["repeat"], int) or spec["repeat"] < 1:
            raise fail(where, f"repeat must be a whole number >= 1, got {spec['repeat']!r}")
        src = RepeatSource(src, spec["repeat"])
    if spec.get("homography_deg"):  # outermost: the cache keeps the original frames, each epoch warps afresh
        from robustcalib.data.augment import HomographyRigSource

        src = HomographyRigSource(src, _degrees(spec["homography_deg"], where), seed=0 if split == "train" else 1)
    if spec.get("zoom") is not None:  # after the homography (its black corners may be cut), before the mirror
        from robustcalib.data.augment import ZoomRigSource

        try:
            src = ZoomRigSource(src, spec["zoom"], seed=0 if split == "train" else 1)
        except RobustCalibError as exc:  # name the config section too
            raise fail(where, str(exc)) from None
    if spec.get("mirror") is not None:
        if not isinstance(spec["mirror"], bool):
            raise fail(where, f"mirror must be true or false, got {spec['mirror']!r}")
        if spec["mirror"]:
            from robustcalib.data.augment import MirrorRigSource

            src = MirrorRigSource(src, seed=0 if split == "train" else 1)
    return src


def _parts(parts, where) -> list:
    """``mix``'s ``parts``: a non-empty list of mappings, each naming a non-mix ``source``."""
    if not isinstance(parts, list) or not parts:
        raise fail(where, "source 'mix' needs 'parts': a list of split sections, each with a 'source' key")
    for k, part in enumerate(parts):
        if not isinstance(part, dict) or part.get("source") not in set(SOURCE_KEYS) - {"mix"}:
            raise fail(f"{where}.parts[{k}]", "must be a mapping with 'source' one of "
                       f"{sorted(set(SOURCE_KEYS) - {'mix'})}, got {part!r}")
    return parts


def _part(data_cfg: dict, part: dict, split: str, k: int) -> dict:
    """The data config that builds part ``k`` of a mix: its source and its section as the split's."""
    section = {key: v for key, v in part.items() if key != "source"}
    return {**data_cfg, "source": part["source"], split: section, "_where": f"config data.{split}.parts[{k}]"}


def _degrees(value, where):
    """``homography_deg``: a number or a list of 3 numbers (checked further by HomographyRigSource)."""
    values = value if isinstance(value, (list, tuple)) else [value]
    if len(values) not in (1, 3) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        raise fail(where, f"homography_deg must be a number or [rx, ry, rz] in degrees, got {value!r}")
    return list(values) if len(values) == 3 else float(values[0])


def build_dataset(cfg: dict, split: str, source=None) -> CalibrationDataset:
    """Training samples (fresh decalibrations every epoch) or validation samples (a fixed table).

    Validation perturbations come from ``data.val_perturbations`` (a CSV, created on first use) or are
    drawn from ``seed + 1`` so every validation of a run sees the same ones.
    """
    from robustcalib.geometry.perturbation import load_or_create_perturbations, sample_perturbations

    d = cfg["data"]
    source = build_source(d, split) if source is None else source
    kw = dict(image_size=d["image_size"], cameras=d["cameras"], max_points=d["max_points"], fast_path=d["fast_path"],
              max_translation=d["max_translation"], max_rotation_deg=d["max_rotation_deg"], max_depth=d["max_depth"])
    if split == "train":
        return CalibrationDataset(source, seed=cfg["seed"], color_jitter=d["color_jitter"],
                                  intensity_gamma=d["intensity_gamma"], mismatch=d["mismatch"],
                                  sharpness=d["sharpness"], noise_std=d["noise_std"], **kw)
    n = len(CalibrationDataset(source, **kw))
    if d["val_perturbations"]:
        table = load_or_create_perturbations(d["val_perturbations"], n, d["max_translation"], d["max_rotation_deg"],
                                             cfg["seed"] + 1)
        if len(table) < n:
            raise fail(d["val_perturbations"], f"has {len(table)} perturbations, validation needs {n}")
    else:
        table = sample_perturbations(n, d["max_translation"], d["max_rotation_deg"], rng=cfg["seed"] + 1)
    return CalibrationDataset(source, perturbations=table, seed=cfg["seed"] + 1, **kw)


def validation_indices(n: int, limit: int | None) -> np.ndarray:
    """Evenly spread ``limit`` of ``n`` validation samples (all when ``limit`` is None)."""
    if not limit or limit >= n:
        return np.arange(n)
    return np.linspace(0, n - 1, int(limit)).round().astype(int)
