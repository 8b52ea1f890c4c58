"""The ``robustcalib`` command. Each sub-command lives in its own module ``robustcalib.cli.<name>`` with
``add_arguments(parser)`` and ``run(args) -> int``; modules are imported only when their command runs, so
``robustcalib --help`` stays fast and a missing optional dependency only affects its own command.

Errors in user input (:class:`~robustcalib.errors.RobustCalibError`) print one line
``robustcalib: error: <file>: <problem>`` and exit with status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from robustcalib.errors import RobustCalibError

#: command -> (module, one-line help). Keep alphabetical.
COMMANDS = {
    "calibrate": ("robustcalib.cli.calibrate", "correct the extrinsics of every camera of a rig (writes result.yaml)"),
    "check": ("robustcalib.cli.check", "is this extrinsic still right? yes / off / cannot tell for one drive (exit 0 / 1 / 3)"),
    "convert": ("robustcalib.cli.convert", "convert KITTI / nuScenes data or a ROS bag into the rig format"),
    "demo": ("robustcalib.cli.demo", "a simulated drive -> decalibrate -> the default sequence pipeline -> errors + HTML report"),
    "evaluate": ("robustcalib.cli.evaluate", "measure a checkpoint on a test split with fixed perturbations (paper Table 1)"),
    "export": ("robustcalib.cli.export", "export PoseNet of a checkpoint to ONNX"),
    "overlay": ("robustcalib.cli.overlay", "draw a frame's LiDAR points on its image with a given extrinsic"),
    "report": ("robustcalib.cli.report", "write a self-contained HTML report (overlays, error histograms, intensities)"),
    "simulate": ("robustcalib.cli.simulate", "render a synthetic street sequence (camera + LiDAR) in the rig format"),
    "train": ("robustcalib.cli.train", "train PoseNet, IntensityNet and DepthNet from a YAML config (torchrun for DDP)"),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="robustcalib", description="Targetless single-shot LiDAR-camera calibration.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == command:
            importlib.import_module(module).add_arguments(p)
    return parser


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    command = command if command in COMMANDS else None
    parser = build_parser(command)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 1
    try:
        return int(importlib.import_module(COMMANDS[args.command][0]).run(args) or 0)
    except RobustCalibError as exc:
        print(f"robustcalib: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
