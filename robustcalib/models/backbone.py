"""torchvision ResNet encoders with an N-channel stem (paper Sec. 3.4: the pseudo-image has N = 7 channels).

Nothing is ever downloaded: weights are random unless the config names a local ImageNet checkpoint
(a torchvision ``resnet*.pth`` state dict), which is read with ``torch.load(..., weights_only=True)``.
Its RGB stem filters are copied into the first three input channels and every extra channel (camera
x, y, z, intensity) gets the mean of the RGB filters (the cross-modality initialisation of TSN, Wang et
al. 2016): the RGB response is unchanged and the new channels start as a sensible edge/blob detector.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
import torch.nn as nn
import torchvision

from robustcalib.errors import fail

def resnet10(weights=None) -> torchvision.models.ResNet:
    """torchvision's ResNet with one BasicBlock per stage ("ResNet-10"): the CPU-sized encoder."""
    if weights is not None:
        raise ValueError("resnet10 has no torchvision weights; pass a local state dict as 'pretrained'")
    return torchvision.models.ResNet(torchvision.models.resnet.BasicBlock, [1, 1, 1, 1])


#: name -> (torchvision constructor, channels of the layer1..layer4 outputs)
RESNETS = {
    "resnet10": (resnet10, (64, 128, 256, 512)),
    "resnet18": (torchvision.models.resnet18, (64, 128, 256, 512)),
    "resnet34": (torchvision.models.resnet34, (64, 128, 256, 512)),
    "resnet50": (torchvision.models.resnet50, (256, 512, 1024, 2048)),
    "resnet101": (torchvision.models.resnet101, (256, 512, 1024, 2048)),
}


def adapt_stem_weight(rgb_weight: torch.Tensor, in_channels: int, extra_scale: float = 1.0) -> torch.Tensor:
    """ImageNet stem ``(64, 3, k, k)`` -> ``(64, in_channels, k, k)``.

    The RGB filters are copied unchanged (the RGB channels of the pseudo-image are ImageNet-normalised, so
    they keep their meaning); each extra channel gets ``extra_scale * mean(RGB filters)``.

    >>> w = torch.randn(64, 3, 7, 7)
    >>> a = adapt_stem_weight(w, 7)
    >>> a.shape, torch.equal(a[:, :3], w), torch.allclose(a[:, 6], w.mean(1))
    (torch.Size([64, 7, 7, 7]), True, True)
    """
    out = rgb_weight.new_empty((rgb_weight.shape[0], in_channels) + tuple(rgb_weight.shape[2:]))
    n_rgb = min(3, in_channels)
    out[:, :n_rgb] = rgb_weight[:, :n_rgb]
    if in_channels > 3:
        out[:, 3:] = extra_scale * rgb_weight.mean(dim=1, keepdim=True)
    return out


