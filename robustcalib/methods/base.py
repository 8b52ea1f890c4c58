"""What every calibration method plug-in receives: :class:`MethodContext` (model, config, device, seed).

A **per-frame** method is a function ``estimate_frame(frame, camera, T_init, ctx) -> (4, 4)`` raising
:class:`~robustcalib.errors.RobustCalibError` for a frame it cannot use; a **joint** method sees all the
frames of a camera at once (:mod:`robustcalib.methods.joint`). :mod:`robustcalib.methods.registry` names
the pipelines; :mod:`robustcalib.evaluation.calibrate` orchestrates them. No method imports calibrate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch


@dataclass
class MethodContext:
    """What a method may use: the loaded PoseNet and its config, device, checkpoint path, limits."""

    posenet: torch.nn.Module | None = None
    cfg: dict = field(default_factory=dict)
    device: str = "cpu"
    checkpoint: str | None = None
    min_points: int = 20
    seed: int = 0
    #: the checkpoint's measured model limit (robustcalib.evaluation.model_limit) or None; used by the
    #: miscalibration check only
    model_limit: dict | None = None

    @property
    def image_size(self) -> tuple[int, int]:
        return tuple(self.cfg.get("data", {}).get("image_size", (256, 512)))

    def data(self, key, default=None):
        return self.cfg.get("data", {}).get(key, default)
