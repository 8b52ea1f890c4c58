"""``robustcalib demo [--out DIR] [--rig RIG]``: the real job end to end, on a short simulated drive.

1. frames: a simulated drive (:data:`DEMO_FRAMES` frames 0.3 s apart, a randomized rig: a camera and mount that
   no training run used, seed far from every training seed) written as a rig with its true extrinsic; or the
   user's ``--rig`` (whose ``T_cam_lidar`` are then taken as the truth);
2. decalibrate every camera by a draw from +-10 cm / +-1 deg per axis (the paper's range) and write that rig;
3. calibrate the decalibrated drive as ``robustcalib calibrate`` does by default for a sequence (``learned+joint``:
   the shipped model's single shot per frame, then the joint fit over the drive's independent views with its
   held-back verdict and per-axis 1-sigma);
4. print per axis the error at the start and after, the verdict with its reason and the 1-sigma; write
   ``result.yaml`` and the HTML report.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from robustcalib.constants import MAX_ROTATION_DEG, MAX_TRANSLATION_M

#: The demo's seed: far from every training seed (training uses seeds < 10_000) and from the joint verdict's tuning
#: seeds (500-519). It was not picked for its result: ``benchmarks/demo_seeds.py`` runs the demo on it and the
#: next seeds and reports how many meet the demo's target (RESULTS.md).
DEMO_SEED = 20_261
#: Frames of the simulated drive (0.3 s apart: about 7 m of driving, 12 or more independent views).
DEMO_FRAMES = 24
AXES = ("tx", "ty", "tz", "rx", "ry", "rz")


def add_arguments(p):
    p.add_argument("--out", default="robustcalib_demo", help="output folder (default: ./robustcalib_demo)")
    p.add_argument("--rig", help="run on this rig (its T_cam_lidar are taken as the truth) instead of the simulator")
    p.add_argument("--checkpoint", help="model to use (default: the shipped robustcalib/weights/crossmodal.pt)")
    p.add_argument("--frames", type=int, default=DEMO_FRAMES, help=f"frames to simulate / use (default: {DEMO_FRAMES})")
    p.add_argument("--seed", type=int, default=DEMO_SEED, help="scene, rig and perturbation seed")
    p.add_argument("--render-scale", type=float, default=0.5, help="simulated camera resolution factor (default 0.5)")
    p.add_argument("--max-translation-cm", type=float, default=MAX_TRANSLATION_M * 100, help="decalibration range (cm, per axis)")
    p.add_argument("--max-rotation-deg", type=float, default=MAX_ROTATION_DEG, help="decalibration range (deg, per axis)")
    p.add_argument("--no-report", action="store_true", help="skip the HTML report")


def signed_errors(T, T_gt) -> np.ndarray:
    """``(6,)`` error of ``T`` against ``T_gt`` per axis: cm, deg (``E = T inv(T_gt)``, Euler XYZ)."""
    from robustcalib.geometry.transforms import invert_np, matrix_to_euler_np

    E = np.asarray(T) @ invert_np(T_gt)
    return np.r_[E[:3, 3] * 100, np.degrees(matrix_to_euler_np(E[:3, :3]))]


def summary_lines(result: dict, truth: dict) -> list:
    """Per camera: a table of start -> result per axis with the 1-sigma, then the verdict with its reason."""
    from robustcalib.evaluation.metrics import calibration_errors

    lines = []
    for cam, e in result["cameras"].items():
        if e.get("status") == "failed":
            lines.append(f"{cam}: FAILED - {e.get('error')}")
            continue
        start, end = signed_errors(e["T_cam_lidar_initial"], truth[cam]), signed_errors(e["T_cam_lidar"], truth[cam])
        u = e.get("uncertainty") or {}
        sig = list(u.get("sigma_cm") or [np.nan] * 3) + list(u.get("sigma_deg") or [np.nan] * 3)
        lines.append(f"{cam}: error vs truth per axis (start -> result, 1-sigma of the fit)")
        for k, a in enumerate(AXES):
            unit = "cm " if k < 3 else "deg"
            lines.append(f"    {a}: {start[k]:+7.2f} -> {end[k]:+7.2f} {unit}   (1-sigma {sig[k]:.2f})")
        e0, e1 = calibration_errors(e["T_cam_lidar_initial"], truth[cam]), calibration_errors(e["T_cam_lidar"], truth[cam])
        t0, t1 = float(e0["t_norm_cm"][0]), float(e1["t_norm_cm"][0])
        r0, r1 = float(e0["geodesic_deg"][0]), float(e1["geodesic_deg"][0])
        lines.append(f"    total: {t0:.2f} -> {t1:.2f} cm, {r0:.3f} -> {r1:.3f} deg "
                     f"(result / start: {t1 / max(t0, 1e-9):.2f} translation, {r1 / max(r0, 1e-9):.2f} rotation)")
        word = "APPLIED" if e.get("applied") else "NOT applied, initial extrinsic kept"
        lines.append(f"    verdict: {e.get('status')} -> {word}: {e.get('reason', '')} "
                     f"({e.get('frames_used', '?')} independent views of {e.get('frames_prepared', '?')} frames)")
    return lines


def run(args) -> int:
    from robustcalib.data.rig import write_rig_dataset, write_rig_with_extrinsics
    from robustcalib.data.sources import open_source
    from robustcalib.evaluation.calibrate import add_ground_truth, calibrate_rig, load_context, write_result
    from robustcalib.geometry.perturbation import apply_perturbation, sample_perturbations

    started = time.perf_counter()
    out = Path(args.out)
    ctx = load_context(args.checkpoint)  # fail early (clear message) when no model is available
    if args.rig:
        from robustcalib.data.rig import read_rig

        truth_source = read_rig(args.rig)
        truth_rig = Path(truth_source.path)
        print(f"using rig {truth_rig} ({len(truth_source)} frames, cameras {', '.join(truth_source.camera_names)})")
    else:
        from robustcalib.sim.source import SimulatedSource

        sim = SimulatedSource(seed=args.seed, n_frames=args.frames, rig="random", render_scale=args.render_scale, dt=0.3)
        print(f"simulating a {args.frames}-frame drive with a randomized rig (seed {args.seed}) ...", flush=True)
        truth_rig = write_rig_dataset(out / "truth", (sim[i] for i in range(len(sim))), cameras=sim.cameras)
        truth_source = open_source(truth_rig)
        print(f"  wrote {truth_rig} ({time.perf_counter() - started:.0f} s)")
    truth = {name: cam.T_cam_lidar for name, cam in truth_source[0].cameras.items()}
    draws = sample_perturbations(len(truth), args.max_translation_cm / 100.0, args.max_rotation_deg, rng=args.seed)
    perturbations = dict(zip(truth, draws))
    for name, p in perturbations.items():
        print(f"  decalibrating {name}: t [{', '.join(f'{x * 100:+.2f}' for x in p[:3])}] cm, "
              f"r [{', '.join(f'{np.degrees(x):+.3f}' for x in p[3:])}] deg")
    decal_rig = write_rig_with_extrinsics(truth_rig, out / "decalibrated",
                                          {n: apply_perturbation(T, perturbations[n]) for n, T in truth.items()})
    decal_source = open_source(decal_rig)
    print(f"calibrating {decal_rig} as `robustcalib calibrate` does for a drive (learned+joint) ...", flush=True)
    t0 = time.perf_counter()
    result = calibrate_rig(decal_source, None, ctx)
    result["rig"] = str(decal_rig)
    add_ground_truth(result, truth)
    result_path = write_result(out / "result.yaml", result)
    print(f"  done in {time.perf_counter() - t0:.0f} s (method {result['method']})")
    print("\n".join(summary_lines(result, truth)))
    if not args.no_report:
        from robustcalib.evaluation.report import write_report

        report = write_report(out / "report.html", decal_source, result, ground_truth=truth,
                              intensity_threshold=ctx.data("intensity_threshold"))
        print(f"wrote {result_path} and {report} (open it in a browser)")
    print(f"demo took {time.perf_counter() - started:.0f} s")
    return 0
