"""``robustcalib train CONFIG [key=value ...] [--resume] [--out DIR]`` (single process or under torchrun)."""

from __future__ import annotations

from pathlib import Path


def add_arguments(parser) -> None:
    parser.add_argument("config", help="YAML config (see configs/*.yaml and docs/training.md)")
    parser.add_argument("overrides", nargs="*", metavar="key=value",
                        help="dotted overrides, e.g. train.lr=0.005 model.posenet.backbone=resnet18")
    parser.add_argument("--out", default=None, help="output folder (default: runs/<config name>)")
    parser.add_argument("--resume", action="store_true", help="continue exactly from OUT/last.pt")
    parser.add_argument("--max-minutes", type=float, default=None,
                        help="stop after this much wall-clock time, saving last.pt (continue with --resume)")


def run(args) -> int:
    from robustcalib.config import load_config
    from robustcalib.engine.train import train

    cfg = load_config(args.config, args.overrides)
    out = Path(args.out) if args.out else Path("runs") / Path(args.config).stem
    if args.max_minutes is not None and args.max_minutes <= 0:
        raise SystemExit(f"robustcalib train: --max-minutes must be > 0, got {args.max_minutes}")
    max_seconds = None if args.max_minutes is None else 60.0 * args.max_minutes
    result = train(cfg, out, resume=args.resume, config_name=str(args.config), max_seconds=max_seconds)
    if result.get("val") is not None:
        c = result["val"]["corrected"]
        print(f"done: {result['step']} steps; validation t_mean {c['t_mean_cm']:.3f} cm, "
              f"r_mean {c['r_mean_deg']:.3f} deg; checkpoints in {out}")
    else:
        print(f"done: {result['step']} steps; checkpoints in {out}")
    return 0
