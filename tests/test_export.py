"""ONNX export: onnxruntime matches torch (max abs diff <= 1e-4) at another batch size than the export's."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from robustcalib.errors import RobustCalibError
from robustcalib.geometry.transforms import pose_to_matrix

SMALL = ["model.posenet.backbone=resnet18", "model.posenet.d_model=32", "model.posenet.num_layers=1",
         "model.posenet.dim_feedforward=64", "model.posenet.nhead=2", "model.posenet.num_queries=4",
         "data.image_size=[64,128]"]


def small_checkpoint(path, randomize_heads=True, overrides=()):
    from robustcalib.config import load_config
    from robustcalib.engine.checkpoint import save_checkpoint
    from robustcalib.models import build_posenet_from_config

    cfg = load_config(None, SMALL + list(overrides))
    torch.manual_seed(0)
    net = build_posenet_from_config(cfg)
    if randomize_heads:  # an untrained net returns T_init exactly: give the heads weights so parity means something
        for head in (net.rotation_head, net.translation_head):
            torch.nn.init.normal_(head.weight, std=0.05)
            torch.nn.init.normal_(head.bias, std=0.05)
    save_checkpoint(path, {"posenet": net.state_dict()}, cfg)
    return path


@pytest.mark.parametrize("overrides", [(), ("model.posenet.intensity_median=0.18",), ("model.posenet.fusion=correlation",)],
                         ids=["plain", "intensity_median", "correlation"])  # correlation: the default model's PoseNet
def test_onnx_parity_dynamic_batch(tmp_path, overrides):
    pytest.importorskip("onnxruntime")
    from robustcalib.cli import main
    from robustcalib.engine.checkpoint import load_posenet
    from robustcalib.export import OnnxPoseNet

    ckpt = small_checkpoint(tmp_path / "m.pt", overrides=overrides)
    with torch.no_grad():  # under no_grad the transformer layers take a fused kernel that ONNX lacks
        assert main(["export", str(ckpt), str(tmp_path / "m.onnx")]) == 0
    net, _ = load_posenet(ckpt)
    g = torch.Generator().manual_seed(1)
    x = torch.randn(3, 7, 64, 128, generator=g)
    T = pose_to_matrix(torch.randn(3, 6, generator=g) * 0.1)
    with torch.no_grad():
        ref = net(x, T)
    out = OnnxPoseNet(tmp_path / "m.onnx")(x.numpy(), T.numpy())
    assert out["T_pred"].shape == (3, 4, 4) and out["pose"].shape == (3, 6)
    assert np.abs(ref["pose"].numpy()).max() > 1e-3                       # the heads really predict something
    assert np.abs(out["pose"] - ref["pose"].numpy()).max() <= 1e-4
    assert np.abs(out["T_pred"] - ref["T_pred"].numpy()).max() <= 1e-4


def test_export_bad_checkpoint(tmp_path):
    from robustcalib.cli import main

    bad = tmp_path / "x.pt"
    bad.write_bytes(b"not a checkpoint")
    assert main(["export", str(bad), str(tmp_path / "m.onnx")]) == 2
    with pytest.raises(RobustCalibError, match="ONNX model not found"):
        from robustcalib.export import OnnxPoseNet
        OnnxPoseNet(tmp_path / "none.onnx")
