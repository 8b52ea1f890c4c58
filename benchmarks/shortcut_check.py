"""Shortcut data check of a training config (robustcalib.evaluation.shortcut): can a linear read-out of the
LiDAR channels alone predict the decalibration of its training samples? Pass: held-out R^2 < 0.1 on every axis.

    # the shipped model's data (configs/default_sim.yaml: seed 0, 480 frames, scale 0.3, 4 frames a street),
    # simulated on the fly instead of read from runs/data/sim_train:
    python benchmarks/shortcut_check.py --config configs/default_sim.yaml --name default_sim \\
        data.source=simulator "data.train={seed: 0, n_frames: 480, render_scale: 0.3, frames_per_scene: 4}"
    python benchmarks/shortcut_check.py --config CFG --samples 100 --quick

Writes ``OUT/shortcut_<name>.json`` and ``.md`` (name: ``--name`` or the config's stem). Exit status 0 either
way (it is a measurement); ``--strict`` exits 1 when the data is flagged.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", required=True, help="training config (YAML)")
    p.add_argument("overrides", nargs="*", help="key=value config overrides (as for `robustcalib train`)")
    p.add_argument("--samples", type=int, default=400, help="training samples measured")
    p.add_argument("--per-frame", type=int, default=4, help="decalibrations per (frame, camera) (epochs 0, 1, ...)")
    p.add_argument("--folds", type=int, default=5, help="held-out folds (grouped by frame)")
    p.add_argument("--threshold", type=float, default=0.1, help="pass when R^2 < this on every axis")
    p.add_argument("--split", default="train", choices=("train", "val"))
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--name", help="output stem suffix (default: the config's file stem)")
    p.add_argument("--quick", action="store_true", help="60 samples (a smoke run)")
    p.add_argument("--strict", action="store_true", help="exit 1 when the data is flagged")
    args = p.parse_args(argv)
    if args.quick:
        args.samples = 60
    return args


def main(argv=None) -> int:
    from robustcalib.config import load_config
    from robustcalib.data.augment import HomographyRigSource
    from robustcalib.data.build import CachedSource, ConcatSource, build_dataset, build_source
    from robustcalib.errors import RobustCalibError
    from robustcalib.evaluation.shortcut import format_shortcut, shortcut_check

    args = parse_args(argv)
    t0 = time.time()
    try:
        cfg = load_config(args.config, args.overrides)
        # one frame in memory: collect() takes the draws of a frame one after the other; under a homography
        # source (it warps afresh each epoch, so it must stay outermost)
        source = build_source(cfg["data"], args.split)
        if isinstance(source, HomographyRigSource):
            source.source = CachedSource(source.source, max_frames=1)
        elif not isinstance(source, ConcatSource):  # a mix's parts cache as their config says (and warp outside it)
            source = CachedSource(source, max_frames=1)
        dataset = build_dataset(dict(cfg, data=dict(cfg["data"], val_perturbations=None)), "train", source=source)
        res = shortcut_check(dataset, args.samples, args.per_frame, args.folds, args.threshold, seed=cfg["seed"])
    except RobustCalibError as exc:
        print(f"shortcut_check: {exc}", file=sys.stderr)
        return 2
    name = args.name or Path(args.config).stem
    cmd = "python benchmarks/shortcut_check.py " + " ".join(
        (f'"{a}"' if " " in a else a) for a in (argv if argv is not None else sys.argv[1:]))
    spec = {k: v for k, v in (cfg["data"].get(args.split) or {}).items()}
    res.update(command=cmd, config=args.config, overrides=args.overrides, split=args.split, source=cfg["data"]["source"],
               split_settings=spec, seconds=round(time.time() - t0, 1))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    md = [f"Shortcut check of `{args.config}` {' '.join(args.overrides)} ({args.split} split, source "
          f"`{cfg['data']['source']}`): `{cmd}` ({res['seconds']:.0f} s). Held-out R² of a ridge regression from "
          "LiDAR-only features (ground plane of the camera-frame points under T_init, per-region x/y/z/intensity "
          f"statistics) to each decalibration axis, {res['folds']} folds grouped by frame; pass: R² < "
          f"{args.threshold:g} on every axis.", "", format_shortcut(res, name)]
    (out / f"shortcut_{name}.md").write_text("\n".join(md) + "\n")
    (out / f"shortcut_{name}.json").write_text(json.dumps(res, indent=2, default=str))
    print("\n".join(md))
    return 1 if args.strict and not res["passed"] else 0


if __name__ == "__main__":
    sys.exit(main())
