"""Camera models (pinhole, OpenCV fisheye, Mei unified): parity with OpenCV, every projection path, rig.yaml keys."""

import numpy as np
import pytest
import torch

from robustcalib.data.frame import Camera
from robustcalib.errors import RobustCalibError
from robustcalib.geometry.projection import build_pseudo_image, lidar_channels, project_lidar, zbuffer_splat

cv2 = pytest.importorskip("cv2")

K = np.array([[420.0, 1.5, 630.2], [0.0, 415.0, 380.7], [0.0, 0.0, 1.0]])


def _points(n=400, seed=0, max_angle=1.3):
    """Camera-frame points in front, up to ``max_angle`` rad off the optical axis, 1-40 m away."""
    rng = np.random.default_rng(seed)
    th = rng.uniform(0, max_angle, n)
    ph = rng.uniform(-np.pi, np.pi, n)
    r = rng.uniform(1, 40, n)
    return np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], 1) * r[:, None]


def test_fisheye_matches_cv2_fisheye():
    D = np.array([-0.013, 0.021, -0.009, 0.0015])
    cam = Camera("f", 1280, 760, K, np.eye(4), D, model="fisheye")
    pts = _points()
    uv, ok = cam.project(pts)
    ref, _ = cv2.fisheye.projectPoints(pts[:, None], np.zeros(3), np.zeros(3), K, D, alpha=K[0, 1] / K[0, 0])
    assert ok.all()
    assert np.abs(uv - ref[:, 0]).max() < 0.01


def test_mei_matches_cv2_omnidir():
    if not hasattr(cv2, "omnidir"):
        pytest.skip("cv2.omnidir needs opencv-contrib-python-headless (the test extra)")
    xi, D = 1.12, np.array([-0.21, 0.043, 0.0011, -0.0007])
    cam = Camera("m", 1280, 760, K, np.eye(4), D, model="mei", xi=xi)
    pts = _points(max_angle=1.45)
    uv, ok = cam.project(pts)
    ref, _ = cv2.omnidir.projectPoints(pts[:, None], np.zeros(3), np.zeros(3), K, xi, D[None])
    assert ok.all()
    assert np.abs(uv - ref[:, 0]).max() < 0.01


def test_mei_without_distortion_closed_form():
    """Mei with xi = 0 is the undistorted pinhole; xi = 1 is the stereographic map ``2 f tan(theta / 2)``."""
    pts = _points(max_angle=1.2)
    pin = Camera("p", 1280, 760, K, np.eye(4)).project(pts)[0]
    assert np.abs(Camera("m", 1280, 760, K, np.eye(4), model="mei", xi=0.0).project(pts)[0] - pin).max() < 1e-9
    Ks = np.array([[400.0, 0, 640], [0, 400.0, 380], [0, 0, 1]])
    uv, _ = Camera("m", 1280, 760, Ks, np.eye(4), model="mei", xi=1.0).project(pts)
    th = np.arctan2(np.linalg.norm(pts[:, :2], axis=1), pts[:, 2])
    r = np.linalg.norm(uv - [640, 380], axis=1)
    assert np.abs(r - 400 * np.tan(th / 2)).max() < 1e-6


def test_pinhole_unchanged_and_invalid_points():
    D = np.array([-0.12, 0.16, 0.0007, 0.0014, 0.01])
    K0 = K * [[1, 0, 1], [1, 1, 1], [1, 1, 1]]  # cv2.projectPoints has no skew
    cam = Camera("p", 1280, 760, K0, np.eye(4), D)
    pts = _points(max_angle=0.7)
    uv, ok = cam.project(pts)
    ref, _ = cv2.projectPoints(pts[:, None], np.zeros(3), np.zeros(3), K0, D)
    assert ok.all() and np.abs(uv - ref[:, 0]).max() < 1e-6
    fish = Camera("f", 1280, 760, K, np.eye(4), [0.0, 0.0, 0.0, 0.0], model="fisheye")
    assert fish.project(np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]))[1].tolist() == [False, False]


