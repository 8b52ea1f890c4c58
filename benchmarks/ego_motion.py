"""How far the ego moves in a real drive, and how many independent views the sequence pipeline counts in it.

For each set (and each of ``--windows`` contiguous windows, as ``joint_refinement.py --windows`` cuts them), the
ego motion that ``calibrate`` uses (:class:`robustcalib.data.odometry.EgoMotion`: the frames' ``ego_pose``, else
KISS-ICP LiDAR odometry) gives the distance driven, the mean speed, the heading change, the independent views
(:func:`robustcalib.methods.joint.independent_views`) and the largest ego displacement while a 10 Hz LiDAR
sweeps the camera's horizontal field of view (the motion skew a calibration sees in the image; robustcalib.data.deskew).

    .venv/bin/python benchmarks/ego_motion.py --sets kitti_raw --windows 3 --name ego_motion_kitti_raw

Writes ``<out>/<name>.json`` and ``<out>/<name>.md``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from joint_refinement import REPO, sets_of, windows, write_outputs  # noqa: E402

SWEEP_S = 0.1


def motion_row(label: str, frames: list) -> dict:
    """Ego motion of one sequence of frames (in time order)."""
    from scipy.spatial.transform import Rotation

    from robustcalib.data.odometry import EgoMotion
    from robustcalib.methods.joint import independent_views

    motion = EgoMotion()
    t0 = time.perf_counter()
    poses = [motion.pose(f) for f in frames]
    if any(P is None for P in poses):
        return {"set": label, "frames": len(frames), "motion": motion.source}
    poses = np.stack(poses)
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    heading = Rotation.from_matrix(poses[:, :3, :3]).as_euler("ZYX", degrees=True)[:, 0]
    row = {"set": label, "frames": len(frames), "motion": motion.source, "distance_m": float(steps.sum()),
           "heading_change_deg": float(np.ptp(heading)), "views": int(independent_views(poses).max() + 1),
           "odometry_s": time.perf_counter() - t0}
    times = [f.extras.get("time") for f in frames]
    if None not in times and len(frames) > 1:  # speeds need the frames' times
        cam = next(iter(frames[0].cameras.values()))
        hfov = float(np.degrees(2 * np.arctan(cam.width / 2 / cam.K[0, 0])))
        speed = steps / np.diff(times)
        row.update(seconds=times[-1] - times[0], speed_mps=float(speed.mean()), top_speed_mps=float(speed.max()),
                   camera_hfov_deg=hfov, skew_in_view_cm=float(speed.max() * SWEEP_S * hfov / 360 * 100))
    return row


def table(rows: list, meta: dict) -> str:
    out = [f"Command: `{meta['command']}` ({meta['total_s']:.0f} s). Ego motion as `calibrate` sees it (the frames' "
           "`ego_pose`, else KISS-ICP LiDAR odometry); views: independent views of the sequence pipeline (a new one "
           "after 1 m or 0.2 rad, `robustcalib.methods.joint.independent_views`); skew in view: the ego's travel, at "
           "the top speed, while a 10 Hz sweep crosses the camera's horizontal field of view.", "",
           "| set | frames | motion from | seconds | driven m | mean speed m/s | top speed m/s | heading change deg | "
           "views | skew in view cm |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        cell = lambda k, f: format(r[k], f) if k in r else ""  # noqa: E731
        out.append(f"| {r['set']} | {r['frames']} | {r['motion']} | {cell('seconds', '.1f')} | "
                   f"{cell('distance_m', '.2f')} | {cell('speed_mps', '.2f')} | {cell('top_speed_mps', '.2f')} | "
                   f"{cell('heading_change_deg', '.2f')} | {cell('views', 'd')} | {cell('skew_in_view_cm', '.2f')} |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sets", default="kitti_raw", help="comma list: kitti_raw, radiate_fog, tri_dgp")
    p.add_argument("--windows", type=int, default=1, help="also each of this many contiguous windows (of the sets "
                                                          "with 2 frames per window)")
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--name", default="ego_motion")
    args = p.parse_args(argv)
    started, rows = time.perf_counter(), []
    for name in args.sets.split(","):
        sets = sets_of(name, 12)
        long = [s for s in sets if len(s[1]) >= 2 * args.windows]  # windows only where each gets 2 frames
        for label, frames in sets + (windows(long, args.windows) if args.windows > 1 else []):
            rows.append(motion_row(label, frames))
    meta = {"command": " ".join(["python", os.path.relpath(__file__, REPO), *(argv or sys.argv[1:])]),
            "machine": platform.machine(), "total_s": time.perf_counter() - started}
    print(write_outputs(args.out, args.name, meta, rows, table))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
