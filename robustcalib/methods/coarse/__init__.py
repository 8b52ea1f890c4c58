"""Coarse stages for calibrating from a rough guess (:mod:`robustcalib.methods.coarse.base` says what they return).

A stage is a module with ``run(frames, camera, T_init, ctx) -> CoarseEstimate``, named in :data:`STAGES`; a stage
whose ``run`` also takes a ``sigma`` keyword gets what the earlier stages of the chain determined, per axis
(:func:`robustcalib.evaluation.coarse.run_stages`). A stage whose module is not installed is left out of ``auto`` and
is a one-line error when asked for by name.
:mod:`robustcalib.evaluation.coarse` chains them and judges their answer on held-back frames.
"""

from __future__ import annotations

import importlib
import importlib.util

from robustcalib.errors import fail
from robustcalib.methods.coarse.base import AXES, CoarseEstimate

#: Stage name -> module exposing ``run`` (or the ``run`` callable itself).
STAGES = {
    "motion": "robustcalib.methods.coarse.motion",          # camera VO vs LiDAR odometry, hand-eye (needs turns)
    "appearance": "robustcalib.methods.coarse.appearance",  # LiDAR depth edges vs image edges, distance transforms
    "walk": "robustcalib.methods.coarse.walk",              # the joint refinement's fit, recentred while bounded
}
#: What ``--coarse auto`` runs, in this order (each from the previous one's answer), of the installed ones: motion
#: needs no guess at all. The appearance stage is not in it: on the real drives it moved the answer further from the
#: truth than the start (kitti_raw from +-30 cm / +-3 deg; radiate_fog from the truth, 1.5 m / 15 deg away, the
#: verdict keeping the start each time) at ~10x the time; it helps on the simulator only
#: (benchmarks/results/coarse_appendix.md). Ask for it by name: ``--coarse appearance`` or ``motion,appearance``.
#: Nor is the walk: on kitti_raw from +-30 cm / +-3 deg its candidates land far closer, but the verdict applied fewer
#: of them than with the motion stage alone (docs/RESULTS.md's headline): ``--coarse motion,walk``.
AUTO = ("motion",)


def installed(name: str) -> bool:
    """Whether stage ``name``'s module can be imported."""
    if callable(STAGES.get(name)):
        return True
    try:
        return importlib.util.find_spec(STAGES[name]) is not None
    except ModuleNotFoundError:
        return False


def get_stage(name: str):
    """Stage ``name``'s ``run``; one-line errors for an unknown or uninstalled stage."""
    if name not in STAGES:
        raise fail("--coarse", f"unknown coarse stage '{name}' (choose from auto, none, {', '.join(STAGES)})")
    if not installed(name):
        raise fail("--coarse", f"coarse stage '{name}' is not installed (module {STAGES[name]})")
    entry = STAGES[name]
    return entry if callable(entry) else importlib.import_module(entry).run


def parse_stages(spec) -> tuple:
    """``"auto"`` -> the installed stages of :data:`AUTO`; ``"none"`` / ``None`` / ``""`` -> ``()``; else a comma
    list of stage names, each checked (one-line error naming the bad one).

    >>> parse_stages("none"), parse_stages("appearance")
    ((), ('appearance',))
    """
    if spec is None or spec in ("", "none"):
        return ()
    if isinstance(spec, (list, tuple)):
        names = [str(s) for s in spec]
    elif spec == "auto":
        return tuple(n for n in AUTO if installed(n))
    else:
        names = [s.strip() for s in str(spec).split(",") if s.strip()]
    for n in names:
        get_stage(n)
    if len(set(names)) != len(names):
        raise fail("--coarse", f"a stage is named twice in '{spec}'")
    return tuple(names)


__all__ = ["AUTO", "AXES", "STAGES", "CoarseEstimate", "get_stage", "installed", "parse_stages"]
