"""IntensityNet and DepthNet (paper Sec. 3.4): ResNet-18 encoder with an N-channel stem and a
convolutional up-sampling decoder back to the input resolution.

The decoder is U-Net shaped: at each of the strides 32 -> 16 -> 8 -> 4 -> 2 -> 1 (from 16 with
``encoder_stages = 3``) it up-samples by 2
(bilinear), concatenates the encoder feature of that stride (a skip) and applies two 3x3 conv-BN-ReLU.
The paper only says "convolutional up-sampling layers"; the skips are our choice, because the consistency
loss differentiates the maps at the LiDAR sample positions, which only helps if the maps are sharp at
full resolution (see ``docs/training.md``).

Outputs:

* IntensityNet: ``(B, 2, H, W)`` logits of the binary intensity label (class 1 = intensity > threshold).
* DepthNet: ``(B, 1, H, W)`` depth in **metres** (camera z), predicted as ``depth_scale * softplus(x)`` so it is
  positive and O(1) inside the network.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from robustcalib.models.backbone import PseudoImageNorm, ResNetEncoder


def conv_bn_relu(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class _GradInLayout(torch.autograd.Function):
    """Identity whose backward hands on the gradient in ``channels_last`` layout. The gradient of the
    up-sampled map arrives as a channel slice of the ``torch.cat`` gradient -- strided like neither layout --
    and bilinear up-sampling's backward then takes a generic kernel 5-15x slower than its NHWC one (7-9 % of a
    training step). Same values, bit for bit (the kernels sum alike; ``tests/test_train_speed.py``)."""

    @staticmethod
    def forward(ctx, x):
        return x.view_as(x)

    @staticmethod
    def backward(ctx, grad):
        return grad.contiguous(memory_format=torch.channels_last)


def upsample_bilinear(x: torch.Tensor, size) -> torch.Tensor:
    """``F.interpolate(x, size, mode="bilinear", align_corners=False)``; for a ``channels_last`` ``x`` its
    gradient comes back through :class:`_GradInLayout` (NCHW input: unchanged)."""
    y = F.interpolate(x, size=size, mode="bilinear", align_corners=False)
    if y.requires_grad and y.is_contiguous(memory_format=torch.channels_last) and not y.is_contiguous():
        y = _GradInLayout.apply(y)  # after the up-sampling: its backward runs first
    return y


class UpBlock(nn.Module):
    """x2 bilinear up-sampling, concatenation with a skip, two 3x3 conv-BN-ReLU."""

    def __init__(self, cin: int, cskip: int, cout: int):
        super().__init__()
        self.convs = nn.Sequential(conv_bn_relu(cin + cskip, cout), conv_bn_relu(cout, cout))

    def forward(self, x, skip=None, size=None):
        x = upsample_bilinear(x, skip.shape[-2:] if skip is not None else size)
        if skip is not None:
            x = torch.cat([x, skip], dim=1)
        return self.convs(x)


class DenseNet(nn.Module):
    """Encoder-decoder producing a dense ``(B, out_channels, H, W)`` map from the pseudo-image.

    Args:
        out_channels: 2 (IntensityNet) or 1 (DepthNet).
        backbone: ResNet name (paper: ``resnet18``); pretrained: optional local ImageNet weights.
        decoder_channels: widths of the up-sampling stages, one per encoder stage plus one (full ResNet:
            5, at strides 16, 8, 4, 2, 1; ``encoder_stages = 3``: 4, at strides 8, 4, 2, 1).
        input_channels: ``"pseudo_image"`` (paper: all 7 channels) or ``"rgb"``.
        encoder_stages: ResNet layers kept (see :class:`~robustcalib.models.backbone.ResNetEncoder`).
        coord_scale: see :class:`~robustcalib.models.backbone.PseudoImageNorm`.
    """

    def __init__(self, out_channels: int, backbone: str = "resnet18", decoder_channels=(256, 128, 64, 32, 16),
                 input_channels: str = "pseudo_image", coord_scale: float = 10.0, pretrained: str | None = None,
                 encoder_stages: int = 4):
        super().__init__()
        decoder_channels = tuple(int(c) for c in decoder_channels)
        if len(decoder_channels) != encoder_stages + 1:
            raise ValueError(f"decoder_channels needs {encoder_stages + 1} widths for encoder_stages = "
                             f"{encoder_stages} (one per up-sampling to stride 1), got {list(decoder_channels)}")
        self.norm = PseudoImageNorm(coord_scale, input_channels)
        self.encoder = ResNetEncoder(backbone, self.norm.out_channels, pretrained, encoder_stages)
        enc = self.encoder.channels  # strides 2, 4, 8, ... (deepest last)
        skips = tuple(enc[-2::-1]) + (self.norm.out_channels,)
        cin = enc[-1]
        blocks = []
        for cskip, cout in zip(skips, decoder_channels):
            blocks.append(UpBlock(cin, cskip, cout))
            cin = cout
        self.decoder = nn.ModuleList(blocks)
        self.head = nn.Conv2d(cin, out_channels, kernel_size=1)

    def forward_raw(self, pseudo_image: torch.Tensor) -> torch.Tensor:
        x_in = self.norm(pseudo_image)
        feats = self.encoder(x_in)
        skips = feats[-2::-1] + [x_in]
        x = feats[-1]
        for block, skip in zip(self.decoder, skips):
            x = block(x, skip)
        return self.head(x)


class IntensityNet(DenseNet):
    """``forward(pseudo_image (B, 7, H, W)) -> (B, 2, H, W)`` logits of the binary intensity label."""

    def __init__(self, **kwargs):
        super().__init__(out_channels=2, **kwargs)

    def forward(self, pseudo_image: torch.Tensor) -> torch.Tensor:
        return self.forward_raw(pseudo_image)


class DepthNet(DenseNet):
    """``forward(pseudo_image (B, 7, H, W)) -> (B, 1, H, W)`` depth in metres (``depth_scale * softplus``)."""

    def __init__(self, depth_scale: float = 10.0, **kwargs):
        super().__init__(out_channels=1, **kwargs)
        self.depth_scale = float(depth_scale)

    def forward(self, pseudo_image: torch.Tensor) -> torch.Tensor:
        return self.depth_scale * F.softplus(self.forward_raw(pseudo_image).float())


DENSE_KEYS = ("backbone", "decoder_channels", "input_channels", "coord_scale", "pretrained", "encoder_stages")


def build_intensitynet(cfg: dict) -> IntensityNet:
    """``cfg`` = the config's ``model.dense`` section plus ``coord_scale``."""
    return IntensityNet(**{k: cfg[k] for k in DENSE_KEYS if k in cfg})


def build_depthnet(cfg: dict) -> DepthNet:
    """``cfg`` = the config's ``model.dense`` section plus ``coord_scale`` and ``depth_scale``."""
    return DepthNet(depth_scale=cfg.get("depth_scale", 10.0), **{k: cfg[k] for k in DENSE_KEYS if k in cfg})
