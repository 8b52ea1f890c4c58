"""``robustcalib convert FORMAT SRC DST``: write a dataset or a ROS bag in the rig format (checks every file it reads).

``convert rosbag BAG DST --lidar-topic T --camera-topic NAME=IMAGE_TOPIC[:CAMERA_INFO_TOPIC] ...`` reads ROS 1
``.bag``, ROS 2 bag folders (sqlite3 / mcap) and plain ``.mcap`` (see :mod:`robustcalib.data.rosbag`).
``--lidar-odometry [--sweep-s S]`` adds each frame's ego pose from LiDAR odometry (and has the loader deskew
scans that are not motion-compensated; :func:`robustcalib.data.odometry.add_ego_motion`).
"""

from __future__ import annotations

FORMATS = ("kitti-odometry", "kitti-raw", "kitti-object", "nuscenes", "pcd-rig", "rosbag")


def add_bag_arguments(p):
    """The options of a ROS bag source (shared with ``calibrate BAG``)."""
    g = p.add_argument_group("ROS bags (.bag, ROS 2 bag folder, .mcap)")
    g.add_argument("--lidar-topic", help="sensor_msgs/PointCloud2 topic")
    g.add_argument("--camera-topic", action="append", default=[], metavar="NAME=IMAGE_TOPIC[:CAMERA_INFO_TOPIC]",
                   help="a camera (repeat for more); Image or CompressedImage; camera_info defaults to the "
                        "image topic's sibling 'camera_info'")
    init = g.add_mutually_exclusive_group()
    init.add_argument("--initial", metavar="T.yaml", help="initial T_cam_lidar per camera (rig.yaml, result.yaml "
                                                         "or NAME: 4x4) instead of /tf_static")
    init.add_argument("--tf", action="store_true", help="initial T_cam_lidar from the /tf_static chain (default)")
    g.add_argument("--intrinsics", action="append", metavar="FILE.yaml",
                   help="intrinsics instead of CameraInfo: rig-style 'cameras:', a ROS camera_calibration YAML or a "
                        "Kalibr camchain.yaml (pinhole-radtan, pinhole-equi, omni-radtan)")
    g.add_argument("--max-offset-ms", type=float, default=20.0, help="largest sweep-image stamp offset (default 20)")
    g.add_argument("--every", type=int, default=1, help="use every N-th LiDAR sweep (default 1)")
    g.add_argument("--max-frames", type=int, help="stop after N paired frames")
    g.add_argument("--intensity-scale", type=float, help="raw intensity x S -> [0, 1] (default: detected)")


def add_arguments(p):
    p.add_argument("format", choices=FORMATS, help="source dataset layout")
    p.add_argument("src", help="dataset folder (KITTI odometry root, raw date folder, object split, nuScenes "
                               "dataroot) or ROS bag")
    p.add_argument("dst", help="output folder: DST/rig.yaml, or DST/calib_NNN/rig.yaml per distinct calibration")
    p.add_argument("--link", action="store_true", help="hard-link scans and images instead of copying")
    p.add_argument("--nuscenes-version", default="v1.0-mini", help="nuScenes table version folder")
    p.add_argument("--cameras", default=None, help="comma-separated nuScenes cameras (default: all six)")
    m = p.add_argument_group("ego motion (a drive without poses: KITTI raw, a ROS bag)")
    m.add_argument("--lidar-odometry", action="store_true",
                   help="give every frame an ego_pose from LiDAR odometry (KISS-ICP); needs frame times")
    m.add_argument("--sweep-s", type=float, metavar="S",
                   help="with --lidar-odometry: seconds per LiDAR revolution of a scan that is not motion-compensated "
                        "(0.1 for a 10 Hz Velodyne, as KITTI raw); the loader then deskews every frame")
    add_bag_arguments(p)


def convert_bag(args, bag, dst, max_frames=None):
    """Run :func:`~robustcalib.data.rosbag.convert_rosbag` with the parsed bag options; returns rig.yaml."""
    from robustcalib.data.rosbag import convert_rosbag
    from robustcalib.errors import fail

    if not args.lidar_topic or not args.camera_topic:
        raise fail(bag, "a ROS bag needs --lidar-topic TOPIC and at least one --camera-topic NAME=IMAGE_TOPIC")
    return convert_rosbag(bag, dst, args.lidar_topic, args.camera_topic, initial=args.initial,
                          intrinsics=args.intrinsics, max_offset_ms=args.max_offset_ms, every=args.every,
                          max_frames=args.max_frames or max_frames, intensity_scale=args.intensity_scale)


def bag_as_rig(args, bag, max_frames=None):
    """Convert ``bag`` into a temporary rig folder (removed when the process exits); returns its rig.yaml."""
    import atexit
    import shutil
    import tempfile
    from pathlib import Path

    tmp = Path(tempfile.mkdtemp(prefix="robustcalib_bag_"))
    atexit.register(shutil.rmtree, tmp, ignore_errors=True)
    return convert_bag(args, bag, tmp / "rig", max_frames)


def run(args) -> int:
    from robustcalib.errors import fail

    if args.sweep_s is not None and not args.lidar_odometry:
        raise fail("convert --sweep-s", "needs --lidar-odometry (deskewing needs every frame's ego pose)")
    if args.format == "rosbag":
        outputs = [convert_bag(args, args.src, args.dst)]
    else:
        from robustcalib.data.convert import convert

        kwargs = {}
        if args.format == "nuscenes":
            kwargs["version"] = args.nuscenes_version
            if args.cameras:
                kwargs["cameras"] = args.cameras.split(",")
        outputs = convert(args.format, args.src, args.dst, link=args.link, **kwargs)
    for path in outputs:
        if args.lidar_odometry:
            from robustcalib.data.odometry import add_ego_motion

            add_ego_motion(path, sweep_s=args.sweep_s)
        print(f"wrote {path}" + (" (ego poses from LiDAR odometry"
                                 + (f", deskewed on load, sweep {args.sweep_s:g} s)" if args.sweep_s else ")")
                                 if args.lidar_odometry else ""))
    return 0
