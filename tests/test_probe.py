"""The cross-modal probe (robustcalib.evaluation.probe): a model that ignores the image gets reliance 0, one whose
correction needs the right image gets reliance near 1, a model without gain gets NaN ("no gain")."""

import numpy as np
import pytest
import torch
from scipy import ndimage

from robustcalib.data.frame import Camera, Frame
from robustcalib.errors import RobustCalibError
from robustcalib.evaluation.probe import AXES, GROUPS, WRONG_CONDITIONS, format_reliance, image_reliance
from robustcalib.geometry.perturbation import sample_perturbations
from robustcalib.geometry.transforms import invert, invert_np, matrix_to_pose, pose_to_matrix

H, W = 48, 64
K = np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]])
# LiDAR x forward, y left, z up -> camera x right, y down, z forward; the camera 10 cm above the LiDAR
T_GT = np.array([[0, -1, 0, 0.0], [0, 0, -1, -0.1], [1, 0, 0, 0.0], [0, 0, 0, 1]], dtype=np.float64)


class ToySource:
    """Frames of a textured wall 8-12 m ahead: smooth random image, each point's intensity = the image at its
    true projection, so image and LiDAR agree only under the true extrinsic and only for the frame's own image."""

    camera_names = ["cam"]

    def __init__(self, n=4, seed=0):
        self.n, self.seed = n, seed

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        rng = np.random.default_rng([self.seed, i])
        gray = ndimage.gaussian_filter(rng.normal(size=(H, W)), 4.0)
        gray = (gray - gray.min()) / (gray.max() - gray.min())
        u, v = np.meshgrid(np.linspace(-8, W + 8, 120), np.linspace(-6, H + 6, 90))
        z = rng.uniform(8, 12, size=u.shape)
        cam_pts = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], -1).reshape(-1, 3)
        inten = ndimage.map_coordinates(gray, [v.ravel(), u.ravel()], order=1, mode="nearest")
        lidar = (invert_np(T_GT) @ np.c_[cam_pts, np.ones(len(cam_pts))].T).T[:, :3]
        img = np.repeat((gray * 255).astype(np.uint8)[..., None], 3, axis=2)
        return Frame(np.c_[lidar, inten].astype(np.float32), {"cam": img},
                     {"cam": Camera("cam", W, H, K, T_GT)}, name=f"toy/{i}")


class Oracle(torch.nn.Module):
    """PoseNet interface. The perfect correction T_gt @ inv(T_init) (a remembered rig: no image needed), scaled by
    ``weight(pseudo)``: 1 for the image-blind model, the image / LiDAR-intensity correlation for the cross-modal one."""

    def __init__(self, mode):
        super().__init__()
        self.mode = mode

    def weight(self, pseudo):
        if self.mode == "blind":
            return torch.ones(len(pseudo))
        if self.mode == "half":  # half of the correction: a second application halves what is left
            return torch.full((len(pseudo),), 0.5)
        if self.mode == "none":
            return torch.zeros(len(pseudo))
        gray, inten, occupied = pseudo[:, :3].mean(1), pseudo[:, 6], pseudo[:, 5] > 0
        out = []
        for g, i, m in zip(gray, inten, occupied):
            g, i = g[m], i[m]
            c = ((g - g.mean()) * (i - i.mean())).mean() / (g.std() * i.std() + 1e-6)
            out.append(c.clamp(min=0.0))
        return torch.stack(out)

    def forward(self, pseudo, T_init):
        T_gt = torch.as_tensor(T_GT, dtype=torch.float32).expand(len(pseudo), 4, 4)
        pose = matrix_to_pose(T_gt @ invert(T_init)) * self.weight(pseudo)[:, None]
        return {"T_delta": pose_to_matrix(pose)}


def _run(mode, n=4, draws=3, **kw):
    src = ToySource(n)
    pairs = [(i, "cam") for _ in range(draws) for i in range(n)]
    return image_reliance(Oracle(mode), src, sample_perturbations(len(pairs), 0.1, 1.0, rng=1), pairs=pairs,
                          image_size=(H, W), **kw)


def test_image_blind_model_has_zero_reliance():
    res = _run("blind")
    assert res["n"] == 12 and res["no_gain"] == []
    for c in ("true",) + WRONG_CONDITIONS:  # the blind oracle corrects everything whatever the image
        assert res["corrected"][c]["t"] < 0.05 * res["start"]["t"]
    for w in WRONG_CONDITIONS + ("mean",):
        for a in AXES + GROUPS:
            assert abs(res["reliance"][w][a]) < 0.05, (w, a, res["reliance"][w][a])


def test_cross_modal_model_has_high_reliance():
    res = _run("cross")
    assert res["no_gain"] == []
    for w in WRONG_CONDITIONS:
        for a in AXES + GROUPS:
            assert res["reliance"][w][a] > 0.6, (w, a, res["reliance"][w][a])
            assert np.isfinite(res["reliance_se"][w][a])
    assert res["corrected"]["true"]["r"] < 0.3 * res["start"]["r"]   # the right image does give the gain
    assert "reliance vs mean" in format_reliance(res, "toy")


def test_no_gain_is_nan_not_a_number():
    res = _run("none")
    assert sorted(res["no_gain"]) == sorted(AXES + GROUPS)
    assert all(np.isnan(res["reliance"]["mean"][a]) for a in AXES + GROUPS)
    assert "no gain" in format_reliance(res)


