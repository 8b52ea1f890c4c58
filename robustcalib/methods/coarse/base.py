"""What a coarse stage returns: :class:`CoarseEstimate`.

A **coarse stage** brings a rough ``T_init`` (a CAD drawing, a tape measure, a remounted sensor: tens of
centimetres and several degrees off) into the basin of the joint refinement (:mod:`robustcalib.methods.joint`,
bounded to :data:`~robustcalib.methods.joint.MAX_CORRECTION`). It is a plug-in that ``calibrate`` runs before the
joint refinement, with the signature::

    run(frames: Sequence[Frame], camera: str, T_init: (4, 4) ndarray, ctx: MethodContext) -> CoarseEstimate

raising :class:`~robustcalib.errors.RobustCalibError` (one line) when the drive cannot serve it. Conventions as
everywhere (docs/conventions.md): ``T_cam_lidar`` maps LiDAR to camera; a correction acts on the left,
``T = pose_to_matrix(x) @ T_init``, ``x = (tx, ty, tz, rx, ry, rz)`` in the camera frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from robustcalib.errors import RobustCalibError, fail

#: Axis names of a correction 6-vector, in order.
AXES = ("tx", "ty", "tz", "rx", "ry", "rz")
#: Smallest search half-width (m, deg) about an axis an earlier stage of the chain determined: the joint refinement's
#: reach (evaluation.coarse.REACH), so that a stage can still fix what the joint refinement could.
KNOWN_TRANSLATION_M, KNOWN_ROTATION_DEG = 0.10, 1.0


def known_axes(sigma) -> np.ndarray:
    """``(6,)`` bool: the axes an earlier stage determined, i.e. with a finite 1-sigma (cm / deg; ``None``: none).

    >>> known_axes([1.0, np.inf, np.inf, 0.1, 0.1, 0.1]).tolist(), bool(known_axes(None).any())
    ([True, False, False, True, True, True], False)
    """
    return np.zeros(6, bool) if sigma is None else np.isfinite(np.asarray(sigma, np.float64).reshape(6))


@dataclass
class CoarseEstimate:
    """One coarse stage's answer for one camera.

    Attributes:
        T: (4, 4) the estimated ``T_cam_lidar``.
        stage: which stage produced it (``"motion"``, ``"appearance"``, ``"learned"``).
        sigma: (6,) 1-sigma of each axis of the correction ``T @ inv(T_init)`` in (cm, cm, cm, deg, deg, deg), or
            ``None`` when the stage has no uncertainty of its own.
        observable: (6,) bool, the axes the stage determined; an axis it could not see is kept at ``T_init``'s.
        details: stage-specific evidence for result.yaml (plain floats, ints, strings, lists: YAML-safe).
    """

    T: np.ndarray
    stage: str
    sigma: np.ndarray | None = None
    observable: np.ndarray = field(default_factory=lambda: np.ones(6, bool))
    details: dict = field(default_factory=dict)

    def __post_init__(self):
        self.T = np.asarray(self.T, np.float64)
        if self.T.shape != (4, 4):
            raise ValueError(f"CoarseEstimate.T must be (4, 4), got {self.T.shape}")
        self.observable = np.asarray(self.observable, bool).reshape(6)
        if self.sigma is not None:
            self.sigma = np.asarray(self.sigma, np.float64).reshape(6)

    def to_dict(self) -> dict:
        """A YAML-safe summary: stage, sigma and observability per axis, details (``T`` is written by the caller)."""
        out = {"stage": self.stage, "observable": {a: bool(o) for a, o in zip(AXES, self.observable)}}
        if self.sigma is not None:
            out["sigma"] = {a: float(s) for a, s in zip(AXES, self.sigma)}
        out["details"] = self.details
        return out


def spread(frames, cap: int) -> list:
    """At most ``cap`` of ``frames``, evenly spread over the drive (first and last kept).

    >>> spread(list(range(10)), 4), spread([1, 2], 4)
    ([0, 3, 6, 9], [1, 2])
    """
    frames = list(frames)
    if len(frames) <= cap:
        return frames
    return [frames[i] for i in np.linspace(0, len(frames) - 1, cap).round().astype(int)]


def prepare_usable(prepare, frames, camera: str, T, what: str, seed: int = 0, need: int = 2, **kwargs) -> list:
    """``prepare(frame, camera, T, seed=seed + k, **kwargs)`` for each frame ``k``; a frame it refuses (a one-line
    :class:`~robustcalib.errors.RobustCalibError`: too few points in view, no image edges) is skipped, as in the
    joint refinement. A one-line error naming the camera and ``what`` when fewer than ``need`` frames remain."""
    prepared = []
    for k, fr in enumerate(frames):
        try:
            prepared.append(prepare(fr, camera, T, seed=seed + k, **kwargs))
        except RobustCalibError:
            continue
    if len(prepared) < need:
        raise fail(f"camera {camera}", f"{what}: {len(prepared)} usable frame(s) of {len(frames)}")
    return prepared
