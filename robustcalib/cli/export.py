"""``robustcalib export CKPT model.onnx``: PoseNet to ONNX (pseudo_image + T_init in; T_pred + pose out)."""

from __future__ import annotations


def add_arguments(p):
    p.add_argument("checkpoint", help="robustcalib checkpoint")
    p.add_argument("out", help="ONNX file to write")
    p.add_argument("--opset", type=int, default=17, help="ONNX opset (default 17)")


def run(args) -> int:
    from robustcalib.export import export_checkpoint

    path = export_checkpoint(args.checkpoint, args.out, args.opset)
    print(f"wrote {path} (inputs pseudo_image (B, 7, H, W), T_init (B, 4, 4); outputs T_pred (B, 4, 4), pose (B, 6))")
    return 0
