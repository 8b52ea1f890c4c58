"""``robustcalib evaluate --checkpoint CKPT CONFIG_OR_RIG``: the paper's protocol on a test split.

CONFIG_OR_RIG is a training config (its held-out ``data.val`` split is used: KITTI odometry 00 in
``configs/kitti_paper.yaml``; the perturbation file defaults to ``data.val_perturbations`` when set) or a rig (all its frames
and cameras, with their ``T_cam_lidar`` as the ground truth). The perturbation file is created from
``--seed`` when missing and reused afterwards.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from robustcalib.constants import MAX_ROTATION_DEG, MAX_TRANSLATION_M


def add_arguments(p):
    p.add_argument("target", metavar="CONFIG_OR_RIG", help="training config (.yaml with a data section) or rig")
    p.add_argument("--checkpoint", help="checkpoint (default: the built-in model)")
    p.add_argument("--perturbations", help="fixed perturbation CSV (created when missing; default: "
                                          "perturbations_<target>_<range>_seed<seed>.csv beside --json/--csv or here)")
    p.add_argument("--json", help="write the summary as JSON")
    p.add_argument("--csv", help="write per-sample errors as CSV")
    p.add_argument("--compare", action="store_true", help="print the paper's Table 1 (reported figures) beside ours")
    p.add_argument("--cameras", nargs="+", help="only these cameras (default: the config's or all)")
    p.add_argument("--frames", type=int, help="use the first N frames of the split")
    p.add_argument("--seed", type=int, default=1, help="seed for a new perturbation file (default 1)")
    p.add_argument("--max-translation", type=float, help="m (default: the config's, paper 0.10)")
    p.add_argument("--max-rotation-deg", type=float, help="deg (default: the config's, paper 1.0)")
    p.add_argument("--iterations", type=int, default=1, help="apply PoseNet N times (LCCNet-style; paper: 1)")
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--device", default="cpu")


def is_config(path) -> bool:
    path = Path(path)
    if path.suffix not in (".yaml", ".yml") or not path.is_file():
        return False
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError:
        return False
    return isinstance(data, dict) and "cameras" not in data and any(k in data for k in ("data", "model", "train"))


def run(args) -> int:
    from robustcalib.evaluation.calibrate import load_context
    from robustcalib.evaluation.evaluate import (evaluate_model, format_evaluation, summarize_evaluation,
                                                 write_csv, write_json)
    from robustcalib.geometry.perturbation import load_or_create_perturbations

    if is_config(args.target):
        from robustcalib.config import load_config
        from robustcalib.data.build import build_source

        data_cfg = load_config(args.target, [])["data"]
        ctx = load_context(args.checkpoint, args.device, expect={"image_size": data_cfg["image_size"]})
        source = build_source(data_cfg, "val")  # the configs' held-out split (KITTI odometry 00 in kitti_paper)
    else:
        from robustcalib.cli.calibrate import open_rig

        ctx = load_context(args.checkpoint, args.device)
        data_cfg = ctx.cfg["data"]
        source = open_rig(args.target)
    if args.frames:
        from robustcalib.data.build import SubsetSource

        source = SubsetSource(source, range(min(args.frames, len(source))))
    cameras = args.cameras or data_cfg.get("cameras") or list(source.camera_names)
    max_t = args.max_translation if args.max_translation is not None else data_cfg.get("max_translation", MAX_TRANSLATION_M)
    max_r = args.max_rotation_deg if args.max_rotation_deg is not None else data_cfg.get("max_rotation_deg", MAX_ROTATION_DEG)
    n_pairs = len(source) * len(cameras)
    pert_path = args.perturbations or (data_cfg.get("val_perturbations") if is_config(args.target) else None)
    if not pert_path:
        folder = Path(args.json or args.csv or "x").parent
        pert_path = folder / f"perturbations_{Path(args.target).stem}_{max_t * 100:g}cm_{max_r:g}deg_seed{args.seed}.csv"
    perturbations = load_or_create_perturbations(pert_path, n_pairs, max_t, max_r, args.seed)
    run_ = evaluate_model(ctx.posenet, source, ctx.image_size, perturbations, cameras, data_cfg.get("max_points"),
                          data_cfg.get("max_depth", 80.0), args.batch_size, args.device, args.iterations)
    summary = summarize_evaluation(run_)
    print(f"checkpoint {ctx.checkpoint}; perturbations {pert_path} (+-{max_t * 100:g} cm, +-{max_r:g} deg)")
    print(format_evaluation(summary, compare=args.compare))
    meta = {"checkpoint": ctx.checkpoint, "target": str(args.target), "perturbations": str(pert_path),
            "max_translation": max_t, "max_rotation_deg": max_r, "iterations": args.iterations}
    if args.json:
        write_json(args.json, summary, meta)
        print(f"wrote {args.json}")
    if args.csv:
        write_csv(args.csv, run_)
        print(f"wrote {args.csv}")
    return 0
