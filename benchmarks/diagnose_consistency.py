"""Why does (or doesn't) a checkpoint's PoseNet converge? Loss landscapes and prediction statistics.

    .venv/bin/python benchmarks/diagnose_consistency.py runs/default/full/last.pt [--samples 32] [--split val]

For the first ``--samples`` samples of the config's validation (or training) split:

1. the T_pred terms of the consistency loss (CE of the intensity map, L1 of the depth map) evaluated at the
   ground truth shifted along one axis at a time (-1 .. +1 decalibration units: 10 cm, 1 deg): the minimum of
   a well-trained map lies at 0; a minimum elsewhere is a bias PoseNet can learn;
2. the loss at T_gt, at T_init and at PoseNet's T_pred;
3. the mean and spread of PoseNet's predicted correction and of its signed error (a large mean with a small
   spread is a constant offset learned by the heads' biases, not a per-sample estimate).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from robustcalib.data.build import build_dataset
from robustcalib.data.samples import collate_samples
from robustcalib.engine.checkpoint import checkpoint_config, load_checkpoint
from robustcalib.engine.train import NETS, make_pseudo_image
from robustcalib.geometry.transforms import invert, matrix_to_pose, pose_to_matrix
from robustcalib.losses.consistency import build_criterion
from robustcalib.models import build_model

AXES = ("tx", "ty", "tz", "rx", "ry", "rz")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--samples", type=int, default=32)
    ap.add_argument("--split", choices=("val", "train"), default="val")
    args = ap.parse_args()
    torch.set_num_threads(1)
    ck = load_checkpoint(args.checkpoint)
    cfg = checkpoint_config(ck, args.checkpoint)
    model = build_model(cfg)
    for n in NETS:
        if getattr(model, n) is not None and n in ck["model"]:
            getattr(model, n).load_state_dict(ck["model"][n])
    model.eval()
    ds = build_dataset(cfg, args.split)
    batch = collate_samples([ds[i] for i in range(min(args.samples, len(ds)))])
    crit = build_criterion(cfg)
    units = np.array([cfg["data"]["max_translation"]] * 3 + [np.radians(cfg["data"]["max_rotation_deg"])] * 3)
    shifts = np.linspace(-1, 1, 9)
    print(f"{args.checkpoint}: step {ck['step']}, {len(batch['T_gt'])} {args.split} samples")
    with torch.no_grad():
        out = model(make_pseudo_image(batch, cfg["data"]["max_depth"]), batch["T_init"])
        print("\nT_pred terms at T_gt shifted along one axis (units: " + ", ".join(
            f"{x:g}" for x in (units[0], np.degrees(units[3]))) + " m / deg); shifts " + " ".join(f"{s:+.2f}" for s in shifts))
        for axis, name in enumerate(AXES):
            rows = {"CE": [], "L1": []}
            for s in shifts:
                p = torch.zeros(1, 6)
                p[0, axis] = float(s * units[axis])
                T = pose_to_matrix(p).expand(len(batch["T_gt"]), 4, 4) @ batch["T_gt"].float()
                losses = crit({**out, "T_pred": T}, batch)
                rows["CE"].append(float(losses["loss_intensity_pred"]))
                rows["L1"].append(float(losses["loss_depth_pred"]))
            for k, v in rows.items():
                if any(v):
                    print(f"  {name} {k}: argmin {shifts[int(np.argmin(v))]:+.2f}  " + " ".join(f"{x:.4f}" for x in v))
        print("\nloss (T_pred terms) at:")
        for name, T in (("T_gt", batch["T_gt"]), ("T_init", batch["T_init"]), ("T_pred", out["T_pred"])):
            losses = crit({**out, "T_pred": T.float()}, batch)
            print(f"  {name:6s} CE {float(losses['loss_intensity_pred']):.4f}  L1 {float(losses['loss_depth_pred']):.4f}")
        err = matrix_to_pose(out["T_pred"].double() @ invert(batch["T_gt"].double())).numpy()
        pose = out["pose"].double().numpy()
        scale = np.array([100.0] * 3 + [np.degrees(1.0)] * 3)
        print("\n(cm, cm, cm, deg, deg, deg)      " + "  ".join(f"{a:>7s}" for a in AXES))
        for label, x in (("predicted correction, mean", pose.mean(0)), ("predicted correction, std", pose.std(0)),
                         ("signed error, mean", err.mean(0)), ("mean |error|", np.abs(err).mean(0))):
            print(f"{label:32s} " + "  ".join(f"{v:+7.3f}" for v in x * scale))


if __name__ == "__main__":
    main()
