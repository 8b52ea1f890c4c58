"""The miscalibration check's *model limit*: how large a correction a checkpoint proposes on a correctly
calibrated rig that it never trained on.

Why: a learned model's error on a new rig is mostly systematic -- the same on every frame of that rig (the rig's
appearance, the sensor's intensity scale, the mount). Aggregating frames shrinks the frame-to-frame scatter
(``spread / sqrt(n)`` in :func:`~robustcalib.evaluation.calibrate.miscalibration_check`) but not that bias, so a
model that proposes 0.45 deg on every frame of a correct rig made the check say "LOOKS MISCALIBRATED". A
correction no larger than what the model proposes on correct rigs is no evidence of a miscalibration.

The limit is measured, never typed: ``benchmarks/monitor_limit.py --checkpoint CKPT --write`` calibrates real
rigs at their true extrinsic (the "null" runs), takes the largest correction norm over its tuning sets, and
writes it beside the checkpoint as ``<stem>.limit.yaml``::

    checkpoint_sha256: 3f1c...        # the file it was measured for; another file's limit is not used
    translation_cm: 6.12              # largest |t| of a null correction on the tuning sets
    rotation_deg: 0.53                # largest rotation angle of a null correction
    measured: {sets: [...], command: ..., ...}

A checkpoint without that file (a model you trained yourself) has no model limit: the check then uses its
thresholds and the spread only, and ``result.yaml`` says ``model_limit: null``.
"""

from __future__ import annotations

import hashlib
import warnings
from pathlib import Path

import yaml

from robustcalib.data.io import read_yaml_mapping
from robustcalib.errors import fail

__all__ = ["limit_path", "read_model_limit", "write_model_limit", "file_sha256"]


def limit_path(checkpoint) -> Path:
    """``robustcalib/weights/crossmodal.pt`` -> ``robustcalib/weights/crossmodal.limit.yaml``."""
    checkpoint = Path(checkpoint)
    return checkpoint.with_name(checkpoint.stem + ".limit.yaml")


def file_sha256(path) -> str:
    """Hex SHA-256 of a file, read in 1 MiB blocks (hashlib: the standard library's digest)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_model_limit(checkpoint) -> dict | None:
    """``{"translation_cm", "rotation_deg", "file"}`` from the checkpoint's ``.limit.yaml``, or ``None`` when there
    is none. A limit measured for another file (its SHA-256 differs: the checkpoint was retrained or replaced)
    is ignored with a warning; a malformed file is a one-line error naming it."""
    path = limit_path(checkpoint)
    if not path.is_file():
        return None
    doc = read_yaml_mapping(path, "model limit file")
    try:
        limit = {k: float(doc[k]) for k in ("translation_cm", "rotation_deg")}
        sha = str(doc["checkpoint_sha256"])
    except (KeyError, TypeError, ValueError) as exc:
        raise fail(path, f"needs numbers translation_cm, rotation_deg and a checkpoint_sha256 ({exc!r})") from None
    if min(limit.values()) < 0:
        raise fail(path, f"limits must be >= 0, got {limit}")
    if sha != file_sha256(checkpoint):
        warnings.warn(f"{path}: measured for another checkpoint file (SHA-256 differs); no model limit used",
                      stacklevel=2)
        return None
    return {**limit, "file": str(path)}


def write_model_limit(checkpoint, translation_cm: float, rotation_deg: float, **measured) -> Path:
    """Write ``<stem>.limit.yaml`` beside ``checkpoint`` (see the module docstring); ``measured``: how."""
    path = limit_path(checkpoint)
    doc = {"checkpoint_sha256": file_sha256(checkpoint), "translation_cm": round(float(translation_cm), 3),
           "rotation_deg": round(float(rotation_deg), 4), "measured": measured}
    path.write_text(yaml.safe_dump(doc, sort_keys=False, width=120))
    return path
