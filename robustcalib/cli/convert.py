"""``robustcalib convert FORMAT SRC DST``: write a dataset in the rig format (checks every file it reads)."""

from __future__ import annotations

FORMATS = ("kitti-odometry", "kitti-raw", "kitti-object", "nuscenes", "pcd-rig")


def add_arguments(p):
    p.add_argument("format", choices=FORMATS, help="source dataset layout")
    p.add_argument("src", help="dataset folder (KITTI odometry root, raw date folder, object split, nuScenes dataroot)")
    p.add_argument("dst", help="output folder: DST/rig.yaml, or DST/calib_NNN/rig.yaml per distinct calibration")
    p.add_argument("--link", action="store_true", help="hard-link scans and images instead of copying")
    p.add_argument("--nuscenes-version", default="v1.0-mini", help="nuScenes table version folder")
    p.add_argument("--cameras", default=None, help="comma-separated nuScenes cameras (default: all six)")


def run(args) -> int:
    from robustcalib.data.convert import convert

    kwargs = {}
    if args.format == "nuscenes":
        kwargs["version"] = args.nuscenes_version
        if args.cameras:
            kwargs["cameras"] = args.cameras.split(",")
    outputs = convert(args.format, args.src, args.dst, link=args.link, **kwargs)
    for path in outputs:
        print(f"wrote {path}")
    return 0
