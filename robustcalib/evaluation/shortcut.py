"""Shortcut data check (no training): can the decalibration be told from the LiDAR channels alone?

A network that sees the pseudo-image can learn whatever the LiDAR channels reveal about ``dT`` without looking at
the image. On data from one fixed rig they reveal a lot: the road sits at a fixed height and tilt in camera
coordinates, so the camera-frame ground plane under ``T_init = dT @ T_gt`` tells ``rx``, ``rz`` and ``ty`` of
``dT`` directly (the shipped model learned exactly that, issue 10). This check measures it on the training
samples of a dataset:

* per sample, LiDAR-only features under ``T_init`` (:func:`lidar_features`): a RANSAC ground-plane fit of the
  camera-frame points that land in the image (unit normal and offset) and per-region statistics of the
  pseudo-image's x, y, z and intensity channels (occupancy and mean over occupied pixels, a
  ``regions[0] x regions[1]`` grid);
* a linear ridge regression (features mapped to normal scores by a quantile transform, so that the odd failed
  plane fit cannot wreck a fold by extrapolation; the ridge weight chosen per axis by inner cross-validation)
  from features to the 6 decalibration components, scored on held-out folds grouped by frame
  (so a frame's own look cannot be memorised): R^2 per axis;
* **pass** when ``R^2 < threshold`` (0.1) on every axis: a linear read-out of the LiDAR explains under 10 % of
  the variance of every decalibration axis. A failure is a shortcut; a pass is necessary, not sufficient
  (a network is not linear).

For a rig drawn per scene, the best linear read-out of, e.g., ``rx`` from the ground tilt reaches about
``var(decalibration) / (var(rig tilt) + var(decalibration))``: uniform +-1 deg against +-5 deg of rig tilt gives
1/26 = 0.04; +-10 cm against +-0.3 m of camera height gives 0.1 -- the rig must vary far more than ``dT``.
"""

from __future__ import annotations

import numpy as np
import torch

from robustcalib.errors import fail

AXES = ("tx", "ty", "tz", "rx", "ry", "rz")
THRESHOLD = 0.1
PLANE_FEATURES = ("plane_nx", "plane_ny", "plane_nz", "plane_offset")
CHANNELS = ("x", "y", "z", "intensity")


def _sklearn():
    try:
        from sklearn import linear_model, metrics, model_selection, pipeline, preprocessing
    except ImportError:
        raise fail("shortcut check", "needs scikit-learn (pip install scikit-learn)") from None
    return linear_model, metrics, model_selection, pipeline, preprocessing


def feature_names(regions=(2, 3)) -> list:
    names = list(PLANE_FEATURES)
    for r in range(regions[0]):
        for c in range(regions[1]):
            names += [f"r{r}c{c}_occupancy"] + [f"r{r}c{c}_{ch}" for ch in CHANNELS]
    return names


def ground_plane(points_cam: np.ndarray, seed: int = 0, threshold: float = 0.1, trials: int = 256,
                 max_tilt_deg: float = 30.0) -> np.ndarray:
    """RANSAC ground plane of camera-frame points ``(M, 3)`` -> ``(nx, ny, nz, offset)``: the plane ``n . p = offset``
    with the most points within ``threshold`` (m) among ``trials`` random 3-point planes whose normal is within
    ``max_tilt_deg`` of camera y (a road, not a facade: camera y is down, give or take a few degrees, for every
    vehicle camera -- front, side or rear), refined by least squares (SVD) on its inliers.

    The normal is oriented along camera y (``ny > 0``), so the offset is the camera centre's height over the plane
    (m). NaN for fewer than 10 points or no candidate plane. Vectorised over trials (sklearn's RANSACRegressor
    costs ~0.2 s a sample here).
    """
    pts = np.asarray(points_cam, dtype=np.float64)
    if len(pts) < 10:
        return np.full(4, np.nan)
    rng = np.random.default_rng(seed)
    tri = pts[rng.integers(0, len(pts), size=(trials, 3))]          # (T, 3 points, 3)
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normals, axis=1)
    ok = length > 1e-9                                               # degenerate (collinear) triplets drop out
    normals = normals[ok] / length[ok, None]
    ok_tilt = np.abs(normals[:, 1]) >= np.cos(np.radians(max_tilt_deg))
    if not ok_tilt.any():
        return np.full(4, np.nan)
    normals, first = normals[ok_tilt], tri[ok][ok_tilt, 0]
    offsets = np.einsum("tj,tj->t", normals, first)
    inliers = np.abs(pts @ normals.T - offsets) < threshold          # (M, T)
    best = inliers[:, int(inliers.sum(axis=0).argmax())]
    centre = pts[best].mean(axis=0)
    normal = np.linalg.svd(pts[best] - centre, full_matrices=False)[2][-1]
    normal = normal if normal[1] >= 0 else -normal
    return np.r_[normal, normal @ centre]


