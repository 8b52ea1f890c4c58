"""Inference primitives of PoseNet: the ONE composition of its answer, the pseudo-image of a batch, and
``predict_batch``. Evaluation, calibration, the methods and the trainer import them from here (downwards).

Convention (docs/conventions.md): the network predicts a correction ``T_delta`` in the camera frame and the
estimate is ``T_pred = T_delta @ T_init`` (left-multiplied, as the decalibration ``T_init = dT @ T_gt``).
"""

from __future__ import annotations

import torch

from robustcalib.geometry.projection import build_pseudo_image


def compose_correction(T_delta: torch.Tensor, T_init: torch.Tensor) -> torch.Tensor:
    """``T_pred = T_delta @ T_init`` (``(B, 4, 4)``), in ``T_delta``'s dtype: the one place it is written.

    >>> from robustcalib.geometry.transforms import pose_to_matrix
    >>> D = pose_to_matrix(torch.tensor([[0.1, 0, 0, 0, 0, 1.5708]]))
    >>> T = pose_to_matrix(torch.tensor([[0, 0.2, 0, 0, 0, 0.0]]))
    >>> [round(float(v), 3) + 0.0 for v in compose_correction(D, T)[0, :2, 3]]   # T's y offset, rotated by D, + D's
    [-0.1, 0.0]
    """
    return T_delta @ T_init.to(T_delta.dtype)


def batch_pseudo_image(batch: dict, T: torch.Tensor, max_depth: float = 80.0) -> torch.Tensor:
    """The 7-channel network input of a :func:`~robustcalib.data.samples.collate_samples` batch projected
    with ``T (B, 4, 4)``, with the batch's padding mask and the depth range: one call for every user."""
    return build_pseudo_image(batch["rgb"], batch["points"], T.to(batch["points"].dtype), batch["K"],
                              batch["distortion"], batch.get("point_mask"), max_depth=max_depth,
                              model=batch.get("model"))


@torch.no_grad()
def predict_batch(posenet, batch: dict, device: str = "cpu", iterations: int = 1, max_depth: float = 80.0):
    """PoseNet on a collated batch -> ``T_pred (B, 4, 4)`` float64 numpy.

    ``iterations > 1`` applies the network again with the pseudo-image rebuilt from the current estimate
    (LCCNet-style iterative refinement); the paper's method is ``iterations = 1`` (single shot). The
    composition is done in float64 (an untrained net then returns ``T_init`` exactly).
    """
    batch = {k: (v.to(device) if torch.is_tensor(v) else v) for k, v in batch.items()}
    T = batch["T_init"].double()
    for _ in range(iterations):
        pseudo = batch_pseudo_image(batch, T, max_depth)
        T = compose_correction(posenet(pseudo, T.float())["T_delta"].double(), T)
    return T.cpu().numpy()
