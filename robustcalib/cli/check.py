"""``robustcalib check RIG_OR_BAG [--result result.yaml] [--out result.yaml]``: is this extrinsic still right?

Runs the sequence pipeline (``learned+joint``, as ``calibrate`` does for a drive) on one drive, without applying
anything, and answers per camera **yes**, **off** or **cannot tell**, with the evidence: the number of
independent views, the held-back test, how far the best fit would move the extrinsic and the per-axis 1-sigma
(the rule: :mod:`robustcalib.evaluation.check`). With ``--result`` an earlier ``calibrate`` result of the same
drive is judged instead (nothing is recomputed).

Exit status, for a cron job or CI (worst camera wins):

====  =====================================================================
0     yes: the views do not prefer a correction (the extrinsic is still right)
1     off: the views held back from the fit gain from a correction; recalibrate
2     bad input (a missing or malformed file; the CLI's convention)
3     cannot tell: too few views, an ill-posed fit, a held-back gain between
      a right rig's and an off one's, or a large best fit the views do not
      back; the answer says what would settle it
====  =====================================================================
"""

from __future__ import annotations

from robustcalib.evaluation.check import TOLERANCE_CM, TOLERANCE_DEG



def add_arguments(p):
    p.add_argument("rig", help="rig.yaml (or a folder holding one) with the extrinsics to check, or a ROS bag with "
                               "the bag options below")
    p.add_argument("--result", help="judge this result.yaml of `robustcalib calibrate` on the drive instead of running it")
    p.add_argument("--out", help="also write the full result (with a 'still_right' block per camera) to this result.yaml")
    p.add_argument("--checkpoint", help="model for the single-shot start (default: the built-in model)")
    p.add_argument("--method", choices=("learned+joint", "joint"), default="learned+joint",
                   help="sequence pipeline (default learned+joint, as calibrate; joint: no model, starts at the "
                        "current extrinsic only)")
    p.add_argument("--frames", type=int, help="use the first N frames (default: all)")
    p.add_argument("--cameras", nargs="+", help="check only these cameras (default: all)")
    p.add_argument("--joint-frames", type=int, default=12, help="at most N independent views (default 12)")
    p.add_argument("--tolerance-cm", type=float, default=TOLERANCE_CM,
                   help=f"a best fit moving more than this (and twice its 1-sigma) that the held-back views do not back "
                        f"is 'cannot tell', not 'yes' (default {TOLERANCE_CM:g})")
    p.add_argument("--tolerance-deg", type=float, default=TOLERANCE_DEG,
                   help=f"the same for the rotation angle (default {TOLERANCE_DEG:g})")
    p.add_argument("--device", default="cpu")
    from robustcalib.cli.convert import add_bag_arguments

    add_bag_arguments(p)


def run(args) -> int:
    from robustcalib.cli.calibrate import open_rig
    from robustcalib.data.rosbag import is_bag
    from robustcalib.errors import fail
    from robustcalib.evaluation.calibrate import MethodContext, calibrate_rig, load_context, read_result, write_result
    from robustcalib.evaluation.check import EXIT_CODES, format_check, judge_result

    if args.result:
        result = read_result(args.result)
        if args.cameras:
            missing = sorted(set(args.cameras) - set(result["cameras"]))
            if missing:
                raise fail(args.result, f"has no camera {', '.join(missing)}")
            result["cameras"] = {c: result["cameras"][c] for c in args.cameras}
        if not any("heldout" in e or e.get("status") == "failed" for e in result["cameras"].values()):
            raise fail(args.result, "holds no joint verdict (run `robustcalib calibrate` on a drive, or `check RIG`)")
    else:
        rig = args.rig
        if is_bag(rig):
            from robustcalib.cli.convert import bag_as_rig

            rig = bag_as_rig(args, rig, args.frames)
        source = open_rig(rig)
        ctx = (MethodContext(device=args.device) if args.method == "joint" and not args.checkpoint
               else load_context(args.checkpoint, args.device))
        result = calibrate_rig(source, args.method, ctx, args.frames, args.cameras, joint_frames=args.joint_frames)
        result["rig"] = str(args.rig)
        if all(e.get("status") == "failed" for e in result["cameras"].values()):
            errors = "; ".join(f"{c}: {e.get('error')}" for c, e in result["cameras"].items())
            raise fail(args.rig, f"no camera could be checked ({errors})"[:400])
    judged = judge_result(result, tolerance_cm=args.tolerance_cm, tolerance_deg=args.tolerance_deg)
    if args.out:
        for cam, c in judged["cameras"].items():
            result["cameras"][cam]["still_right"] = {k: c[k] for k in ("answer", "sentence", "views", "t", "gain", "move", "settle")}
        result["check_answer"] = judged["answer"]
        write_result(args.out, result)
    print(format_check(judged))
    return EXIT_CODES[judged["answer"]]
