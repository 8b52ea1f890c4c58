"""robustcalib.models: PoseNet (the only network inference needs), IntensityNet and DepthNet (training only).

``build_model(cfg)`` builds the training container from a full config (see :mod:`robustcalib.config`);
``build_posenet_from_config(cfg)`` builds PoseNet alone. Checkpoints: :mod:`robustcalib.engine.checkpoint`
(``load_posenet(path)``, ``load_dense_nets(path)``).
"""

from __future__ import annotations

import torch
import torch.nn as nn

from robustcalib.models.dense_heads import DepthNet, IntensityNet, build_depthnet, build_intensitynet
from robustcalib.errors import fail
from robustcalib.models.posenet import PoseNet, build_posenet
from robustcalib.models.posenet_corr import CorrelationPoseNet, build_correlation_posenet

__all__ = ["PoseNet", "CorrelationPoseNet", "IntensityNet", "DepthNet", "RobustCalibModel", "build_model",
           "build_posenet_from_config", "build_dense_from_config"]


#: ``model.posenet.fusion`` -> builder: early = the paper's one encoder on the 7-channel pseudo-image;
#: correlation = separate image / LiDAR encoders and a cost volume (:mod:`robustcalib.models.posenet_corr`)
POSENET_BUILDERS = {"early": build_posenet, "correlation": build_correlation_posenet}


def build_posenet_from_config(cfg: dict) -> PoseNet:
    """PoseNet from a full config (``model.posenet`` + ``model.coord_scale``; ``fusion`` picks the variant)."""
    pcfg = {**cfg["model"]["posenet"], "coord_scale": cfg["model"]["coord_scale"]}
    fusion = pcfg.get("fusion", "early")
    if fusion not in POSENET_BUILDERS:
        raise fail("model.posenet.fusion", f"must be one of {sorted(POSENET_BUILDERS)}, got '{fusion}'")
    return POSENET_BUILDERS[fusion](pcfg)


def build_dense_from_config(cfg: dict) -> dict:
    """``{"intensitynet": ..., "depthnet": ...}`` for the losses whose weight is > 0 (an ablated net is not built)."""
    dense = {**cfg["model"]["dense"], "coord_scale": cfg["model"]["coord_scale"],
             "depth_scale": cfg["model"]["depth_scale"]}
    nets = {}
    if cfg["loss"]["intensity"] > 0:
        nets["intensitynet"] = build_intensitynet(dense)
    if cfg["loss"]["depth"] > 0:
        nets["depthnet"] = build_depthnet(dense)
    return nets


class RobustCalibModel(nn.Module):
    """The three networks of the training pipeline in one module (one DDP wrapper, one state dict).

    ``forward(pseudo_image (B, 7, H, W), T_init (B, 4, 4)) -> dict``: PoseNet's ``"pose" (B, 6)``,
    ``"T_delta"``, ``"T_pred" (B, 4, 4)``, plus ``"intensity_logits" (B, 2, H, W)`` and ``"depth" (B, 1, H, W)``
    (metres) when those nets exist.
    """

    def __init__(self, posenet: PoseNet, intensitynet: IntensityNet | None = None, depthnet: DepthNet | None = None):
        super().__init__()
        self.posenet, self.intensitynet, self.depthnet = posenet, intensitynet, depthnet

    def forward(self, pseudo_image, T_init, posenet_grad: bool = True) -> dict:
        with torch.set_grad_enabled(posenet_grad and torch.is_grad_enabled()):  # False: no graph (idle PoseNet)
            out = dict(self.posenet(pseudo_image, T_init))
        if self.intensitynet is not None:
            out["intensity_logits"] = self.intensitynet(pseudo_image)
        if self.depthnet is not None:
            out["depth"] = self.depthnet(pseudo_image)
        return out


def build_model(cfg: dict) -> RobustCalibModel:
    """All networks the config trains."""
    return RobustCalibModel(build_posenet_from_config(cfg), **build_dense_from_config(cfg))
