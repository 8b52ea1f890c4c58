"""``robustcalib demo [--out DIR] [--rig RIG]``: the whole job end to end on the built-in default.

1. frames: a simulated street (held-out seed, never used in training) written as a rig with its true
   extrinsics, or the user's ``--rig`` (whose ``T_cam_lidar`` are then taken as the truth);
2. decalibrate every camera by a draw from +-10 cm / +-1 deg (the paper's range) and write that rig;
3. calibrate the decalibrated rig with the shipped model (``--checkpoint`` to use another);
4. print the errors before and after, write ``result.yaml`` and the HTML report.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robustcalib.constants import MAX_ROTATION_DEG, MAX_TRANSLATION_M

#: The demo's scene seed: far from every training seed (training uses seeds < 10_000).
DEMO_SEED = 20_261


def add_arguments(p):
    p.add_argument("--out", default="robustcalib_demo", help="output folder (default: ./robustcalib_demo)")
    p.add_argument("--rig", help="run on this rig (its T_cam_lidar are taken as the truth) instead of the simulator")
    p.add_argument("--checkpoint", help="model to use (default: the shipped robustcalib/weights/crossmodal.pt)")
    p.add_argument("--frames", type=int, default=4, help="frames to simulate / use (default: 4)")
    p.add_argument("--seed", type=int, default=DEMO_SEED, help="scene and perturbation seed")
    p.add_argument("--max-translation-cm", type=float, default=MAX_TRANSLATION_M * 100, help="decalibration range (cm, per axis)")
    p.add_argument("--max-rotation-deg", type=float, default=MAX_ROTATION_DEG, help="decalibration range (deg, per axis)")


def run(args) -> int:
    from robustcalib.data.rig import write_rig_dataset, write_rig_with_extrinsics
    from robustcalib.data.sources import open_source
    from robustcalib.evaluation.calibrate import (add_ground_truth, calibrate_rig, format_summary, load_context,
                                                  write_result)
    from robustcalib.evaluation.report import write_report
    from robustcalib.geometry.perturbation import apply_perturbation, sample_perturbations

    out = Path(args.out)
    ctx = load_context(args.checkpoint)  # fail early (clear message) when no model is available
    if args.rig:
        from robustcalib.data.rig import read_rig

        truth_source = read_rig(args.rig)
        truth_rig = Path(truth_source.path)
        print(f"using rig {truth_rig} ({len(truth_source)} frames, cameras {', '.join(truth_source.camera_names)})")
    else:
        from robustcalib.sim.source import SimulatedSource

        sim = SimulatedSource(seed=args.seed, n_frames=args.frames, rig="kitti")
        print(f"simulating {args.frames} frames of a KITTI-like street (seed {args.seed}) ...")
        truth_rig = write_rig_dataset(out / "truth", (sim[i] for i in range(len(sim))), cameras=sim.cameras)
        truth_source = open_source(truth_rig)
        print(f"  wrote {truth_rig}")
    truth = {name: cam.T_cam_lidar for name, cam in truth_source[0].cameras.items()}
    draws = sample_perturbations(len(truth), args.max_translation_cm / 100.0, args.max_rotation_deg, rng=args.seed)
    perturbations = dict(zip(truth, draws))
    for name, p in perturbations.items():
        print(f"  decalibrating {name}: t [{', '.join(f'{x * 100:+.2f}' for x in p[:3])}] cm, "
              f"r [{', '.join(f'{np.degrees(x):+.3f}' for x in p[3:])}] deg")
    decal_rig = write_rig_with_extrinsics(truth_rig, out / "decalibrated",
                                          {n: apply_perturbation(T, perturbations[n]) for n, T in truth.items()})
    decal_source = open_source(decal_rig)
    print(f"calibrating {decal_rig} with {ctx.checkpoint} ...")
    result = calibrate_rig(decal_source, "learned", ctx, frames=args.frames)
    add_ground_truth(result, truth)
    result_path = write_result(out / "result.yaml", result)
    print(format_summary(result))
    report = write_report(out / "report.html", decal_source, result, ground_truth=truth,
                          intensity_threshold=ctx.data("intensity_threshold"))
    print(f"wrote {result_path} and {report}")
    return 0
