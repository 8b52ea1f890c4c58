"""The fast data path (``data.fast_path``: per-pair cache of the resized image, K and a conservative point
superset) gives the legacy samples point for point, and a fixed-seed training run the same losses."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from toy_frames import TINY, ToyPlanes  # noqa: E402

from robustcalib.config import load_config  # noqa: E402
from robustcalib.data.frame import Camera, Frame  # noqa: E402
from robustcalib.data.samples import CalibrationDataset, prepare_view  # noqa: E402
from robustcalib.engine.train import train  # noqa: E402

BASE = np.array([[0.0, -1, 0, 0.05], [0, 0, -1, -0.08], [1, 0, 0, -0.27], [0, 0, 0, 1]])


class Cloud360:
    """Frames of a 360-degree cloud with many points close to the camera (where a 10 cm shift moves a point
    across the image) and near the depth limits; one camera, optionally distorted and skewed."""

    camera_names = ["cam"]

    def __init__(self, n_frames=3, distortion=(), skew=0.0):
        K = np.array([[60.0, skew, 47.5], [0, 55.0, 31.5], [0, 0, 1]])
        self.cam = Camera("cam", 96, 64, K, BASE, np.asarray(distortion, np.float64))
        self.n = n_frames

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        rng = np.random.default_rng(i)
        n = 20000
        az, el = rng.uniform(-np.pi, np.pi, n), rng.uniform(-0.6, 0.3, n)
        r = np.concatenate([rng.uniform(0.05, 1.5, n // 4), rng.uniform(1.5, 85, n - n // 4)])
        pts = np.column_stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el),
                               rng.uniform(0, 1, n)]).astype(np.float32)
        image = rng.integers(0, 255, (64, 96, 3), dtype=np.uint8)
        return Frame(pts, {"cam": image}, {"cam": self.cam}, name=f"cloud/{i}")


@pytest.mark.parametrize("distortion,skew", [((), 0.0), ((), 3.0), ((-0.2, 0.05, 0.001, 0.0, 0.0), 0.0)])
def test_fast_samples_equal_legacy_samples(distortion, skew):
    src = Cloud360(distortion=distortion, skew=skew)
    kw = dict(image_size=(32, 48), max_points=None, max_translation=0.1, max_rotation_deg=1.0, seed=3)
    fast, legacy = CalibrationDataset(src, **kw), CalibrationDataset(src, fast_path=False, **kw)
    for epoch in range(12):  # 36 decalibrations per pair set
        fast.set_epoch(epoch), legacy.set_epoch(epoch)
        for i in range(len(src)):
            a, b = fast[i], legacy[i]
            assert len(a["points"]) > 100
            for k in ("rgb", "points", "K", "distortion", "T_gt", "T_init", "perturbation"):
                assert torch.equal(a[k], b[k]), (k, epoch, i)
    # and the cache is a real saving: the superset is a small part of the scan
    view = fast.view(0)
    assert len(view["points"]) < 0.5 * len(src[0].points)


def test_superset_is_what_makes_them_equal():
    # the same comparison with a too small bound for the decalibration loses points: the test above can fail
    src = Cloud360()
    view = prepare_view(src[0], "cam", (32, 48), superset=(0.0, 0.0, 0.1, 80.0))
    ds = CalibrationDataset(src, (32, 48), max_points=None, seed=3, fast_path=False)
    lost = 0
    for epoch in range(4):
        ds.set_epoch(epoch)
        full = ds[0]["points"]
        lost += len(full) - int((full[:, None, :] == view["points"][None]).all(-1).any(1).sum())
    assert lost > 0


def test_fixed_seed_run_has_the_same_losses(tmp_path):
    """Legacy (full-frame samples, NCHW) vs default (cached views, channels_last): the same samples; the
    convolutions differ only in summation order, so the losses agree to float rounding -- which SGD amplifies a
    little per step: over 4 steps up to ~1e-5 relative was seen on one machine, 2e-4 on an AMD EPYC (AVX-512) one
    (different samples or a different point subset change the loss by percent). The first step, before any
    update, agrees to float rounding on both."""
    cfg = lambda fast: load_config(None, TINY + ["train.batch_size=2", "train.iterations=4", "train.val_every=0",  # noqa: E731
                                                 "train.ckpt_every=100", "train.image_every=0",
                                                 f"data.fast_path={str(fast).lower()}",
                                                 f"train.channels_last={str(fast).lower()}"])
    torch.set_num_threads(1)
    runs = {fast: train(cfg(fast), tmp_path / str(fast), train_source=ToyPlanes(0, 4, 600)) for fast in (True, False)}
    la, lb = ([s[1]["loss"] for s in r["trainer"].loss_history] for r in runs.values())
    assert len(la) == 4 and la[0] == pytest.approx(lb[0], rel=1e-5)
    assert la == pytest.approx(lb, rel=1e-3, abs=1e-6)
