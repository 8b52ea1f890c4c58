"""Homography rigs (robustcalib.data.augment): after the warp, the LiDAR projected with T_gt' = R4 @ T_gt lands on
the same image content as with T_gt in the original (pinhole and distorted cameras); wrong compositions do not."""

import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy import ndimage

sys.path.insert(0, str(Path(__file__).parent))
from conftest import shared_subdir  # noqa: E402
from robustcalib.data.augment import HomographyRigSource, rotated_frame, undistort_normalized  # noqa: E402
from robustcalib.data.frame import Camera, Frame  # noqa: E402
from robustcalib.data.samples import CalibrationDataset  # noqa: E402
from robustcalib.errors import RobustCalibError  # noqa: E402
from robustcalib.geometry.projection import distort_normalized, project_lidar  # noqa: E402
from robustcalib.geometry.transforms import euler_to_matrix_np, invert_np, pose_to_matrix_np  # noqa: E402

H, W = 90, 120
K = np.array([[80.0, 0, 59.5], [0, 78.0, 44.5], [0, 0, 1]])
T_GT = pose_to_matrix_np([0.05, -0.3, 0.1, 0.02, -0.01, 0.03]) @ np.array(
    [[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1.0]])
DISTORTION = [-0.25, 0.08, 0.001, -0.002, 0.0]
R = euler_to_matrix_np(np.radians([4.0, -5.0, 3.0]))


def toy_frame(distortion=()):
    rng = np.random.default_rng(0)
    img = np.stack([ndimage.gaussian_filter(rng.normal(size=(H, W)), 5.0) for _ in range(3)], -1)
    img = (40 + 215 * (img - img.min()) / (img.max() - img.min())).astype(np.uint8)  # never black: 0 = outside
    z = rng.uniform(4, 30, 6000)
    cam_pts = np.c_[rng.uniform(-0.9, 0.9, 6000) * z, rng.uniform(-0.7, 0.7, 6000) * z, z]
    lidar = (invert_np(T_GT) @ np.c_[cam_pts, np.ones(6000)].T).T[:, :3]
    cam = Camera("cam", W, H, K, T_GT, distortion=list(distortion))
    return Frame(np.c_[lidar, rng.uniform(0, 1, 6000)].astype(np.float32), {"cam": img}, {"cam": cam}, name="toy")


def colours(frame, T):
    """RGB (bilinear) where the LiDAR lands with extrinsic T, and the points 2 px inside the image."""
    cam, img = frame.cameras["cam"], frame.images["cam"]
    dist = torch.as_tensor(cam.distortion)[None] if len(cam.distortion) else None
    p = project_lidar(torch.as_tensor(frame.points[:, :3], dtype=torch.float64)[None], torch.as_tensor(T)[None],
                      torch.as_tensor(cam.K)[None], dist, (H, W))
    uv = p["uv"][0].numpy()
    inside = p["valid"][0].numpy() & (uv[:, 0] > 2) & (uv[:, 0] < W - 3) & (uv[:, 1] > 2) & (uv[:, 1] < H - 3)
    rgb = np.stack([ndimage.map_coordinates(img[..., c].astype(float), [uv[:, 1], uv[:, 0]], order=1) for c in range(3)], -1)
    return rgb, inside


@pytest.mark.parametrize("distortion", [(), DISTORTION])
def test_rotated_frame_keeps_lidar_on_the_same_content(distortion):
    frame = toy_frame(distortion)
    new = rotated_frame(frame, "cam", R)
    R4 = np.eye(4)
    R4[:3, :3] = R
    assert np.allclose(new.cameras["cam"].T_cam_lidar, R4 @ T_GT) and new.images["cam"].shape == (H, W, 3)
    assert (new.images["cam"] == 0).all(axis=2).mean() > 0.02      # the part that left the image is black
    ref, inside0 = colours(frame, T_GT)

    def error(T):
        got, inside1 = colours(new, T)
        black = (got < 20).all(axis=1)
        m = inside0 & inside1 & ~black
        return np.abs(got[m] - ref[m]).mean(), m.sum()

    good, n = error(R4 @ T_GT)
    assert n > 2000 and good < 2.0, good                          # grey levels (of 255): interpolation only
    R4t = R4.copy()
    R4t[:3, :3] = R.T
    for wrong in (R4t @ T_GT, T_GT @ R4, T_GT):                    # R^T, composed on the wrong side, not applied
        bad, _ = error(wrong)
        assert bad > 5 * good and bad > 6.0, (bad, good)
    if distortion:  # warping a distorted camera as a pinhole one (H = K R K^-1 on raw pixels) is wrong too
        import dataclasses

        def as_pinhole(f, dist):
            return dataclasses.replace(f, cameras={"cam": dataclasses.replace(f.cameras["cam"], distortion=dist)})

        naive = as_pinhole(rotated_frame(as_pinhole(frame, np.zeros(0)), "cam", R), np.array(distortion))
        got, inside1 = colours(naive, R4 @ T_GT)
        m = inside0 & inside1 & ~(got < 20).all(axis=1)
        assert np.abs(got[m] - ref[m]).mean() > 5 * good