@pytest.mark.parametrize("model", ["fisheye", "mei"])
def test_pseudo_image_uses_the_model(model):
    """The fast pseudo-image (B = 1 and mixed batches) equals project_lidar + z-buffer with the same model, and
    differs from the pinhole one."""
    cam = (Camera("f", 160, 96, [[60.0, 0, 79.5], [0, 60.0, 47.5], [0, 0, 1]], np.eye(4), [0.02, -0.01, 0, 0],
                  model="fisheye") if model == "fisheye" else
           Camera("m", 160, 96, [[90.0, 0, 79.5], [0, 90.0, 47.5], [0, 0, 1]], np.eye(4), [-0.1, 0.02, 0, 0],
                  model="mei", xi=0.9))
    pts = torch.from_numpy(np.c_[_points(3000, seed=1), np.random.default_rng(2).random(3000)]).float()[None]
    T, Kt = torch.eye(4)[None], torch.from_numpy(cam.K).float()[None]
    args = cam.projection_args(torch.float32)
    got = lidar_channels(pts, T, Kt, image_size=(96, 160), **args)
    proj = project_lidar(pts, T, Kt, image_size=(96, 160), **args)
    ref, _ = zbuffer_splat(proj["uv"], proj["depth"], torch.cat([proj["points_cam"], pts[..., 3:]], -1),
                           proj["valid"], (96, 160))
    assert torch.equal(got, ref)
    assert not torch.equal(got, lidar_channels(pts, T, Kt, image_size=(96, 160)))
    # a batch mixing a pinhole and this camera: model codes per item, parameters padded to 5
    params = torch.zeros(2, 5)
    params[1, :len(cam.params)] = torch.from_numpy(cam.params).float()
    codes = torch.tensor([0, cam.model_code])
    rgb = torch.zeros(2, 3, 96, 160)
    pi = build_pseudo_image(rgb, pts.expand(2, -1, -1), T.expand(2, -1, -1), Kt.expand(2, -1, -1), params,
                            model=codes)
    assert torch.equal(pi[1, 3:], got[0])
    assert torch.equal(pi[0, 3:], lidar_channels(pts, T, Kt, image_size=(96, 160))[0])


def test_bad_camera_parameters():
    with pytest.raises(RobustCalibError, match="unknown camera model 'omni'"):
        Camera("x", 10, 10, np.eye(3) * [1, 1, 1], np.eye(4), model="omni")
    with pytest.raises(RobustCalibError, match="fisheye"):
        Camera("x", 10, 10, np.eye(3), np.eye(4), [0.1, 0.0, 0.0, 0.0, 0.0], model="fisheye")
    with pytest.raises(RobustCalibError, match="xi"):
        Camera("x", 10, 10, np.eye(3), np.eye(4), xi=0.5)


@pytest.mark.parametrize("model", ["fisheye", "mei"])
def test_joint_cost_kernel_uses_the_model(model):
    """The fused joint-cost kernel's lens (its numba twin) equals the classical per-frame cost, which projects
    through robustcalib.geometry: same points, same histogram, same edge term, for several poses."""
    import dataclasses
    import sys
    from pathlib import Path

    from robustcalib.geometry.perturbation import apply_perturbation
    from robustcalib.methods.classical import NIDCost
    from robustcalib.methods.joint_cost import JointCost, prepare_frame

    sys.path.insert(0, str(Path(__file__).parent))
    from toy_frames import T_GT, toy_frame

    f = toy_frame(0, width=160, height=112, n_points=4000)
    c = f.camera("cam")
    lens = (dict(distortion=[0.03, -0.01, 0.004, -0.001], model="fisheye") if model == "fisheye" else
            dict(distortion=[-0.08, 0.02, 0.001, -0.002], model="mei", xi=0.7))
    K = c.K.copy()
    K[:2, :2] *= 0.8 if model == "fisheye" else 1.5
    f = dataclasses.replace(f, cameras={"cam": dataclasses.replace(c, K=K, **lens)})
    pert = [0.03, -0.02, 0.025, np.radians(0.35), -np.radians(0.3), np.radians(0.4)]
    poses = np.stack([apply_perturbation(T_GT, np.array(pert) * s) for s in (0.0, 1.0, -0.6)])
    ref = NIDCost([f], "cam", T_GT, max_points=None, edge_weight=0.005)
    cost = JointCost([prepare_frame(f, "cam", T_GT, max_points=None, margin=0.2)], edge_weight=0.005)
    for sigma in (2.0, 1.0):
        np.testing.assert_allclose(cost.per_frame(poses, sigma)[:, 0], [ref(T, sigma) for T in poses], atol=1e-6)
    pin = JointCost([prepare_frame(dataclasses.replace(f, cameras={"cam": c}), "cam", T_GT, max_points=None,
                                   margin=0.2)], edge_weight=0.005)
    assert np.abs(pin.per_frame(poses, 1.0) - cost.per_frame(poses, 1.0)).max() > 1e-3


