"""Method ``learned``: PoseNet single shot on one frame (the paper's method)."""

from __future__ import annotations

import numpy as np

from robustcalib.data.samples import collate_samples, make_sample
from robustcalib.errors import fail
from robustcalib.models.inference import predict_batch


def frame_sample(frame, camera: str, T_init: np.ndarray, ctx) -> dict:
    """The network input of ``camera`` in ``frame`` with ``T_init`` as the extrinsic (no perturbation)."""
    return make_sample(frame, camera, np.zeros(6), ctx.image_size, ctx.data("max_points"),
                       max_depth=ctx.data("max_depth", 80.0), rng=ctx.seed, T_gt=T_init)


def estimate_frame(frame, camera: str, T_init: np.ndarray, ctx) -> np.ndarray:
    """PoseNet single-shot estimate ``(4, 4)`` for one frame; ``ctx`` a :class:`~robustcalib.methods.base.MethodContext`."""
    if ctx.posenet is None:
        raise fail("calibrate", "method 'learned' needs a PoseNet checkpoint")
    sample = frame_sample(frame, camera, T_init, ctx)
    n = len(sample["points"])
    if n < ctx.min_points:
        raise fail(frame.name, f"camera {camera}: only {n} LiDAR points project into the image "
                               f"(need {ctx.min_points})")
    return predict_batch(ctx.posenet, collate_samples([sample]), ctx.device, max_depth=ctx.data("max_depth", 80.0))[0]