def test_undistort_inverts_distortion():
    xy = torch.tensor(np.random.default_rng(1).uniform(-0.6, 0.6, (500, 2)))
    xd, _ = distort_normalized(xy[None], torch.tensor(DISTORTION)[None])
    back, ok = undistort_normalized(xd[0], torch.tensor(DISTORTION))
    assert ok.all() and torch.allclose(back, xy, atol=1e-7)
    try:
        import cv2  # the same convention as OpenCV, where installed
    except ImportError:
        return
    cv = cv2.undistortPoints(xd[0].numpy().reshape(-1, 1, 2), np.eye(3), np.array(DISTORTION),
                             criteria=(cv2.TERM_CRITERIA_COUNT, 40, 0)).reshape(-1, 2)
    assert np.allclose(cv, back.numpy(), atol=1e-6)


class Frames:
    camera_names = ["cam"]

    def __len__(self):
        return 3

    def __getitem__(self, i):
        return toy_frame()


def test_homography_source_draws_per_frame_and_epoch():
    src = HomographyRigSource(Frames(), 5.0, seed=3)
    a, b = src.rotation(0, "cam"), src.rotation(1, "cam")
    assert not np.allclose(a, b) and np.allclose(a, src.rotation(0, "cam"))
    ds = CalibrationDataset(src, image_size=(32, 48))
    ds.set_epoch(4)  # the dataset forwards the epoch to the source
    assert src.epoch == 4 and not np.allclose(src.rotation(0, "cam"), a)
    from scipy.spatial.transform import Rotation

    for i in range(3):
        angles = np.degrees(Rotation.from_matrix(src.rotation(i, "cam")).as_euler("XYZ"))
        assert np.all(np.abs(angles) <= 5.0) and np.abs(angles).max() > 0.3
    frame = src[1]
    R1 = frame.cameras["cam"].T_cam_lidar @ invert_np(T_GT)
    assert np.allclose(R1[:3, :3], src.rotation(1, "cam")) and np.allclose(R1[:3, 3], 0, atol=1e-12)