def test_rig_yaml_models_round_trip_and_unknown_keys(tmp_path):
    """model / xi survive write_rig -> read_rig; an unknown camera key, a mei camera without xi and a pinhole with
    one are one-line errors naming the key (issue: a `model: mei` with `xi` was silently read as a pinhole)."""
    import yaml

    from robustcalib.data.rig import read_rig, write_rig

    cams = {"f": Camera("f", 64, 40, [[30.0, 0, 31.5], [0, 30.0, 19.5], [0, 0, 1]], np.eye(4), [0.01, 0, 0, 0],
                        model="fisheye"),
            "m": Camera("m", 64, 40, [[50.0, 0, 31.5], [0, 50.0, 19.5], [0, 0, 1]], np.eye(4), [-0.1, 0.02, 0, 0],
                        model="mei", xi=1.1),
            "p": Camera("p", 64, 40, [[50.0, 0, 31.5], [0, 50.0, 19.5], [0, 0, 1]], np.eye(4))}
    (tmp_path / "a.npy").write_bytes(b"")
    path = write_rig(tmp_path, cams, [{"lidar": "a.npy", "images": {}}])
    got = read_rig(path, check_files=False).cameras
    for n, c in cams.items():
        assert (got[n].model, got[n].xi, got[n].distortion.tolist()) == (c.model, c.xi, c.distortion.tolist())
    doc = yaml.safe_load(path.read_text())
    for name, change, match in (("m", {"modle": "mei"}, r"cameras\.m\.modle: unknown key"),
                                ("m", {"xi": None}, r"cameras\.m\.xi: a mei camera needs xi"),
                                ("p", {"xi": 0.5}, r"cameras\.p\.xi: a mei camera needs xi \(and only"),
                                ("p", {"model": "omni"}, r"cameras\.p\.model: must be pinhole, fisheye or mei"),
                                ("f", {"distortion": [0.1, 0.0, 0.0, 0.0, 0.0]}, r"cameras\.f\.distortion: must be "
                                                                                r"OpenCV fisheye")):
        spec = {k: v for k, v in {**doc["cameras"][name], **change}.items() if v is not None}
        path.write_text(yaml.safe_dump({**doc, "cameras": {**doc["cameras"], name: spec}}))
        with pytest.raises(RobustCalibError, match=match) as exc:
            read_rig(path, check_files=False)
        assert "\n" not in str(exc.value) and "rig.yaml" in str(exc.value)


def test_cli_refuses_an_unknown_camera_key(tmp_path, capsys):
    import yaml

    from robustcalib.cli import main
    from robustcalib.data.rig import write_rig

    cam = Camera("c", 64, 40, [[50.0, 0, 31.5], [0, 50.0, 19.5], [0, 0, 1]], np.eye(4))
    path = write_rig(tmp_path, {"c": cam}, [{"lidar": "a.npy", "images": {}}])
    doc = yaml.safe_load(path.read_text())
    doc["cameras"]["c"]["mirror_xi"] = 1.0
    path.write_text(yaml.safe_dump(doc))
    assert main(["calibrate", str(path), "--out", str(tmp_path / "r.yaml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cameras.c.mirror_xi: unknown key" in err[0]
