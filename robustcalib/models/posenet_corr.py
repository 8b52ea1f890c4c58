"""CorrelationPoseNet: PoseNet with late fusion through a local correlation volume (``model.posenet.fusion:
correlation``).

Why: the paper's early fusion stacks RGB and the projected LiDAR channels into one input, and nothing forces
the encoder to compare them; trained on one rig it learned the LiDAR ground plane alone (issue 10: its answer
did not change with a grey image). Here the two sensors have separate encoders, and the only way image
information reaches the pose heads is through their *agreement*: as in LCCNet / PWC-Net, a cost volume
holds, for every LiDAR feature at stride 4, its cosine similarity with the image features displaced by up to
``corr_radius`` cells (+-12 px at radius 3: +-1 deg is ~2 px at 64 x 192). The LiDAR features ride along (the
depth at each cell tells parallax from rotation), then a small strided trunk brings the volume to the
encoder stride, and PoseNet's own transformer decoder and heads (unchanged) read it.

Shapes at the CPU size (64 x 192 input, resnet10, ``encoder_stages=3``): stride-4 branch features
``(B, corr_channels, 16, 48)``, cost volume ``(B, (2r+1)^2, 16, 48)``, trunk output ``(B, 256, 4, 12)``.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F
from torchvision.models.resnet import BasicBlock

from robustcalib.errors import fail
from robustcalib.models.backbone import ResNetEncoder
from robustcalib.models.posenet import POSENET_KEYS, PoseNet


def local_correlation(a: torch.Tensor, b: torch.Tensor, radius: int) -> torch.Tensor:
    """Cost volume: ``out[:, k, y, x] = <a[:, :, y, x], b[:, :, y + dy, x + dx]> / C`` for the ``(2r+1)^2``
    displacements ``(dy, dx)`` in row-major order (zero outside ``b``).

    Args:
        a, b: ``(B, C, h, w)`` feature maps; radius: ``r`` in cells.

    Returns:
        ``(B, (2r+1)^2, h, w)`` (channels_last when ``a`` is).

    CPU float32/float64 maps go to a numba kernel with its own backward (:func:`_kernel_applies`), the rest to
    the torch loop :func:`_local_correlation_torch`; the two agree up to float summation order
    (``tests/test_correlation_kernel.py``).

    >>> a = torch.zeros(1, 2, 3, 3); b = torch.zeros(1, 2, 3, 3)
    >>> a[0, :, 1, 1] = 1.0; b[0, :, 1, 2] = 1.0  # b's match sits one cell to the right
    >>> c = local_correlation(a, b, 1)
    >>> c.shape, int(c[0, :, 1, 1].argmax())  # displacement (dy, dx) = (0, +1) is index 5
    (torch.Size([1, 9, 3, 3]), 5)
    """
    if a.shape != b.shape or a.dim() != 4:
        raise ValueError(f"local_correlation needs two (B, C, h, w) maps of one shape, got {tuple(a.shape)}, {tuple(b.shape)}")
    if _kernel_applies(a, b):
        from robustcalib.models._correlation import LocalCorrelation

        return LocalCorrelation.apply(a, b, int(radius))
    return _local_correlation_torch(a, b, radius)


def _kernel_applies(a: torch.Tensor, b: torch.Tensor) -> bool:
    """The numba kernel (:mod:`robustcalib.models._correlation`; timed against the torch loop in
    ``benchmarks/results/speed_correlation.txt``) takes CPU tensors of one float32/float64 dtype, outside tracing
    and compiling (an ONNX export or ``torch.compile`` sees the torch loop's plain ops); the rest (CUDA, half and
    bfloat16, e.g. from ``train.cpu_bf16``'s autocast) keeps the torch loop."""
    if a.device.type != "cpu" or b.device.type != "cpu":
        return False
    if a.dtype != b.dtype or a.dtype not in (torch.float32, torch.float64):
        return False
    return not (torch.jit.is_tracing() or torch.jit.is_scripting() or torch.compiler.is_compiling())


def _local_correlation_torch(a: torch.Tensor, b: torch.Tensor, radius: int) -> torch.Tensor:
    """:func:`local_correlation` as plain torch ops, one displaced slice at a time (the reference implementation,
    and the path on CUDA and in half precision)."""
    h, w, n = a.shape[2], a.shape[3], 2 * radius + 1
    bp = F.pad(b, [radius] * 4)
    return torch.stack([(a * bp[:, :, dy:dy + h, dx:dx + w]).mean(1) for dy in range(n) for dx in range(n)], 1)


def _down_block(cin: int, cout: int) -> BasicBlock:
    """A torchvision BasicBlock that halves the resolution (the ResNet ``layerN`` pattern)."""
    down = nn.Sequential(nn.Conv2d(cin, cout, 1, stride=2, bias=False), nn.BatchNorm2d(cout))
    return BasicBlock(cin, cout, stride=2, downsample=down)


class CorrelationPoseNet(PoseNet):
    """PoseNet whose features come from an image/LiDAR cost volume (see the module doc).

    Args: as :class:`~robustcalib.models.posenet.PoseNet` (``backbone`` names the branch encoders, cut after
    ``layer1`` at stride 4; ``encoder_stages`` sets the stride the trunk reaches: 3 -> 16, 4 -> 32), plus
        corr_radius: displacement range of the cost volume, cells at stride 4.
        corr_channels: width of each branch's features before the correlation.

    ``forward(pseudo_image (B, 7, H, W), T_init (B, 4, 4))`` -> PoseNet's ``{"pose", "T_delta", "T_pred"}``
    plus ``"corr" (B, (2r+1)^2, H / 4, W / 4)`` (the cosine cost volume, for ``loss.match``) and the ints
    ``"corr_stride"`` (4) and ``"corr_radius"`` (r).

    >>> net = CorrelationPoseNet("resnet10", d_model=32, nhead=4, num_queries=4, num_layers=1,
    ...                          dim_feedforward=64, encoder_stages=3)
    >>> out = net(torch.zeros(2, 7, 64, 192), torch.eye(4).expand(2, 4, 4))
    >>> out["pose"].shape, bool(torch.equal(out["T_pred"], torch.eye(4).expand(2, 4, 4)))
    (torch.Size([2, 6]), True)
    """

    def __init__(self, backbone: str = "resnet18", *args, corr_radius: int = 3, corr_channels: int = 32,
                 encoder_stages: int = 3, **kwargs):
        if encoder_stages not in (2, 3, 4):
            raise fail("model.posenet.encoder_stages", f"correlation fusion needs 2, 3 or 4, got {encoder_stages}")
        if corr_radius < 1 or corr_channels < 1:
            raise fail("model.posenet", f"corr_radius and corr_channels must be >= 1, got {corr_radius}, {corr_channels}")
        super().__init__(backbone, *args, encoder_stages=1, **kwargs)
        pretrained = kwargs.get("pretrained")
        self.encoder = None  # replaced by the two branches below
        self.image_encoder = ResNetEncoder(backbone, 3, pretrained, stages=1)
        self.lidar_encoder = ResNetEncoder(backbone, 4, None, stages=1)
        c4 = self.image_encoder.channels[-1]
        self.image_proj = nn.Conv2d(c4, corr_channels, 1)
        self.lidar_proj = nn.Conv2d(c4, corr_channels, 1)
        self.corr_radius = int(corr_radius)
        widths = [128, 256, 512][: encoder_stages - 1]
        cin = (2 * corr_radius + 1) ** 2 + corr_channels
        blocks = []
        for cout in widths:
            blocks.append(_down_block(cin, cout))
            cin = cout
        self.trunk = nn.Sequential(*blocks)
        self.input_proj = nn.Conv2d(cin, self.d_model, kernel_size=1)

    #: pixels per cell of the cost volume (the branch encoders stop after ResNet's layer1)
    corr_stride = 4

    def cost_volume(self, pseudo_image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, 7, H, W)`` -> cosine cost volume ``(B, (2r+1)^2, H/4, W/4)`` and LiDAR features ``(B, C, H/4, W/4)``."""
        x = self.norm(pseudo_image)
        img = F.normalize(self.image_proj(self.image_encoder(x[:, :3])[-1]), dim=1)
        lid = self.lidar_proj(self.lidar_encoder(x[:, 3:])[-1])
        corr = local_correlation(F.normalize(lid, dim=1), img, self.corr_radius) * img.shape[1]  # cosine
        return corr, lid

    def features(self, pseudo_image: torch.Tensor) -> torch.Tensor:
        """``(B, 7, H, W)`` -> trunk features ``(B, C, H / 2^(1+stages), W / ...)`` (see the module doc)."""
        return self.trunk(torch.cat(self.cost_volume(pseudo_image), dim=1))

    def forward(self, pseudo_image: torch.Tensor, T_init: torch.Tensor) -> dict:
        if T_init.shape != (pseudo_image.shape[0], 4, 4):
            raise ValueError(f"T_init must be (B, 4, 4) with B = {pseudo_image.shape[0]}, got {tuple(T_init.shape)}")
        corr, lid = self.cost_volume(pseudo_image)
        out = self.predict(self.trunk(torch.cat([corr, lid], dim=1)), T_init)
        return {**out, "corr": corr, "corr_stride": self.corr_stride, "corr_radius": self.corr_radius}


def build_correlation_posenet(cfg: dict) -> CorrelationPoseNet:
    """``cfg`` = ``model.posenet`` (with ``fusion: correlation``) plus ``coord_scale``."""
    keys = POSENET_KEYS + ("corr_radius", "corr_channels")
    return CorrelationPoseNet(**{k: cfg[k] for k in keys if k in cfg})
