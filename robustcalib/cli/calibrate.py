"""``robustcalib calibrate [--checkpoint CKPT] RIG [--out result.yaml]``: correct every camera of a rig.

Exit status: 0 when at least one camera was calibrated (failed cameras are reported in the summary and in
``result.yaml`` with ``status: failed``), 2 when every camera failed or the input is unusable.
"""

from __future__ import annotations

import sys

from robustcalib.evaluation.calibrate import CHECK_THRESHOLD_CM, CHECK_THRESHOLD_DEG, METHODS


def add_arguments(p):
    p.add_argument("rig", help="rig.yaml (or a folder holding one) whose T_cam_lidar are the current extrinsics, "
                               "or a ROS bag (.bag, ROS 2 bag folder, .mcap) with the bag options below")
    p.add_argument("--checkpoint", help="trained checkpoint (default: the built-in model robustcalib/weights/default.pt)")
    p.add_argument("--out", default="result.yaml", help="where to write the result (default: result.yaml)")
    p.add_argument("--method", choices=METHODS, default="learned", help="estimator per frame (default: learned)")
    p.add_argument("--frames", type=int, help="use the first N frames (default: all)")
    p.add_argument("--cameras", nargs="+", help="calibrate only these cameras (default: all)")
    p.add_argument("--device", default="cpu", help="torch device (default: cpu)")
    p.add_argument("--ground-truth", help="a rig whose T_cam_lidar are the true extrinsics: adds per-camera errors")
    p.add_argument("--threshold-cm", type=float, default=CHECK_THRESHOLD_CM, help="miscalibration check: translation floor (cm)")
    p.add_argument("--threshold-deg", type=float, default=CHECK_THRESHOLD_DEG, help="miscalibration check: rotation floor (deg)")
    from robustcalib.cli.convert import add_bag_arguments

    add_bag_arguments(p)


def open_rig(path):
    """A frame source for ``path`` (the rig format, or any format the data loaders recognise)."""
    try:
        from robustcalib.data.sources import open_source
    except ImportError:
        from robustcalib.data.rig import read_rig as open_source
    return open_source(path)


def ground_truth_of(path) -> dict:
    source = open_rig(path)
    return {name: cam.T_cam_lidar for name, cam in source[0].cameras.items()}


def run(args) -> int:
    from robustcalib.errors import fail
    from robustcalib.evaluation.calibrate import (MethodContext, add_ground_truth, calibrate_rig, format_summary,
                                                  load_context, write_result)

    from robustcalib.data.rosbag import is_bag

    rig = args.rig
    if is_bag(rig):  # a ROS bag: converted into a temporary rig first (the first --frames frames only)
        from robustcalib.cli.convert import bag_as_rig

        rig = bag_as_rig(args, rig, args.frames)
    source = open_rig(rig)
    if args.method == "classical" and not args.checkpoint:
        ctx = MethodContext(device=args.device)
    else:
        ctx = load_context(args.checkpoint, args.device)
    check = {"threshold_cm": args.threshold_cm, "threshold_deg": args.threshold_deg}
    result = calibrate_rig(source, args.method, ctx, args.frames, args.cameras, check)
    result["rig"] = str(args.rig)
    if args.ground_truth:
        add_ground_truth(result, ground_truth_of(args.ground_truth))
    write_result(args.out, result)
    print(format_summary(result))
    print(f"wrote {args.out}")
    if not any(e.get("status") == "ok" for e in result["cameras"].values()):
        raise fail(args.rig, "every camera failed to calibrate (see above)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(0)
