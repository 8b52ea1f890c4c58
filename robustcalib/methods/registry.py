"""The calibration pipelines ``robustcalib calibrate --method`` offers, as plug-ins.

Each pipeline is a per-frame estimator (aggregated over frames by the SE(3) median), a joint multi-frame
refinement (:mod:`robustcalib.methods.joint`), or both in sequence:

=================  ===================================================  =======================================
name               what                                                  needs
=================  ===================================================  =======================================
``learned``        PoseNet single shot per frame                        a checkpoint
``learned+refine`` PoseNet, then test-time consistency refinement       a training checkpoint (dense nets)
``classical``      NID (+ edge) maximisation per frame                  nothing
``joint``          joint refinement from ``T_init``, with the verdict   nothing
``learned+joint``  PoseNet single shot, then joint refinement started   a checkpoint
                   from both ``T_init`` and the single-shot answer
=================  ===================================================  =======================================

:func:`default_method` picks the measured best for the input (docs/methods.md): one frame -> ``learned``,
a sequence -> ``learned+joint``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from robustcalib.errors import fail
from robustcalib.methods import classical, learned, refine


@dataclass(frozen=True)
class Pipeline:
    name: str
    estimate_frame: Callable | None   # per-frame estimator, or None
    joint: bool                       # run the joint refinement over all frames afterwards
    needs_model: bool
    check: Callable | None = None     # check(ctx): raise before any frame when the context cannot serve it


PIPELINES = {p.name: p for p in (
    Pipeline("learned", learned.estimate_frame, False, True),
    Pipeline("learned+refine", refine.estimate_frame, False, True, refine.check_context),
    Pipeline("classical", classical.estimate_frame, False, False),
    Pipeline("joint", None, True, False),
    Pipeline("learned+joint", learned.estimate_frame, True, True),
)}
METHODS = tuple(PIPELINES)


def get_pipeline(method: str) -> Pipeline:
    """The pipeline called ``method``; a one-line error naming the known ones."""
    if method not in PIPELINES:
        raise fail("--method", f"unknown method '{method}' (choose from {', '.join(METHODS)})")
    return PIPELINES[method]


def default_method(n_frames: int) -> str:
    """What ``calibrate`` runs without ``--method``: single shot for one frame, + joint refinement for a sequence."""
    return "learned" if n_frames <= 1 else "learned+joint"
