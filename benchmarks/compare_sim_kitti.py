"""Compare simulated KITTI-like frames with real KITTI raw frames, in numbers, and draw the docs' overlay.

    .venv/bin/python benchmarks/compare_sim_kitti.py [--kitti ../shared/data/kitti_raw/2011_09_26] [--frames 4]
        [--overlay docs/img/sim_overlay.png] [--real-overlay /tmp/kitti_overlay.png]

For each set: points per frame, share of points in the image, intensity percentiles, the share below the
binary-label threshold, the histogram valley between the two intensity modes, and the edge-alignment score
(`robustcalib.evaluation.alignment`) at GT versus +-1 deg / +-10 cm single-axis perturbations. The real
KITTI frames are read from the shared data folder (never copied); when it is absent only the simulator is reported.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from robustcalib.evaluation.alignment import edge_alignment_score
from robustcalib.geometry.perturbation import apply_perturbation
from robustcalib.geometry.projection import project_lidar
from robustcalib.sim.materials import INTENSITY_THRESHOLD

AXES = ["tx", "ty", "tz", "rx", "ry", "rz"]


def in_image_share(frame, cam_name):
    cam = frame.camera(cam_name)
    proj = project_lidar(torch.from_numpy(frame.points)[None].double(), torch.from_numpy(cam.T_cam_lidar)[None],
                         torch.from_numpy(cam.K)[None], None, cam.image_size)
    return float(proj["valid"][0].float().mean())


def histogram_valley(intensity, bins=50):
    """Intensity at the lowest histogram bin between the low mode (below 0.1) and the high mode (above)."""
    h, edges = np.histogram(intensity, bins=bins, range=(0, 1))
    centres = (edges[:-1] + edges[1:]) / 2
    lo = int(np.argmax(h[centres < 0.1]))
    hi_idx = np.nonzero(centres >= 0.1)[0]
    hi = int(hi_idx[np.argmax(h[hi_idx])])
    valley = lo + int(np.argmin(h[lo:hi + 1]))
    return float(centres[valley]), h


def frame_stats(frames, cam_name):
    rows = {"points": [], "in_image": [], "below_thr": [], "gt": [], **{a: [] for a in AXES}}
    intensities = []
    for f in frames:
        cam = f.camera(cam_name)
        I = f.points[:, 3]
        intensities.append(I)
        rows["points"].append(len(f.points))
        rows["in_image"].append(in_image_share(f, cam_name))
        rows["below_thr"].append(float(np.mean(I < INTENSITY_THRESHOLD)))
        rows["gt"].append(edge_alignment_score(f.image(cam_name), f.points, cam, cam.T_cam_lidar))
        for k, a in enumerate(AXES):
            worst = []
            for sign in (-1, 1):
                p = np.zeros(6)
                p[k] = sign * (0.1 if k < 3 else np.radians(1.0))
                worst.append(edge_alignment_score(f.image(cam_name), f.points, cam, apply_perturbation(cam.T_cam_lidar, p)))
            rows[a].append(max(worst))
    return rows, np.concatenate(intensities)


def report(name, rows, intensity):
    valley, h = histogram_valley(intensity)
    pct = np.percentile(intensity, [10, 25, 50, 75, 90])
    print(f"\n## {name} ({len(rows['points'])} frames)")
    print(f"points per frame        : {np.median(rows['points']):.0f} (median)")
    print(f"share in the image      : {100 * np.median(rows['in_image']):.1f} %")
    print(f"intensity p10/25/50/75/90: {' / '.join(f'{v:.3f}' for v in pct)}")
    print(f"share below {INTENSITY_THRESHOLD:.2f}       : {100 * np.median(rows['below_thr']):.1f} %")
    print(f"histogram valley        : {valley:.2f}  (50 bins on [0, 1])")
    print("histogram (20 bins, % of points): " + " ".join(f"{v:.0f}" for v in 100 * np.histogram(intensity, 20, (0, 1))[0] / len(intensity)))
    gt = np.mean(rows["gt"])
    print(f"edge alignment at GT    : {gt:.3f} (mean over frames)")
    print("worst of +-1 deg / +-10 cm per axis (mean over frames): " +
          ", ".join(f"{a} {np.mean(rows[a]):.3f}{'' if np.mean(rows[a]) < gt else ' (>= GT)'}" for a in AXES))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kitti", default=str(Path(__file__).resolve().parents[2] / "shared/data/kitti_raw/2011_09_26"))
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--overlay", default="docs/img/sim_overlay.png", help="simulated overlay PNG (committed, small)")
    ap.add_argument("--real-overlay", default="/tmp/kitti_overlay.png", help="real KITTI overlay PNG (not committed)")
    args = ap.parse_args(argv)

    from PIL import Image

    from robustcalib.sim.source import SimulatedSource
    from robustcalib.visualize import draw_overlay

    # one frame per street, so the numbers are not one scene's
    src = SimulatedSource(seed=args.seed, n_frames=args.frames * 10, frames_per_scene=10)
    sim = [src[i * 10 + 5] for i in range(args.frames)]
    rows, intensity = frame_stats(sim, "cam_front")
    report("simulator, kitti rig", rows, intensity)
    f = sim[0]
    over = draw_overlay(f.image("cam_front"), f.points, f.camera("cam_front"), color_by="depth", point_radius=1)
    Path(args.overlay).parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(over[::2, ::2]).save(args.overlay, optimize=True)  # half size keeps the PNG small
    print(f"\nwrote {args.overlay} ({Path(args.overlay).stat().st_size // 1024} KB)")

    if not Path(args.kitti).is_dir():
        print(f"\nreal KITTI not found at {args.kitti}: skipped")
        return
    from robustcalib.data.kitti import read_kitti_raw

    real_src = read_kitti_raw(args.kitti)
    step = max(1, len(real_src) // args.frames)
    real = [real_src[i * step] for i in range(args.frames)]
    cam = real_src.camera_names[0]
    rows, intensity = frame_stats(real, cam)
    report(f"real KITTI raw ({args.kitti})", rows, intensity)
    f = real[0]
    over = draw_overlay(f.image(cam), f.points, f.camera(cam), color_by="depth", point_radius=1)
    Image.fromarray(over[::2, ::2]).save(args.real_overlay)
    print(f"wrote {args.real_overlay} (not for committing: KITTI is CC BY-NC-SA)")


if __name__ == "__main__":
    main()
