"""PoseNet (paper Sec. 3.4): ResNet encoder + transformer decoder -> a correction ``T_delta`` of ``T_init``.

Per decoder block (``num_layers`` of them, built from torch's own transformer layers):

1. self-attention on the encoded features ``B x N1 x C`` (``nn.TransformerEncoderLayer``; a 2-D sine
   positional encoding is added to the features once, before the first block),
2. self-attention on the learned queries ``B x N2 x C``, cross-attention queries -> features and the FFN
   (``nn.TransformerDecoderLayer``).

The ``N2`` query features are averaged and fed to two parallel linear heads: rotation (Euler angles, rad,
the project's intrinsic-XYZ convention) and translation (m). Both heads start at zero, so an untrained
PoseNet returns ``T_pred == T_init`` exactly.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn

from robustcalib.constants import ONE_DEGREE
from robustcalib.geometry.transforms import pose_to_matrix
from robustcalib.models.backbone import PseudoImageNorm, ResNetEncoder
from robustcalib.models.inference import compose_correction


def sine_position_encoding(h: int, w: int, dim: int, device=None, dtype=torch.float32,
                           temperature: float = 10000.0) -> torch.Tensor:
    """DETR's 2-D sine encoding: ``(h * w, dim)``, the first half encodes y, the second x (normalised to 2 pi).

    >>> sine_position_encoding(2, 3, 8).shape
    torch.Size([6, 8])
    """
    if dim % 4:
        raise ValueError(f"positional encoding dim must be divisible by 4, got {dim}")
    npf = dim // 2
    y = (torch.arange(h, device=device, dtype=torch.float32) + 0.5) / h * 2 * math.pi
    x = (torch.arange(w, device=device, dtype=torch.float32) + 0.5) / w * 2 * math.pi
    freq = temperature ** (2 * (torch.arange(npf // 2, device=device, dtype=torch.float32)) / npf)
    py = y[:, None] / freq  # (h, npf/2)
    px = x[:, None] / freq
    py = torch.cat([py.sin(), py.cos()], dim=-1)[:, None, :].expand(h, w, npf)
    px = torch.cat([px.sin(), px.cos()], dim=-1)[None, :, :].expand(h, w, npf)
    return torch.cat([py, px], dim=-1).reshape(h * w, dim).to(dtype)


class PoseNet(nn.Module):
    """Predicts the extrinsic correction from the 7-channel pseudo-image built with ``T_init``.

    Args:
        backbone: ResNet name (``resnet18/34/50``); pretrained: optional local ImageNet weights path.
        d_model, nhead, dim_feedforward, dropout: transformer sizes.
        num_queries: ``N2``; num_layers: number of (feature self-attention + decoder) blocks.
        coord_scale: metres per unit for the camera x, y, z channels (see :class:`PseudoImageNorm`).
        translation_scale, rotation_scale: metres / radians per unit of the head outputs.
        encoder_stages: ResNet layers kept (4 = the whole ResNet, stride 32; 3: stride 16, for small inputs).
        intensity_median: per-sample intensity normalisation of :class:`PseudoImageNorm` (``None``: off).
    """

    def __init__(self, backbone: str = "resnet50", d_model: int = 256, nhead: int = 8, num_queries: int = 16,
                 num_layers: int = 3, dim_feedforward: int = 1024, dropout: float = 0.1,
                 coord_scale: float = 10.0, pretrained: str | None = None, translation_scale: float = 0.1,
                 rotation_scale: float = ONE_DEGREE, encoder_stages: int = 4, intensity_median: float | None = None):
        super().__init__()
        self.norm = PseudoImageNorm(coord_scale, "pseudo_image", intensity_median)
        self.encoder = ResNetEncoder(backbone, self.norm.out_channels, pretrained, encoder_stages)
        self.input_proj = nn.Conv2d(self.encoder.channels[-1], d_model, kernel_size=1)
        self.feature_layers = nn.ModuleList([
            nn.TransformerEncoderLayer(d_model, nhead, dim_feedforward, dropout, batch_first=True)
            for _ in range(num_layers)])
        self.query_layers = nn.ModuleList([
            nn.TransformerDecoderLayer(d_model, nhead, dim_feedforward, dropout, batch_first=True)
            for _ in range(num_layers)])
        self.queries = nn.Embedding(num_queries, d_model)
        self.out_norm = nn.LayerNorm(d_model)
        self.rotation_head = nn.Linear(d_model, 3)
        self.translation_head = nn.Linear(d_model, 3)
        for head in (self.rotation_head, self.translation_head):
            nn.init.zeros_(head.weight)
            nn.init.zeros_(head.bias)
        self.d_model = d_model
        # heads work in units of the expected decalibration (default 10 cm, 1 deg): O(1) outputs, and the
        # SGD step on the pose has the same scale for metres and radians
        self.translation_scale, self.rotation_scale = float(translation_scale), float(rotation_scale)

    @property
    def in_channels(self) -> int:
        """Channels of the pseudo-image this PoseNet reads (checked when a checkpoint is loaded)."""
        return self.norm.out_channels

    def features(self, pseudo_image: torch.Tensor) -> torch.Tensor:
        """Early fusion (the paper): all 7 channels through one ResNet -> ``(B, C_enc, h, w)``."""
        return self.encoder(self.norm(pseudo_image))[-1]

    def decode(self, feat: torch.Tensor) -> torch.Tensor:
        """Transformer blocks on ``feat (B, d_model, h, w)`` -> the query features ``(B, N2, d_model)``."""
        B, C, h, w = feat.shape
        memory = feat.flatten(2).transpose(1, 2)  # (B, N1, C)
        memory = memory + sine_position_encoding(h, w, C, feat.device, memory.dtype)[None]
        query = self.queries.weight[None].expand(B, -1, -1)  # (B, N2, C)
        for feature_layer, query_layer in zip(self.feature_layers, self.query_layers):
            memory = feature_layer(memory)
            query = query_layer(query, memory)
        return query

    def forward(self, pseudo_image: torch.Tensor, T_init: torch.Tensor) -> dict:
        """Args:
            pseudo_image: ``(B, 7, H, W)`` from ``build_pseudo_image`` with ``T_init``.
            T_init: ``(B, 4, 4)`` initial LiDAR -> camera extrinsic.

        Returns:
            dict with ``"pose" (B, 6)`` = ``(tx, ty, tz, rx, ry, rz)`` of ``T_delta`` (m, rad, intrinsic XYZ),
            ``"T_delta" (B, 4, 4)`` and ``"T_pred" (B, 4, 4)`` = ``T_delta @ T_init``.
        """
        if T_init.shape != (pseudo_image.shape[0], 4, 4):
            raise ValueError(f"T_init must be (B, 4, 4) with B = {pseudo_image.shape[0]}, got {tuple(T_init.shape)}")
        return self.predict(self.features(pseudo_image), T_init)

    def predict(self, feat: torch.Tensor, T_init: torch.Tensor) -> dict:
        """Encoder features ``(B, C_enc, h, w)`` -> the output dict of :meth:`forward`."""
        query = self.decode(self.input_proj(feat))
        pooled = self.out_norm(query).mean(dim=1)
        pose = torch.cat([self.translation_scale * self.translation_head(pooled),
                          self.rotation_scale * self.rotation_head(pooled)], dim=-1).float()
        T_delta = pose_to_matrix(pose)
        return {"pose": pose, "T_delta": T_delta, "T_pred": compose_correction(T_delta, T_init)}


POSENET_KEYS = ("backbone", "d_model", "nhead", "num_queries", "num_layers", "dim_feedforward", "dropout",
                "coord_scale", "pretrained", "translation_scale", "rotation_scale", "encoder_stages",
                "intensity_median")


def build_posenet(cfg: dict) -> PoseNet:
    """``cfg`` = the config's ``model.posenet`` section plus ``coord_scale`` (see ``configs/*.yaml``)."""
    return PoseNet(**{k: cfg[k] for k in POSENET_KEYS if k in cfg})
