"""ONNX export of PoseNet: ``pseudo_image (B, 7, H, W)`` + ``T_init (B, 4, 4)`` -> ``T_pred (B, 4, 4)`` + ``pose (B, 6)``.

The pseudo-image builder (projection + z-buffer) stays in torch (:func:`robustcalib.geometry.projection.
build_pseudo_image`): it is scatter-heavy, cheap, and has data-dependent shapes. The batch dimension is
dynamic; ``H, W`` are fixed to the checkpoint's input size (stored in the model's metadata).

Exporter: torch's TorchScript-based exporter (``dynamo=False``). In torch 2.14 it still works for this
network (convs, ``nn.Transformer`` layers, the Euler -> matrix conversion) and needs no extra package; the
``torch.export``-based default needs ``onnxscript``, which we do not depend on.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import torch

from robustcalib.errors import fail

INPUT_NAMES = ["pseudo_image", "T_init"]
OUTPUT_NAMES = ["T_pred", "pose"]


class PoseNetForExport(torch.nn.Module):
    """PoseNet with tuple outputs ``(T_pred (B, 4, 4), pose (B, 6))`` for ONNX."""

    def __init__(self, posenet: torch.nn.Module):
        super().__init__()
        self.posenet = posenet

    def forward(self, pseudo_image: torch.Tensor, T_init: torch.Tensor):
        out = self.posenet(pseudo_image, T_init)
        return out["T_pred"], out["pose"]


def export_onnx(posenet: torch.nn.Module, path, image_size: tuple[int, int], opset: int = 17,
                metadata: dict | None = None) -> Path:
    """Write ``posenet`` to ``path`` as ONNX (dynamic batch) and check it with ``onnx.checker``.

    Args:
        posenet: a PoseNet (any module with PoseNet's ``forward`` contract); image_size: ``(H, W)``.
        metadata: extra string key/values stored in the model (e.g. the checkpoint path).
    """
    import onnx

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    model = PoseNetForExport(posenet).eval().cpu()
    H, W = image_size
    example = (torch.zeros(2, 7, H, W), torch.eye(4).expand(2, 4, 4).contiguous())
    dynamic = {name: {0: "batch"} for name in INPUT_NAMES + OUTPUT_NAMES}
    # The fused inference kernel of nn.TransformerEncoderLayer (taken under no_grad in eval mode) has no ONNX
    # symbolic: trace the plain ops instead, whatever the caller's grad mode.
    fastpath = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the legacy exporter's deprecation and tracer warnings
            torch.onnx.export(model, example, str(path), dynamo=False, input_names=INPUT_NAMES,
                              output_names=OUTPUT_NAMES, dynamic_axes=dynamic, opset_version=opset)
    finally:
        torch.backends.mha.set_fastpath_enabled(fastpath)
    proto = onnx.load(str(path))
    onnx.checker.check_model(proto)
    for key, value in {"image_size": f"{H},{W}", "channels": "7", **(metadata or {})}.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = str(key), str(value)
    onnx.save(proto, str(path))
    return path


def export_checkpoint(checkpoint, path, opset: int = 17) -> Path:
    """Export the PoseNet of a robustcalib checkpoint at its trained input size."""
    from robustcalib.engine.checkpoint import load_posenet

    posenet, cfg = load_posenet(checkpoint, "cpu", expect={"in_channels": 7})
    return export_onnx(posenet, path, tuple(cfg["data"]["image_size"]), opset, {"checkpoint": str(checkpoint)})


class OnnxPoseNet:
    """onnxruntime session with PoseNet's interface: ``(pseudo_image, T_init)`` numpy float32 -> dict of arrays."""

    def __init__(self, path, threads: int | None = None):
        import onnxruntime as ort

        path = Path(path)
        if not path.is_file():
            raise fail(path, "ONNX model not found")
        opts = ort.SessionOptions()
        if threads:
            opts.intra_op_num_threads = int(threads)
        try:
            self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        except Exception as exc:
            raise fail(path, f"not a loadable ONNX model ({type(exc).__name__})") from None

    def __call__(self, pseudo_image, T_init) -> dict:
        T_pred, pose = self.session.run(OUTPUT_NAMES, {"pseudo_image": pseudo_image, "T_init": T_init})
        return {"T_pred": T_pred, "pose": pose}
