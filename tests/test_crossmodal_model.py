"""The published cross-modal checkpoint ``robustcalib/weights/crossmodal.pt`` (issue 10): it loads without
unpickling code, and on held-out randomized-rig simulator frames (seed 31337, never trained on) its
correction needs the right image -- with the true image the rotation error falls well below its start, with
a grey image it grows (rotation only: translation is not learned well enough for a test on 12 draws). The
shipped ``default.pt`` fails this test (its answer is the same for any image).

Rendering the 6 frames takes ~10 s on a 2-core CPU."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from robustcalib.engine.checkpoint import load_checkpoint
from robustcalib.evaluation.probe import image_reliance
from robustcalib.geometry.perturbation import sample_perturbations
from robustcalib.sim.source import SimulatedSource

CKPT = Path(__file__).resolve().parents[1] / "robustcalib" / "weights" / "crossmodal.pt"

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_crossmodal_checkpoint_loads_with_weights_only():
    raw = torch.load(CKPT, map_location="cpu", weights_only=True)
    assert "posenet" in raw["model"] and "optimizer" not in raw
    cfg = load_checkpoint(CKPT)["config"]
    parts = cfg["data"]["train"].get("parts", [cfg["data"]["train"]])  # stage 3 trains on a mix
    assert cfg["model"]["posenet"]["fusion"] == "correlation" and any(p.get("rig") == "random" for p in parts)


def test_crossmodal_correction_needs_the_true_image():
    source = SimulatedSource(seed=31337, n_frames=6, rig="random", render_scale=0.3, frames_per_scene=1)
    # the evaluation range (+-10 cm / +-1 deg), 2 draws per frame, fixed
    pert = sample_perturbations(12, 0.10, 1.0, np.random.default_rng(7))
    pairs = [(i, "cam") for _ in range(2) for i in range(len(source))]
    res = image_reliance(CKPT, source, pert, pairs=pairs)
    start, true, grey = res["start"], res["corrected"]["true"], res["corrected"]["grey"]
    # the rotation mean and ry, its strongest axis (RESULTS section 7); default.pt fails both lines (0.659 deg
    # from a 0.473 deg start with the true image, 0.661 with grey)
    for axis in ("r", "ry"):
        assert true[axis] < 0.8 * start[axis], (axis, true[axis], start[axis])
        assert grey[axis] > true[axis] + 0.2 * start[axis], (axis, grey[axis], true[axis])
    # tracking: the rotation estimate follows the decalibration with the true image and not with grey
    # (crossmodal.pt: mean slope 0.59 vs 0.03 here; default.pt 0.20 vs 0.21 -- its rz follows the ground plane
    # with any image, so it fails the second line)
    slope = {c: np.mean([res["tracking"][c]["slope"][a] for a in ("rx", "ry", "rz")]) for c in ("true", "grey")}
    assert slope["true"] > 0.4, slope
    assert slope["true"] - slope["grey"] > 0.3, slope