def test_bad_inputs():
    with pytest.raises(RobustCalibError, match="rotation"):
        rotated_frame(toy_frame(), "cam", np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(RobustCalibError, match="unknown camera"):
        rotated_frame(toy_frame(), "nope", np.eye(3))
    with pytest.raises(RobustCalibError, match="homography_deg"):
        HomographyRigSource(Frames(), -1.0)


def test_config_key_wires_the_source(tmp_path):
    from robustcalib.data.build import build_source

    with pytest.raises(RobustCalibError, match="homography_deg"):
        build_source({"source": "simulator", "train": {"n_frames": 2, "homography_deg": "x"}}, "train")
    src = build_source({"source": "simulator", "train": {"n_frames": 2, "render_scale": 0.1,
                                                          "homography_deg": 5}}, "train")
    assert isinstance(src, HomographyRigSource) and np.allclose(src.max_deg, 5)


def test_real_distorted_frame_stays_aligned():
    """A real distorted camera (pcd_rig): the LiDAR's depth edges stay on the warped image's edges with R4 @ T_gt
    (edge-alignment score as high as the original's), not with the wrong compositions."""
    from robustcalib.data.sources import open_source
    from robustcalib.evaluation.alignment import edge_alignment_score

    src = open_source(f"pcd-rig:{shared_subdir('pcd_rig') / 'ours_1'}")
    frame, cam = src[0], src.camera_names[0]
    new = rotated_frame(frame, cam, R)
    R4, R4t = np.eye(4), np.eye(4)
    R4[:3, :3], R4t[:3, :3] = R, R.T
    T = frame.cameras[cam].T_cam_lidar
    score = lambda f, T_: edge_alignment_score(f.images[cam], f.points, f.cameras[cam], T_)  # noqa: E731
    original, good = score(frame, T), score(new, R4 @ T)
    assert good > 0.9 * original
    for wrong in (R4t @ T, T @ R4, T):
        assert score(new, wrong) < 0.8 * good


def test_cached_views_follow_the_epoch():
    """The dataset's per-(frame, camera) view cache (fast path) must not keep the first epoch's rig: a new epoch
    gives new T_gt and a new image, and going back to an epoch gives that epoch's sample again."""
    ds = CalibrationDataset(HomographyRigSource(Frames(), 5.0, seed=3), image_size=(32, 48), max_points=500)
    first = ds[0]
    ds.set_epoch(1)
    second = ds[0]
    assert not torch.allclose(first["T_gt"], second["T_gt"]) and not torch.equal(first["rgb"], second["rgb"])
    ds.set_epoch(0)
    again = ds[0]
    assert torch.equal(first["T_gt"], again["T_gt"]) and torch.equal(first["rgb"], again["rgb"])


def test_repeat_gives_each_copy_its_own_rig():
    from robustcalib.data.build import build_source

    with pytest.raises(RobustCalibError, match="repeat"):
        build_source({"source": "simulator", "train": {"n_frames": 2, "repeat": 0}}, "train")
    src = build_source({"source": "simulator", "train": {"n_frames": 2, "render_scale": 0.1, "repeat": 3,
                                                          "homography_deg": 5}}, "train")
    assert len(src) == 6 and not np.allclose(src.rotation(0, "cam"), src.rotation(2, "cam"))


# ---- mirror rigs -------------------------------------------------------------------------------------------------

def lidar_uv(frame, T=None):
    """Pixel ``(u, v)`` and depth of every LiDAR point of ``frame`` through its camera (or extrinsic ``T``)."""
    cam = frame.cameras["cam"]
    dist = torch.as_tensor(cam.distortion)[None] if len(cam.distortion) else None
    p = project_lidar(torch.as_tensor(frame.points[:, :3], dtype=torch.float64)[None],
                      torch.as_tensor(cam.T_cam_lidar if T is None else T)[None], torch.as_tensor(cam.K)[None], dist,
                      (H, W))
    return p["uv"][0].numpy(), p["depth"][0].numpy() if "depth" in p else None


@pytest.mark.parametrize("distortion", [(), DISTORTION])
def test_mirrored_frame_sees_the_flipped_image(distortion):
    from robustcalib.data.augment import mirrored_frame

    frame = toy_frame(distortion)
    new = mirrored_frame(frame)
    T = new.cameras["cam"].T_cam_lidar
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3)) and np.isclose(np.linalg.det(T[:3, :3]), 1.0)
    assert np.array_equal(new.images["cam"], frame.images["cam"][:, ::-1])
    (uv, _), (uv2, _) = lidar_uv(frame), lidar_uv(new)
    # every point lands at the mirrored pixel, u' = W - 1 - u (distortion included), at the same row
    assert np.abs(uv2[:, 0] - (W - 1 - uv[:, 0])).max() < 1e-6 and np.abs(uv2[:, 1] - uv[:, 1]).max() < 1e-6
    ref, inside = colours(frame, T_GT)
    got, inside2 = colours(new, T)
    both = inside & inside2
    assert both.mean() > 0.5 and np.abs(got[both] - ref[both]).max() < 1.0  # so the colours under it are the same
    # keeping T_gt is wrong: close (LiDAR y is nearly camera -x, so M_c T M_l is nearly T), off by the offsets
    wrong, _ = lidar_uv(new, T_GT)
    assert np.abs(wrong[:, 0] - uv2[:, 0]).mean() > 1.0
    p2 = mirrored_frame(new)  # mirroring twice gives the frame back
    assert np.allclose(p2.points, frame.points) and np.allclose(p2.cameras["cam"].T_cam_lidar, T_GT)
    assert np.allclose(p2.cameras["cam"].K, K) and np.allclose(p2.cameras["cam"].distortion, frame.cameras["cam"].distortion)


def test_mirror_source_draws_per_frame_and_epoch_and_is_wired():
    from robustcalib.data.augment import MirrorRigSource
    from robustcalib.data.build import build_source

    src = MirrorRigSource(Frames(), seed=3)
    draws = [[src.mirrored(i) for i in range(40)] for src.epoch in (0, 1)]
    assert 10 < sum(draws[0]) < 30 and draws[0] != draws[1]  # about half, and anew each epoch
    src.epoch = 0
    assert [src.mirrored(i) for i in range(40)] == draws[0]  # deterministic per (seed, epoch, frame)
    i = draws[0].index(True)
    assert np.allclose(src[i].cameras["cam"].T_cam_lidar,
                       np.diag([-1.0, 1, 1, 1]) @ Frames()[i].cameras["cam"].T_cam_lidar @ np.diag([1.0, -1, 1, 1]))
    assert src.varies_per_epoch(0)
    with pytest.raises(RobustCalibError, match="mirror must be true or false"):
        build_source({"source": "simulator", "train": {"n_frames": 2, "mirror": "yes"}}, "train")
    wired = build_source({"source": "simulator", "train": {"n_frames": 2, "render_scale": 0.1, "mirror": True,
                                                            "homography_deg": 5}}, "train")
    assert isinstance(wired, MirrorRigSource) and isinstance(wired.source, HomographyRigSource)


