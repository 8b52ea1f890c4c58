"""TensorBoard scalars and image panels for training (rank 0 only).

Panels (every ``train.image_every`` steps, first sample of the batch): the pseudo-image's RGB and its LiDAR
depth channel (as PoseNet sees them, projected with ``T_init``), IntensityNet's probability of "bright",
DepthNet's depth, and -- when :func:`robustcalib.visualize.draw_overlay` is available -- the LiDAR overlay
with ``T_init`` (before) and ``T_pred`` (after).
"""

from __future__ import annotations

import warnings

import numpy as np
import torch

from robustcalib.geometry.projection import RGB_MEAN, RGB_STD


class TrainLogger:
    """Thin wrapper over ``torch.utils.tensorboard.SummaryWriter`` (disabled on ranks > 0)."""

    def __init__(self, log_dir, enabled: bool = True):
        self.writer = None
        if enabled:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(log_dir))

    def scalars(self, values: dict, step: int, prefix: str = "train") -> None:
        if self.writer is None:
            return
        for k, v in values.items():
            self.writer.add_scalar(f"{prefix}/{k}", float(v), step)

    def text(self, tag: str, text: str, step: int) -> None:
        if self.writer is not None:
            self.writer.add_text(tag, text.replace("\n", "  \n"), step)

    def panels(self, batch: dict, pseudo: torch.Tensor, out: dict, step: int) -> None:
        if self.writer is None:
            return
        mean = torch.tensor(RGB_MEAN, device=pseudo.device).view(3, 1, 1)
        std = torch.tensor(RGB_STD, device=pseudo.device).view(3, 1, 1)
        rgb = (pseudo[0, :3].float() * std + mean).clamp(0, 1).cpu()
        self.writer.add_image("panels/pseudo_rgb", rgb, step)
        self.writer.add_image("panels/pseudo_lidar_depth", _depth_image(pseudo[0, 5:6].float()), step)
        if "intensity_logits" in out:
            prob = out["intensity_logits"][0].float().softmax(0)[1:2].detach().cpu()
            self.writer.add_image("panels/pred_intensity", prob, step)
        if "depth" in out:
            self.writer.add_image("panels/pred_depth", _depth_image(out["depth"][0].detach().float()), step)
        try:
            from robustcalib.visualize import draw_overlay
        except ImportError:
            return
        try:
            image = (rgb.permute(1, 2, 0).numpy() * 255).astype(np.uint8)
            pts = batch["points"][0][batch["point_mask"][0]].cpu().numpy()
            from robustcalib.data.frame import Camera

            camera = Camera("panel", image.shape[1], image.shape[0], batch["K"][0].cpu().numpy().astype(np.float64),
                            np.eye(4), batch["distortion"][0].cpu().numpy().astype(np.float64))
            for tag, T in (("before", batch["T_init"][0]), ("after", out["T_pred"][0])):
                img = draw_overlay(image, pts, camera, T.detach().cpu().numpy().astype(np.float64))
                self.writer.add_image(f"panels/overlay_{tag}", np.asarray(img), step, dataformats="HWC")
        except Exception as exc:  # a visualisation problem must never stop training
            warnings.warn(f"overlay panel skipped: {type(exc).__name__}: {exc}")

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def _depth_image(depth: torch.Tensor) -> torch.Tensor:
    """``(1, H, W)`` metres -> ``(1, H, W)`` in [0, 1] (near = bright, empty = 0)."""
    d = depth.detach().cpu()
    valid = d > 0
    if not valid.any():
        return torch.zeros_like(d)
    hi = d[valid].max().clamp_min(1e-3)
    return torch.where(valid, 1.0 - 0.9 * d / hi, torch.zeros_like(d))
