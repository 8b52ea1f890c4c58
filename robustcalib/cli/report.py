"""``robustcalib report (--result result.yaml | --checkpoint CKPT) RIG --out report.html``.

With ``--result`` the report shows an earlier ``calibrate`` run; with ``--checkpoint`` (or neither: the
built-in model) the rig is calibrated first, with the pipeline ``calibrate`` picks (``--method`` to choose).
``--ground-truth RIG`` adds the true extrinsic to flip to, and the errors. One HTML file, no server: per camera
the verdict in a sentence, the per-axis correction with its 1-sigma, crops at native resolution that flip
between the extrinsics, the edge view and the drive's path (:mod:`robustcalib.evaluation.report`). The same is
available from Python as :func:`robustcalib.evaluation.report.write_report`.
"""

from __future__ import annotations

from robustcalib.constants import KITTI_INTENSITY_THRESHOLD
from robustcalib.evaluation.calibrate import METHODS


def add_arguments(p):
    p.add_argument("rig", help="rig.yaml or a folder holding one (the frames to show)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--result", help="result.yaml written by `robustcalib calibrate`")
    g.add_argument("--checkpoint", help="calibrate the rig with this checkpoint first (default: built-in model)")
    p.add_argument("--out", default="report.html", help="HTML file to write (default report.html)")
    p.add_argument("--ground-truth", help="a rig whose T_cam_lidar are the true extrinsics")
    p.add_argument("--method", choices=METHODS, default=None,
                   help="pipeline with --checkpoint (default: what calibrate picks: learned+joint for a sequence)")
    p.add_argument("--frames", type=int, default=2, help="frames with crops per camera (default 2)")
    p.add_argument("--calibrate-frames", type=int, help="frames used to calibrate with --checkpoint (default all)")
    p.add_argument("--intensity-threshold", type=float,
                   help="binary intensity threshold on [0, 1] (default: the checkpoint's, else 30/255 as in the paper)")
    p.add_argument("--device", default="cpu")


def run(args) -> int:
    from robustcalib.cli.calibrate import ground_truth_of, open_rig
    from robustcalib.evaluation.calibrate import (MethodContext, add_ground_truth, calibrate_rig, load_context,
                                                  read_result)
    from robustcalib.evaluation.report import write_report

    source = open_rig(args.rig)
    threshold = args.intensity_threshold
    if args.result:
        result = read_result(args.result)
    else:
        ctx = (MethodContext(device=args.device) if args.method == "classical" and not args.checkpoint
               else load_context(args.checkpoint, args.device))
        result = calibrate_rig(source, args.method, ctx, args.calibrate_frames)  # None: calibrate's default
        result["rig"] = str(args.rig)
        if threshold is None and ctx.cfg:
            threshold = ctx.data("intensity_threshold")
    gt = ground_truth_of(args.ground_truth) if args.ground_truth else None
    if gt:
        add_ground_truth(result, gt)
    path = write_report(args.out, source, result, gt, args.frames,
                        KITTI_INTENSITY_THRESHOLD if threshold is None else threshold)
    print(f"wrote {path}")
    return 0