class ResNetEncoder(nn.Module):
    """A torchvision ResNet without pooling/fc, taking ``in_channels`` inputs.

    ``forward(x (B, C_in, H, W)) -> list`` of the feature maps at strides 2 (stem, 64 ch), 4, 8, 16, 32
    (``layer1``..``layer4``; channel counts in :attr:`channels`). ``stages < 4`` keeps only the first
    ``stages`` layers (``stages = 3``: deepest stride 16): for small CPU inputs (64 x 192) stride 32 leaves a
    2 x 6 feature map, and ``layer4`` holds three quarters of a ResNet-18's weights.

    >>> enc = ResNetEncoder("resnet10", in_channels=7, stages=3)
    >>> [tuple(f.shape[1:]) for f in enc(torch.zeros(1, 7, 64, 192))], enc.channels
    ([(64, 32, 96), (64, 16, 48), (128, 8, 24), (256, 4, 12)], (64, 64, 128, 256))
    """

    def __init__(self, name: str = "resnet50", in_channels: int = 7, pretrained: str | None = None, stages: int = 4):
        super().__init__()
        if name not in RESNETS:
            raise fail("model backbone", f"unknown ResNet '{name}' (known: {sorted(RESNETS)})")
        if stages not in (1, 2, 3, 4):
            raise fail("model backbone", f"encoder_stages must be 1, 2, 3 or 4, got {stages}")
        ctor, layer_channels = RESNETS[name]
        net = ctor(weights=None)
        if pretrained:
            load_imagenet_weights(net, pretrained)
        if in_channels != 3:
            old = net.conv1
            net.conv1 = nn.Conv2d(in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
            with torch.no_grad():
                if pretrained:
                    net.conv1.weight.copy_(adapt_stem_weight(old.weight, in_channels))
                else:
                    nn.init.kaiming_normal_(net.conv1.weight, mode="fan_out", nonlinearity="relu")
        self.name, self.in_channels = name, in_channels
        self.stem = nn.Sequential(net.conv1, net.bn1, net.relu)
        self.pool = net.maxpool
        self.layers = nn.ModuleList([net.layer1, net.layer2, net.layer3, net.layer4][:stages])
        self.channels = (64,) + tuple(layer_channels)[:stages]

    def forward(self, x: torch.Tensor) -> list:
        feats = [self.stem(x)]
        y = self.pool(feats[0])
        for layer in self.layers:
            y = layer(y)
            feats.append(y)
        return feats


def load_imagenet_weights(net: nn.Module, path) -> None:
    """Load a local torchvision ImageNet state dict into ``net`` (3-channel stem; ``fc`` is ignored)."""
    path = Path(path)
    if not path.is_file():
        raise fail(path, "pretrained backbone weights not found (set the config key to null to train from scratch)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # corrupt file, or a pickle that is not plain tensors
        raise fail(path, f"cannot read pretrained weights safely ({type(exc).__name__}: {exc})") from None
    if isinstance(state, dict) and "state_dict" in state:
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise fail(path, "is not a state dict")
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    own = {k: v for k, v in net.state_dict().items() if not k.startswith("fc.")}
    missing = sorted(set(own) - set(state))
    bad = sorted(k for k in own if k in state and tuple(state[k].shape) != tuple(own[k].shape))
    if missing or bad:
        what = f"missing {missing[:3]}" if missing else f"shape mismatch at {bad[:3]}"
        raise fail(path, f"does not match torchvision {type(net).__name__} ({what}); is it the right depth?")
    net.load_state_dict(state, strict=False)


class PseudoImageNorm(nn.Module):
    """Scale the pseudo-image channels to O(1) inside the model, so checkpoints carry their own preprocessing.

    Input ``(B, 7, H, W)`` from :func:`~robustcalib.geometry.projection.build_pseudo_image` (ImageNet-
    normalised RGB, camera x, y, z in metres, intensity in [0, 1]); x, y, z are divided by ``coord_scale``
    (metres), RGB and intensity pass unchanged. ``channels="rgb"`` keeps only the three RGB channels.

    ``intensity_median`` (``None``: off): LiDAR intensity is not calibrated across sensors (the median of a scan
    is 0.18 on KITTI and the simulator, 0.05 on nuScenes, 0.03 on TRI's rigs), so each sample's intensities
    ``i`` at the pixels that hold a point (``z > 0``) become ``i ** g`` with ``g`` chosen to put their median at
    ``intensity_median`` (``g`` clamped to [1/4, 4]). A power keeps [0, 1] and the order of the points.

    >>> n = PseudoImageNorm(coord_scale=10.0)
    >>> n(torch.ones(1, 7, 1, 1)).flatten().tolist()
    [1.0, 1.0, 1.0, 0.10000000149011612, 0.10000000149011612, 0.10000000149011612, 1.0]
    >>> x = torch.zeros(1, 7, 1, 3)  # two pixels with a point (z = 5 m), one empty
    >>> x[0, 5], x[0, 6] = torch.tensor([5.0, 5.0, 0.0]), torch.tensor([0.04, 0.09, 0.5])
    >>> out = PseudoImageNorm(10.0, intensity_median=0.3)(x)[0, 6, 0]  # median (lower middle value) 0.04 -> 0.3
    >>> [round(v, 3) for v in out.tolist()]
    [0.3, 0.406, 0.0]
    """

    def __init__(self, coord_scale: float = 10.0, channels: str = "pseudo_image",
                 intensity_median: float | None = None):
        super().__init__()
        if channels not in ("pseudo_image", "rgb"):
            raise fail("model input", f"channels must be 'pseudo_image' or 'rgb', got '{channels}'")
        if intensity_median is not None and not 0.0 < float(intensity_median) < 1.0:
            raise fail("model.posenet.intensity_median", f"must be null or in (0, 1), got {intensity_median!r}")
        self.intensity_median = None if intensity_median is None else float(intensity_median)
        self.channels = channels
        scale = torch.tensor([1.0, 1.0, 1.0, 1 / coord_scale, 1 / coord_scale, 1 / coord_scale, 1.0])
        self.register_buffer("scale", scale.view(1, 7, 1, 1), persistent=False)

    @property
    def out_channels(self) -> int:
        return 7 if self.channels == "pseudo_image" else 3

    def forward(self, pseudo_image: torch.Tensor) -> torch.Tensor:
        if pseudo_image.dim() != 4 or pseudo_image.shape[1] != 7:
            raise ValueError(f"expected a (B, 7, H, W) pseudo-image, got {tuple(pseudo_image.shape)}")
        x = pseudo_image * self.scale.to(pseudo_image.dtype)
        if self.intensity_median is not None and self.channels == "pseudo_image":
            x = torch.cat([x[:, :6], self.intensity_power(x[:, 6:], pseudo_image[:, 5:6] > 0)], dim=1)
        return x if self.channels == "pseudo_image" else x[:, :3]

    def intensity_power(self, inten: torch.Tensor, occupied: torch.Tensor) -> torch.Tensor:
        """``(B, 1, H, W)`` intensities -> the power that moves each sample's median (occupied pixels) to
        ``intensity_median``; empty pixels stay 0, and a sample without points is left as it is."""
        i = inten.clamp(1e-6, 1.0)
        # the lower median of the occupied pixels by a sort (empty ones sort last), not nanmedian: ONNX lacks it
        k = occupied.flatten(1).sum(1)                                       # (B,) points per sample
        ranked = torch.where(occupied, i, torch.full_like(i, 2.0)).flatten(1).sort(dim=1).values
        med = ranked.gather(1, ((k - 1).clamp_min(0) // 2)[:, None])[:, 0]
        g = (math.log(self.intensity_median) / med.clamp(1e-4, 0.9999).log()).clamp(0.25, 4.0)
        g = torch.where(k > 0, g, torch.ones_like(g)).view(-1, 1, 1, 1)
        return torch.where(occupied, i ** g, torch.zeros_like(i))