def test_intensity_median_source_remaps_only_the_intensities():
    from robustcalib.data.augment import IntensityMedianSource

    f = toy_frame()
    g = IntensityMedianSource(Frames(), 0.2)[0]
    assert np.array_equal(g.points[:, :3], f.points[:, :3]) and abs(np.median(g.points[:, 3]) - 0.2) < 1e-3
    assert np.array_equal(np.argsort(g.points[:, 3], kind="stable"), np.argsort(np.clip(f.points[:, 3], 1e-6, 1),
                                                                                 kind="stable"))
    with pytest.raises(RobustCalibError, match="intensity median"):
        IntensityMedianSource(Frames(), 1.5)


@pytest.mark.parametrize("distortion", [(), DISTORTION])
def test_cropped_frame_is_the_camera_that_sees_the_window(distortion):
    """Every LiDAR point lands in the window's image at its old pixel minus the window's corner (distortion
    included), so the colours under it are the same; extrinsic, focal lengths and points are unchanged."""
    from robustcalib.data.augment import cropped_frame

    frame = toy_frame(distortion)
    x0, y0, w, h = 17, 9, 72, 54
    new = cropped_frame(frame, "cam", (x0, y0, w, h))
    cam = new.cameras["cam"]
    assert (cam.width, cam.height) == (w, h) and new.images["cam"].shape == (h, w, 3)
    assert np.array_equal(new.images["cam"], frame.images["cam"][y0:y0 + h, x0:x0 + w])
    assert np.allclose(cam.K[[0, 1], [0, 1]], K[[0, 1], [0, 1]]) and np.allclose(cam.K[:2, 2], K[:2, 2] - [x0, y0])
    assert np.array_equal(cam.T_cam_lidar, T_GT) and np.array_equal(new.points, frame.points)
    dist = torch.as_tensor(cam.distortion)[None] if len(cam.distortion) else None
    p = project_lidar(torch.as_tensor(frame.points[:, :3], dtype=torch.float64)[None], torch.as_tensor(T_GT)[None],
                      torch.as_tensor(cam.K)[None], dist, (h, w))
    (uv, _) = lidar_uv(frame)
    assert np.abs(p["uv"][0].numpy() - (uv - [x0, y0])).max() < 1e-9
    with pytest.raises(RobustCalibError, match="not inside"):
        cropped_frame(frame, "cam", (60, 0, 72, 54))


def test_zoom_source_draws_windows_per_frame_and_epoch_and_is_wired():
    from robustcalib.data.augment import ZoomRigSource
    from robustcalib.data.build import build_source

    src = ZoomRigSource(Frames(), [0.5, 0.9], seed=3)
    boxes = [[src.box(i, "cam", W, H) for i in range(20)] for src.epoch in (0, 1)]
    assert boxes[0] != boxes[1] and len(set(boxes[0])) == 20  # anew per frame and epoch
    for x0, y0, w, h in boxes[0] + boxes[1]:
        assert 0.5 * W - 1 <= w <= 0.9 * W + 1 and abs(h / w - H / W) < 0.03  # the share, the image's aspect
        assert 0 <= x0 <= W - w and 0 <= y0 <= H - h
    src.epoch = 0
    assert [src.box(i, "cam", W, H) for i in range(20)] == boxes[0]  # deterministic per (seed, epoch, frame)
    frame = src[2]
    assert (frame.cameras["cam"].width, frame.cameras["cam"].height) == boxes[0][2][2:] and src.varies_per_epoch(0)
    for bad in ([0.0, 1.0], [0.8, 0.5], [0.5, 1.2], 0.5, ["a", 1]):
        with pytest.raises(RobustCalibError, match="zoom"):
            build_source({"source": "simulator", "train": {"n_frames": 2, "zoom": bad}}, "train")
    wired = build_source({"source": "simulator", "train": {"n_frames": 2, "render_scale": 0.1, "zoom": [0.6, 1.0],
                                                            "homography_deg": 5, "mirror": True}}, "train")
    assert isinstance(wired.source, ZoomRigSource) and isinstance(wired.source.source, HomographyRigSource)


def test_an_outer_per_epoch_source_forwards_the_epoch():
    """configs/crossmodal_real.yaml with data.train.mirror: a mirror over a mix whose real part is a homography rig.
    Before session 10 the rotations inside never left epoch 0 (each copy kept one rig for the whole run)."""
    from robustcalib.data.build import build_source

    sim = {"source": "simulator", "n_frames": 2, "render_scale": 0.1}
    src = build_source({"source": "mix", "train": {"mirror": True, "parts": [sim, dict(sim, homography_deg=5)]}},
                       "train")
    homography = src.source.parts[1]
    assert isinstance(homography, HomographyRigSource)
    ds = CalibrationDataset(src, image_size=(32, 48))
    ds.set_epoch(3)
    assert src.epoch == 3 and homography.epoch == 3
