"""``robustcalib overlay RIG_OR_DIR --frame I --camera NAME [--perturb ...] --out out.png``."""

from __future__ import annotations


def add_arguments(p):
    p.add_argument("source", help="rig.yaml, a folder holding one, or '<format>:<path>' (see robustcalib.data.sources)")
    p.add_argument("--frame", type=int, default=0, help="frame index")
    p.add_argument("--camera", default=None, help="camera name (default: the first)")
    p.add_argument("--perturb", default=None, help="tx,ty,tz,rx,ry,rz in cm and degrees, applied as T = dT @ T_gt")
    p.add_argument("--color", choices=("intensity", "depth"), default="depth")
    p.add_argument("--radius", type=int, default=1, help="point half-size in pixels")
    p.add_argument("--out", required=True, help="output PNG")


def run(args) -> int:
    import numpy as np

    from robustcalib.data.sources import open_source
    from robustcalib.errors import fail
    from robustcalib.evaluation.alignment import edge_alignment_score
    from robustcalib.geometry.perturbation import apply_perturbation
    from robustcalib.visualize import draw_overlay, save_png

    source = open_source(args.source)
    if not 0 <= args.frame < len(source):
        raise fail(args.source, f"frame {args.frame} out of range (0..{len(source) - 1})")
    frame = source[args.frame]
    name = args.camera or next(iter(frame.images), None) or source.camera_names[0]
    camera, image = frame.camera(name), frame.image(name)
    T = camera.T_cam_lidar
    if args.perturb:
        try:
            vals = [float(x) for x in args.perturb.split(",")]
        except ValueError:
            vals = []
        if len(vals) != 6:
            raise fail("--perturb", f"expected 6 comma-separated numbers tx,ty,tz (cm),rx,ry,rz (deg), got '{args.perturb}'")
        T = apply_perturbation(T, np.concatenate([np.array(vals[:3]) / 100.0, np.radians(vals[3:])]))
    save_png(args.out, draw_overlay(image, frame.points, camera, T, color_by=args.color, point_radius=args.radius))
    score = edge_alignment_score(image, frame.points, camera, T)
    print(f"{frame.name} camera {name}: {len(frame.points)} points, edge-alignment score {score:.3f} -> {args.out}")
    return 0
