"""Decalibration (paper Sec. 3.2): ``T_init = dT @ T_gt`` with ``dT`` drawn per axis, applied in the camera frame.

A perturbation is a 6-vector ``(tx, ty, tz, rx, ry, rz)`` (metres, radians, the project's intrinsic-XYZ
Euler convention, see :mod:`robustcalib.geometry.transforms`), each component uniform in
``[-max_translation, max_translation]`` / ``[-max_rotation, max_rotation]``. Fixed perturbation files make
evaluation exactly repeatable: CSV ``id,tx,ty,tz,rx,ry,rz`` written with Python's shortest round-trip float
repr, so reading them back gives the same float64 bits.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from robustcalib.errors import fail
from robustcalib.geometry.transforms import pose_to_matrix_np

CSV_HEADER = ["id", "tx", "ty", "tz", "rx", "ry", "rz"]


def sample_perturbations(n: int, max_translation: float = 0.10, max_rotation_deg: float = 1.0,
                         rng: np.random.Generator | int | None = None) -> np.ndarray:
    """Draw ``n`` perturbations ``(n, 6)``: translation uniform in +-max_translation (m) per axis, rotation
    uniform in +-max_rotation_deg (degrees, returned in radians) per axis.

    >>> p = sample_perturbations(1000, 0.1, 1.0, rng=0)
    >>> p.shape, bool(np.abs(p[:, :3]).max() <= 0.1), bool(np.abs(p[:, 3:]).max() <= np.radians(1.0))
    ((1000, 6), True, True)
    """
    rng = np.random.default_rng(rng)
    t = rng.uniform(-max_translation, max_translation, size=(n, 3))
    r = rng.uniform(-np.radians(max_rotation_deg), np.radians(max_rotation_deg), size=(n, 3))
    return np.concatenate([t, r], axis=1)


def apply_perturbation(T_gt: np.ndarray, perturbation) -> np.ndarray:
    """``T_init = pose_to_matrix(perturbation) @ T_gt`` (the perturbation acts in the camera frame)."""
    return pose_to_matrix_np(perturbation) @ np.asarray(T_gt, dtype=np.float64)


def write_perturbations(path, perturbations: np.ndarray, ids=None) -> Path:
    """Write ``(n, 6)`` perturbations as CSV ``id,tx,ty,tz,rx,ry,rz`` (bit-exact round trip)."""
    path = Path(path)
    perturbations = np.asarray(perturbations, dtype=np.float64)
    ids = list(range(len(perturbations))) if ids is None else list(ids)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CSV_HEADER)
        for i, row in zip(ids, perturbations):
            w.writerow([i] + [repr(float(x)) for x in row])
    tmp.replace(path)
    return path


def read_perturbations(path):
    """Read a perturbation CSV -> ``(ids list[str], (n, 6) float64)``; one-line errors for malformed files."""
    path = Path(path)
    if not path.is_file():
        raise fail(path, "perturbation file not found")
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows or [c.strip() for c in rows[0]] != CSV_HEADER:
        raise fail(path, f"header must be {','.join(CSV_HEADER)}")
    ids, values = [], []
    for line_no, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != 7:
            raise fail(path, f"line {line_no}: expected 7 columns, got {len(row)}")
        try:
            vals = [float(x) for x in row[1:]]
        except ValueError:
            raise fail(path, f"line {line_no}: non-numeric value") from None
        if not np.all(np.isfinite(vals)):
            raise fail(path, f"line {line_no}: NaN or Inf value")
        ids.append(row[0])
        values.append(vals)
    if not values:
        raise fail(path, "no perturbations in file")
    return ids, np.asarray(values, dtype=np.float64)


def load_or_create_perturbations(path, n: int, max_translation: float, max_rotation_deg: float, seed: int):
    """Reuse ``path`` when it exists (as LCCNet does), else draw ``n`` from ``seed`` and write it first."""
    path = Path(path)
    if not path.exists():
        write_perturbations(path, sample_perturbations(n, max_translation, max_rotation_deg, rng=seed))
    return read_perturbations(path)[1]
