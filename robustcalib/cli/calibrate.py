"""``robustcalib calibrate [--checkpoint CKPT] RIG [--out result.yaml]``: correct every camera of a rig.

Exit status: 0 when at least one camera did not fail (failed cameras are reported in the summary and in
``result.yaml`` with ``status: failed``; a camera whose correction is not applied, ``status: not_significant``
(a single-shot correction within the check's limit), ``unobservable`` etc., keeps its initial extrinsic and counts
as done), 2 when every camera failed or the input is unusable.
"""

from __future__ import annotations

from robustcalib.evaluation.calibrate import CHECK_THRESHOLD_CM, CHECK_THRESHOLD_DEG, COARSE_DEFAULT
from robustcalib.methods.coarse import AUTO, STAGES
from robustcalib.methods.registry import METHODS


def add_arguments(p):
    p.add_argument("rig", help="rig.yaml (or a folder holding one) whose T_cam_lidar are the current extrinsics, "
                               "or a ROS bag (.bag, ROS 2 bag folder, .mcap) with the bag options below")
    p.add_argument("--checkpoint", help="trained checkpoint (default: the built-in model robustcalib/weights/crossmodal.pt)")
    p.add_argument("--out", default="result.yaml", help="where to write the result (default: result.yaml)")
    p.add_argument("--method", choices=METHODS, default=None,
                   help="pipeline (default: learned for one frame, learned+joint for a sequence; docs/methods.md)")
    p.add_argument("--coarse", default=COARSE_DEFAULT, metavar="auto|none|STAGE[,STAGE]",
                   help="coarse stages before the joint refinement, for a guess beyond its reach (+-10 cm / +-1 deg): "
                        f"{', '.join(STAGES)}, chained in order; auto (default): the installed ones of "
                        f"{','.join(AUTO)}; none: the joint refinement alone; from a rough guess: motion,walk or "
                        "motion,appearance (docs/methods.md)")
    p.add_argument("--joint-frames", type=int, default=12, help="joint refinement: at most N selected frames (default 12)")
    p.add_argument("--frames", type=int, help="use the first N frames (default: all)")
    p.add_argument("--cameras", nargs="+", help="calibrate only these cameras (default: all)")
    p.add_argument("--device", default="cpu", help="torch device (default: cpu)")
    p.add_argument("--ground-truth", help="a rig whose T_cam_lidar are the true extrinsics: adds per-camera errors")
    p.add_argument("--threshold-cm", type=float, default=CHECK_THRESHOLD_CM, help="miscalibration check: translation floor (cm)")
    p.add_argument("--threshold-deg", type=float, default=CHECK_THRESHOLD_DEG, help="miscalibration check: rotation floor (deg)")
    p.add_argument("--confirm", metavar="OTHER", help="another drive of the same rig (a rig or dataset folder): a "
                                                     "correction is applied only when its frames confirm it too")
    from robustcalib.cli.convert import add_bag_arguments

    add_bag_arguments(p)


def open_rig(path):
    """A frame source for ``path`` (the rig format, or any format the data loaders recognise)."""
    from robustcalib.data.sources import open_source

    return open_source(path)


def ground_truth_of(path) -> dict:
    source = open_rig(path)
    return {name: cam.T_cam_lidar for name, cam in source[0].cameras.items()}


def run(args) -> int:
    from robustcalib.errors import fail
    from robustcalib.evaluation.calibrate import (MethodContext, add_ground_truth, calibrate_rig, format_summary,
                                                  load_context, write_result)
    from robustcalib.methods.registry import default_method, get_pipeline

    from robustcalib.data.rosbag import is_bag

    rig = args.rig
    if is_bag(rig):  # a ROS bag: converted into a temporary rig first (the first --frames frames only)
        from robustcalib.cli.convert import bag_as_rig

        rig = bag_as_rig(args, rig, args.frames)
    source = open_rig(rig)
    n = len(source) if args.frames is None else min(args.frames, len(source))
    method = args.method or default_method(n)
    if not get_pipeline(method).needs_model and not args.checkpoint:
        ctx = MethodContext(device=args.device)
    else:
        ctx = load_context(args.checkpoint, args.device)
    check = {"threshold_cm": args.threshold_cm, "threshold_deg": args.threshold_deg}
    other = None
    if args.confirm:  # a wrong path or a drive without these cameras fails before the calibration runs
        from robustcalib.evaluation.confirm import check_drive

        other = open_rig(args.confirm)
        check_drive(args.cameras or source.camera_names, other, str(args.confirm))
    from robustcalib.evaluation.calibrate import coarse_stages

    coarse_stages(args.coarse, method)  # a bad --coarse fails before any frame is read
    result = calibrate_rig(source, method, ctx, args.frames, args.cameras, check, joint_frames=args.joint_frames,
                           coarse=args.coarse)
    result["rig"] = str(args.rig)
    if args.confirm:
        from robustcalib.evaluation.confirm import confirm_on_drive

        confirm_on_drive(result, other, cap=args.joint_frames, name=str(args.confirm))
    if args.ground_truth:
        add_ground_truth(result, ground_truth_of(args.ground_truth))
    write_result(args.out, result)
    print(format_summary(result))
    print(f"wrote {args.out}")
    if all(e.get("status") == "failed" for e in result["cameras"].values()):
        raise fail(args.rig, "every camera failed to calibrate (see above)")
    return 0