def test_iterations_apply_the_model_again_at_its_own_estimate():
    one, two = _run("half"), _run("half", iterations=2)
    for a in AXES:  # residual 1/2 of the start after one application, 1/4 after two (translation and rotation
        start = one["start"][a]  # compose, so 'half' is exact only to first order: 10 % slack)
        assert abs(one["corrected"]["true"][a] / start - 0.5) < 0.05, a
        assert abs(two["corrected"]["true"][a] / start - 0.25) < 0.05, a
    with pytest.raises(RobustCalibError, match="iterations must be >= 1"):
        _run("half", iterations=0)


def test_bad_inputs():
    with pytest.raises(RobustCalibError, match="perturbations"):
        image_reliance(Oracle("blind"), ToySource(2), np.zeros((1, 6)), image_size=(H, W),
                       pairs=[(0, "cam"), (1, "cam")])
    with pytest.raises(RobustCalibError, match="other_source"):  # a 1-frame set needs a donor of wrong images
        image_reliance(Oracle("blind"), ToySource(1), np.zeros((1, 6)), image_size=(H, W))
    with pytest.raises(RobustCalibError, match="image_size"):
        image_reliance(Oracle("blind"), ToySource(2), np.zeros((2, 6)))
    res = image_reliance(Oracle("cross"), ToySource(1), sample_perturbations(1, 0.1, 1.0, rng=0),
                         other_source=ToySource(3, seed=7), image_size=(H, W))
    assert res["n"] == 1


#: sha256 of the robustcalib/weights/default.pt that issue 10 measured (trained on one fixed simulated rig).
ISSUE10_MODEL = "490ce59a2e1dd780398b9962aa31fea370457f6d03ef60f1895641c8e5f27b0c"


def test_probe_flags_the_one_rig_model():
    """The former default ``robustcalib/weights/default.pt`` (the probe's negative control) on a few held-out
    simulated frames: every axis and condition is reported; for the issue-10 model (identified by its hash) the
    documented finding holds: its rotation gain survives wrong images (reliance near 0; measured 0.03 and 0.08 on
    two such small sets, 0.01 on 36 draws)."""
    import hashlib

    from robustcalib.evaluation.calibrate import DEFAULT_CHECKPOINT
    from robustcalib.sim.source import SimulatedSource

    one_rig = DEFAULT_CHECKPOINT.parent / "default.pt"
    if not one_rig.is_file():
        pytest.skip(f"{one_rig} is not in this tree")
    assert one_rig != DEFAULT_CHECKPOINT  # a model that does not look at the camera is not the default
    src = SimulatedSource(seed=31338, n_frames=3, render_scale=0.2, frames_per_scene=1, shadows=False)
    pairs = [(i, "cam_front") for _ in range(3) for i in range(3)]
    res = image_reliance(one_rig, src, sample_perturbations(9, 0.1, 1.0, rng=1), pairs=pairs)
    assert res["n"] == 9 and set(res["corrected"]) == {"true", "rot180", "other", "grey"}
    assert set(res["reliance"]) == set(WRONG_CONDITIONS) | {"mean"}
    assert set(res["start"]) == set(AXES + GROUPS)
    if hashlib.sha256(one_rig.read_bytes()).hexdigest() == ISSUE10_MODEL:
        assert "r" not in res["no_gain"] and "rx" not in res["no_gain"]  # it does correct rotation ...
        assert abs(res["reliance"]["mean"]["r"]) < 0.4 and abs(res["reliance"]["mean"]["rx"]) < 0.4  # ... blind


def test_tracking_separates_a_calibrator_from_a_constant_answer():
    """tracking(): slope 1 / offset 0 for an estimate equal to the truth, slope 0 and the constant as offset for
    an answer that ignores the decalibration (what a remembered rig gives)."""
    from robustcalib.evaluation.probe import CONDITIONS, tracking

    truth = np.random.default_rng(0).uniform(-10, 10, (30, 6))
    est = {"truth": truth, "true": truth.copy(), "grey": np.tile([3.0, -2, 0, 0, 0.5, 0], (30, 1))}
    est.update({c: truth * 0.5 for c in CONDITIONS if c not in est})
    fit = tracking(est)
    assert np.allclose(list(fit["true"]["slope"].values()), 1) and np.allclose(list(fit["true"]["offset"].values()), 0)
    assert np.allclose(list(fit["grey"]["slope"].values()), 0, atol=1e-9)
    assert np.allclose(list(fit["grey"]["offset"].values()), [3.0, -2, 0, 0, 0.5, 0])
    assert np.allclose(fit["rot180"]["slope"]["ty"], 0.5)


def test_decalibration_estimate_inverts_apply_perturbation():
    from robustcalib.evaluation.probe import _decalibration
    from robustcalib.geometry.perturbation import apply_perturbation
    from robustcalib.geometry.transforms import pose_to_matrix_np

    T_gt = pose_to_matrix_np([0.3, -0.1, 0.2, 0.1, -0.2, 0.05])
    p = np.array([0.05, -0.08, 0.02, np.radians(0.7), np.radians(-0.4), np.radians(0.9)])
    got = _decalibration(apply_perturbation(T_gt, p), T_gt)
    assert np.allclose(got, np.r_[p[:3] * 100, np.degrees(p[3:])], atol=1e-9)
    assert np.allclose(_decalibration(T_gt, T_gt), 0, atol=1e-12)