def lidar_features(sample: dict, regions=(2, 3), max_depth: float = 80.0, seed: int = 0) -> np.ndarray:
    """LiDAR-only features of one :func:`~robustcalib.data.samples.make_sample` sample under its ``T_init``.

    Returns ``(len(feature_names(regions)),)`` float64: the ground plane (:func:`ground_plane`) of the points
    that project into the network image, then per region occupancy (fraction of pixels holding a point) and the
    mean of the pseudo-image's x, y, z (m) and intensity channels over occupied pixels (NaN when empty).
    """
    from robustcalib.geometry.projection import build_pseudo_image, project_lidar

    H, W = sample["rgb"].shape[-2:]
    pts, T, K, dist = sample["points"][None], sample["T_init"][None], sample["K"][None], sample["distortion"][None]
    proj = project_lidar(pts, T, K, dist, (H, W), max_depth, model=sample["model"][None] if "model" in sample else None)
    cam = proj["points_cam"][0][proj["valid"][0]].double().numpy()
    pseudo = build_pseudo_image(torch.zeros(1, 3, H, W), pts, T, K, dist, max_depth=max_depth)[0, 3:].double()
    occupied = pseudo[2] > 0
    feats = [ground_plane(cam, seed)]
    rows = np.linspace(0, H, regions[0] + 1).round().astype(int)
    cols = np.linspace(0, W, regions[1] + 1).round().astype(int)
    for r in range(regions[0]):
        for c in range(regions[1]):
            m = occupied[rows[r]:rows[r + 1], cols[c]:cols[c + 1]]
            vals = pseudo[:, rows[r]:rows[r + 1], cols[c]:cols[c + 1]][:, m]
            means = vals.mean(dim=1).numpy() if m.any() else np.full(4, np.nan)
            feats.append(np.concatenate([[float(m.double().mean())], means]))
    return np.concatenate(feats)


def collect(dataset, samples: int = 400, per_frame: int = 4, regions=(2, 3), seed: int = 0) -> dict:
    """Features and targets of ``samples`` training samples: ``ceil(samples / per_frame)`` (frame, camera)
    pairs spread evenly over ``dataset`` (a :class:`~robustcalib.data.samples.CalibrationDataset`), each
    decalibrated ``per_frame`` times (epochs 0, 1, ...: the draws training would see).

    Returns ``{"X" (n, F), "y" (n, 6) perturbations (m, rad), "groups" (n,) pair index, "names"}``.
    """
    n_pairs = len(dataset)
    if n_pairs == 0:
        raise fail("shortcut check", "the dataset has no (frame, camera) pair")
    want = int(np.ceil(samples / per_frame))
    pairs = np.unique(np.linspace(0, n_pairs - 1, min(want, n_pairs)).round().astype(int))
    X, y, groups = [], [], []
    for p in pairs:
        for e in range(per_frame):
            if len(X) >= samples:
                break
            dataset.set_epoch(e)
            s = dataset[int(p)]
            X.append(lidar_features(s, regions, dataset.max_depth, seed))
            y.append(s["perturbation"].double().numpy())
            groups.append(int(p))
    return {"X": np.array(X), "y": np.array(y), "groups": np.array(groups), "names": feature_names(regions)}


def shortcut_r2(X: np.ndarray, y: np.ndarray, groups: np.ndarray, folds: int = 5,
                threshold: float = THRESHOLD) -> dict:
    """Held-out R^2 per axis of a ridge regression ``X -> y`` (module docstring).

    Returns ``{"r2": {axis: float}, "passed": bool, "flagged": [axes with R^2 >= threshold], "threshold",
    "n_samples", "n_groups", "folds"}``. Features that are NaN (an empty region, no ground fit) are replaced by
    the column's mean over the training fold (by an imputer inside the pipeline).
    """
    linear_model, metrics, model_selection, pipeline, preprocessing = _sklearn()
    from sklearn.impute import SimpleImputer

    X, y = np.asarray(X, dtype=np.float64), np.asarray(y, dtype=np.float64)
    n_groups = len(np.unique(groups))
    folds = min(int(folds), n_groups)
    if folds < 2 or len(X) < 10:
        raise fail("shortcut check", f"need at least 10 samples from 2 frames, got {len(X)} from {n_groups}")
    X = X[:, ~np.all(np.isnan(X), axis=0)]  # a feature that never exists (e.g. no intensity) carries nothing
    model = pipeline.make_pipeline(SimpleImputer(), preprocessing.QuantileTransformer(
                                       n_quantiles=min(100, len(X)), output_distribution="normal"),
                                   linear_model.RidgeCV(alphas=np.logspace(-3, 4, 15), alpha_per_target=True))
    pred = model_selection.cross_val_predict(model, X, y, groups=groups, cv=model_selection.GroupKFold(folds))
    r2 = metrics.r2_score(y, pred, multioutput="raw_values")
    flagged = [a for a, v in zip(AXES, r2) if v >= threshold]
    return {"r2": {a: float(v) for a, v in zip(AXES, r2)}, "passed": not flagged, "flagged": flagged,
            "threshold": float(threshold), "n_samples": int(len(X)), "n_groups": int(n_groups), "folds": int(folds)}


def shortcut_check(dataset, samples: int = 400, per_frame: int = 4, folds: int = 5, threshold: float = THRESHOLD,
                   regions=(2, 3), seed: int = 0) -> dict:
    """:func:`collect` then :func:`shortcut_r2` on a training dataset; the result of the latter plus ``"features"``."""
    data = collect(dataset, samples, per_frame, regions, seed)
    return dict(shortcut_r2(data["X"], data["y"], data["groups"], folds, threshold), features=data["names"])


def format_shortcut(result: dict, label: str = "") -> str:
    """One markdown table row block: R^2 per axis and the verdict."""
    cells = " | ".join(f"{result['r2'][a]:.3f}" for a in AXES)
    verdict = "pass" if result["passed"] else "SHORTCUT (" + ", ".join(result["flagged"]) + ")"
    return "\n".join([f"| data | samples / frames | {' | '.join('R² ' + a for a in AXES)} | verdict |",
                      "|---" * 9 + "|",
                      f"| {label} | {result['n_samples']} / {result['n_groups']} | {cells} | {verdict} |"])
