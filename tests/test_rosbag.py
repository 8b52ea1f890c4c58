"""ROS bags -> rig format (issue 12): bags written here with rosbags' own writers (ROS 1, ROS 2 sqlite3, ROS 2
mcap, and the plain .mcap file of the latter) from real KITTI raw / nuScenes frames (simulated frames when
../shared/data is absent), converted back and compared; the decoders on hand-made messages; every bad input."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path
from types import SimpleNamespace as NS

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytest.importorskip("rosbags")
sys.path.insert(0, str(Path(__file__).parent))
from conftest import SHARED_DATA  # noqa: E402
from robustcalib.cli import main  # noqa: E402
from robustcalib.data import pointcloud2 as pc2  # noqa: E402
from robustcalib.data.frame import Camera  # noqa: E402
from robustcalib.data.rig import read_rig  # noqa: E402
from robustcalib.data.rosbag import CameraTopic, convert_rosbag, header_stamp, tf_chain  # noqa: E402
from robustcalib.errors import RobustCalibError  # noqa: E402

T0 = 1_317_013_402_000_000_000  # a KITTI-era epoch in ns
LIDAR_FRAME, CAM_FRAME = "velodyne", "cam_optical"
T_BASE_LIDAR = np.eye(4)
T_BASE_LIDAR[:3, :3] = Rotation.from_euler("xyz", [0.01, -0.02, 0.3]).as_matrix()
T_BASE_LIDAR[:3, 3] = [1.2, 0.1, 1.7]


# --- writing bags ------------------------------------------------------------------------------------------------

def _store(kind):
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    if kind != "ros1":
        return get_typestore(Stores.ROS2_HUMBLE)
    ts = get_typestore(Stores.ROS1_NOETIC)  # noetic's store lacks tf2_msgs: register TFMessage as ROS 1 defines it
    ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    return ts


def make(ts, typename, **kw):
    """A message of ``typename``; keys match the dataclass fields case-insensitively (ROS 1 ``K`` vs ROS 2 ``k``)."""
    import dataclasses

    cls = ts.types[typename]
    fields = {f.name.lower(): f.name for f in dataclasses.fields(cls)}
    args = {fields[k.lower()]: v for k, v in kw.items()}
    if "seq" in fields and "seq" not in args:
        args["seq"] = 0
    return cls(**args)


def header(ts, stamp_ns, frame):
    t = make(ts, "builtin_interfaces/msg/Time", sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    return make(ts, "std_msgs/msg/Header", stamp=t, frame_id=frame)


def cloud_msg(ts, stamp, points, intensity_dtype="<f4", times_ns=None):
    """x y z float32, 4 bytes padding (or ``times_ns`` as Ouster's uint32 field ``t``), intensity (float32 or
    uint8), 3 bytes padding: point_step 20."""
    n = len(points)
    dt = np.dtype({"names": ["x", "y", "z", "i"], "formats": ["<f4", "<f4", "<f4", intensity_dtype],
                   "offsets": [0, 4, 8, 16], "itemsize": 20})
    arr = np.zeros(n, dt)
    for k, name in enumerate("xyz"):
        arr[name] = points[:, k]
    arr["i"] = points[:, 3] if intensity_dtype == "<f4" else np.rint(points[:, 3] * 255)
    code = {"<f4": 7, "u1": 2}[intensity_dtype]
    layout = (("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 16, code))
    raw = np.frombuffer(arr.tobytes(), np.uint8).copy()
    if times_ns is not None:
        layout += (("t", 12, 6),)
        raw.reshape(n, 20)[:, 12:16] = np.asarray(times_ns, "<u4").view(np.uint8).reshape(n, 4)
    fields = [make(ts, "sensor_msgs/msg/PointField", name=nm, offset=o, datatype=d, count=1) for nm, o, d in layout]
    return make(ts, "sensor_msgs/msg/PointCloud2", header=header(ts, stamp, LIDAR_FRAME), height=1, width=n,
                fields=fields, is_bigendian=False, point_step=20, row_step=20 * n,
                data=raw, is_dense=True)


def image_msg(ts, stamp, img, frame, encoding="bgr8", jpeg_bytes=None):
    if jpeg_bytes is not None:
        return make(ts, "sensor_msgs/msg/CompressedImage", header=header(ts, stamp, frame), format="jpeg",
                    data=np.frombuffer(jpeg_bytes, np.uint8))
    data = img[..., ::-1] if encoding == "bgr8" else img
    h, w = img.shape[:2]
    return make(ts, "sensor_msgs/msg/Image", header=header(ts, stamp, frame), height=h, width=w, encoding=encoding,
                is_bigendian=0, step=w * 3, data=np.ascontiguousarray(data).reshape(-1))


def info_msg(ts, stamp, cam: Camera, frame, model="plumb_bob"):
    d = list(cam.distortion) + [0.0] * (5 - cam.distortion.size)
    P = np.hstack([cam.K, np.zeros((3, 1))])
    roi = make(ts, "sensor_msgs/msg/RegionOfInterest", x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return make(ts, "sensor_msgs/msg/CameraInfo", header=header(ts, stamp, frame), height=cam.height,
                width=cam.width, distortion_model=model, d=np.array(d), k=cam.K.ravel().copy(),
                r=np.eye(3).ravel(), p=P.ravel(), binning_x=0, binning_y=0, roi=roi)


def tf_msg(ts, edges):
    trs = []
    for (parent, child), T in edges.items():
        q = Rotation.from_matrix(T[:3, :3]).as_quat()
        tr = make(ts, "geometry_msgs/msg/Transform",
                  translation=make(ts, "geometry_msgs/msg/Vector3", x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                  rotation=make(ts, "geometry_msgs/msg/Quaternion", x=q[0], y=q[1], z=q[2], w=q[3]))
        trs.append(make(ts, "geometry_msgs/msg/TransformStamped", header=header(ts, T0, parent),
                        child_frame_id=child, transform=tr))
    return make(ts, "tf2_msgs/msg/TFMessage", transforms=trs)


def write_bag(path: Path, kind: str, messages):
    """``messages``: ``[(topic, msgtype, bag_time_ns, message)]`` -> a bag of ``kind`` in ros1 / sqlite3 / mcap / plain-mcap."""
    ts = _store(kind)
    messages = sorted(messages, key=lambda m: m[2])
    if kind == "ros1":
        from rosbags.rosbag1 import Writer

        writer, ser = Writer(path), ts.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.SQLITE3 if kind == "sqlite3" else StoragePlugin.MCAP
        writer, ser = Writer(path.with_suffix("") if kind == "plain-mcap" else path, version=9,
                             storage_plugin=plugin), ts.serialize_cdr
    conns = {}
    with writer:
        for topic, msgtype, t, msg in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            writer.write(conns[topic], t, ser(msg, msgtype))
    if kind == "plain-mcap":  # rosbag2's mcap storage file is a plain MCAP file: use it alone
        folder = path.with_suffix("")
        shutil.move(str(next(folder.glob("*.mcap"))), path)
        shutil.rmtree(folder)
    return path


def source_frames():
    """``(frames, label)``: 3 KITTI raw frames (20k points each) or simulated ones when the data is absent."""
    raw = SHARED_DATA / "kitti_raw" / "2011_09_26"
    if raw.is_dir():
        from robustcalib.data.kitti import read_kitti_raw

        src = read_kitti_raw(raw)
        frames = [src[i] for i in range(3)]
        for f in frames:
            f.points = f.points[:20000]
        return frames, "kitti_raw"
    from robustcalib.sim.source import SimulatedSource

    src = SimulatedSource(seed=1, n_frames=3, render_scale=0.15)
    return [src[i] for i in range(3)], "simulated"


OFFSETS_MS = (3.0, -7.0, 45.0)  # image stamp - sweep stamp; the third is outside the default 20 ms


def rig_messages(kind, frames, cam_name, info=True, model="plumb_bob", encoding="bgr8", jpeg=None, tf=True,
                 times_ns=None):
    """Sweeps 100 ms apart, each with its image at OFFSETS_MS and a decoy image 50 ms later (a 20 Hz camera);
    bag receive times lag the header stamps (30 ms LiDAR, 10 ms camera) so that pairing by bag time would fail."""
    ts = _store(kind)
    cam = frames[0].cameras[cam_name]
    img_topic = f"/{cam_name}/image_raw" + ("/compressed" if jpeg else "")
    itype = "sensor_msgs/msg/CompressedImage" if jpeg else "sensor_msgs/msg/Image"
    msgs = []
    if tf:
        T_base_cam = T_BASE_LIDAR @ np.linalg.inv(cam.T_cam_lidar)
        T_base_mid = np.eye(4)
        T_base_mid[:3, 3] = [0.5, 0, 0.2]  # an intermediate frame: the chain has three links
        edges = {("base_link", LIDAR_FRAME): T_BASE_LIDAR, ("base_link", "rig_mount"): T_base_mid,
                 ("rig_mount", CAM_FRAME): np.linalg.inv(T_base_mid) @ T_base_cam}
        msgs.append(("/tf_static", "tf2_msgs/msg/TFMessage", T0, tf_msg(ts, edges)))
    for i, (frame, off) in enumerate(zip(frames, OFFSETS_MS)):
        t = T0 + i * 100_000_000
        msgs.append(("/velodyne_points", "sensor_msgs/msg/PointCloud2", t + 30_000_000, cloud_msg(ts, t, frame.points,
                                                                                     times_ns=times_ns)))
        ti = t + int(off * 1e6)
        img = frame.images[cam_name]
        msgs.append((img_topic, itype, ti + 10_000_000,
                     image_msg(ts, ti, img, CAM_FRAME, encoding, jpeg[i] if jpeg else None)))
        msgs.append((img_topic, itype, ti + 60_000_000,
                     image_msg(ts, ti + 50_000_000, 255 - img, CAM_FRAME, encoding, jpeg[(i + 1) % len(jpeg)] if jpeg else None)))
        if info:
            msgs.append((f"/{cam_name}/camera_info", "sensor_msgs/msg/CameraInfo", ti + 10_000_000,
                         info_msg(ts, ti, cam, CAM_FRAME, model)))
    return msgs, img_topic


@pytest.fixture(scope="module")
def frames():
    return source_frames()


@pytest.mark.parametrize("kind", ["ros1", "sqlite3", "mcap", "plain-mcap"])
def test_round_trip(tmp_path, frames, kind):
    frames, label = frames
    cam_name = next(iter(frames[0].images))
    suffix = {"ros1": ".bag", "plain-mcap": ".mcap"}.get(kind, "")
    msgs, img_topic = rig_messages(kind, frames, cam_name)
    bag = write_bag(tmp_path / f"rec{suffix}", kind, msgs)
    lines = []
    rig = convert_rosbag(bag, tmp_path / "out", "/velodyne_points", [f"{cam_name}={img_topic}"], progress=False,
                         log=lines.append)
    src = read_rig(rig)
    assert len(src) == 2, "the third sweep's image is 45 ms off and must be skipped"
    assert src.extra["pairing"]["skipped_pairs"] == {cam_name: 1}
    assert [fr["offsets_ms"][cam_name] for fr in __import__("yaml").safe_load(rig.read_text())["frames"]] == [3.0, -7.0]
    assert any("tf_static " + " <- ".join([CAM_FRAME, "rig_mount", "base_link", LIDAR_FRAME]) in ln for ln in lines)
    truth = frames[0].cameras[cam_name]
    got = src.cameras[cam_name]
    np.testing.assert_allclose(got.K, truth.K, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.distortion, truth.distortion, atol=1e-12)
    np.testing.assert_allclose(got.T_cam_lidar, truth.T_cam_lidar, atol=1e-9)
    assert src.intensity_scale == 1.0  # float intensity already in [0, 1] (KITTI and the simulator)
    for i in range(2):
        fr = src[i]
        np.testing.assert_array_equal(fr.points, frames[i].points)
        np.testing.assert_array_equal(fr.images[cam_name], frames[i].images[cam_name])  # not the decoy


def test_bag_frames_carry_time_and_take_odometry(tmp_path, frames):
    """A bag's frames are a drive: rig.yaml has each frame's time (s since the first paired sweep), so `convert
    --lidar-odometry --sweep-s` can add ego poses and have the loader deskew."""
    from robustcalib.data.deskew import DeskewSource
    from robustcalib.data.odometry import add_ego_motion

    frames, _ = frames
    cam_name = next(iter(frames[0].images))
    msgs, img_topic = rig_messages("mcap", frames, cam_name)
    rig = convert_rosbag(write_bag(tmp_path / "rec", "mcap", msgs), tmp_path / "out", "/velodyne_points",
                         [f"{cam_name}={img_topic}"], progress=False, log=lambda _: None)
    assert [fr.extras["time"] for fr in read_rig(rig)] == pytest.approx([0.0, 0.1])
    src = read_rig(add_ego_motion(rig, sweep_s=0.1, progress=False))
    assert isinstance(src, DeskewSource) and len(src) == 2
    np.testing.assert_allclose(src.source[0].ego_pose, np.eye(4), atol=1e-9)  # odometry's world: the first frame


def test_round_trip_nuscenes_jpeg_uint8(tmp_path):
    """Two nuScenes cameras as CompressedImage (the recorded JPEG bytes), uint8 intensity -> scale 1/255."""
    root = SHARED_DATA / "nuscenes"
    if not root.is_dir():
        pytest.skip(f"real data set {root} is absent")
    pytest.importorskip("nuscenes")
    from robustcalib.data.nuscenes import read_nuscenes

    src = read_nuscenes(root, cameras=["CAM_FRONT", "CAM_BACK"])
    frame = src[0]
    msgs = []
    ts = _store("ros1")
    t = T0
    msgs.append(("/lidar_top", "sensor_msgs/msg/PointCloud2", t, cloud_msg(ts, t, frame.points, "u1")))
    for k, cam_name in enumerate(["CAM_FRONT", "CAM_BACK"]):
        cam = frame.cameras[cam_name]
        jpeg = Path(src.records[0]["images"][cam_name]).read_bytes()
        ti = t + (k + 1) * 5_000_000
        msgs.append((f"/{cam_name}/image/compressed", "sensor_msgs/msg/CompressedImage", ti,
                     image_msg(ts, ti, None, cam_name, jpeg_bytes=jpeg)))
        msgs.append((f"/{cam_name}/camera_info", "sensor_msgs/msg/CameraInfo", ti, info_msg(ts, ti, cam, cam_name)))
    initial = tmp_path / "T.yaml"
    initial.write_text(__import__("yaml").safe_dump(
        {"cameras": {c: {"T_cam_lidar": frame.cameras[c].T_cam_lidar.tolist()} for c in ["CAM_FRONT", "CAM_BACK"]}}))
    bag = write_bag(tmp_path / "nu.bag", "ros1", msgs)
    rig = convert_rosbag(bag, tmp_path / "out", "/lidar_top",
                         [f"{c}=/{c}/image/compressed" for c in ["CAM_FRONT", "CAM_BACK"]], initial=initial,
                         progress=False, log=None)
    out = read_rig(rig)
    assert abs(out.intensity_scale - 1 / 255) < 1e-15
    got = out[0]
    np.testing.assert_allclose(got.points, frame.points, rtol=0, atol=1e-6)
    for c in ["CAM_FRONT", "CAM_BACK"]:
        np.testing.assert_array_equal(got.images[c], frame.images[c])
        np.testing.assert_allclose(out.cameras[c].T_cam_lidar, frame.cameras[c].T_cam_lidar, atol=1e-12)
        np.testing.assert_allclose(out.cameras[c].K, frame.cameras[c].K, atol=1e-12)
        assert Path(out.records[0]["images"][c]).read_bytes() == Path(src.records[0]["images"][c]).read_bytes()


# --- decoders on hand-made messages ------------------------------------------------------------------------------

def pc_fields(*specs):
    return [NS(name=n, offset=o, datatype=d, count=1) for n, o, d in specs]


def test_pointcloud2_layouts():
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(6, 3)) * 10
    inten = np.array([0, 100, 4000, 65535, 7, 9], np.uint16)
    # big-endian float64 coordinates, uint16 'reflectivity' at offset 26, 6 trailing bytes, 2 padded rows of 3
    dt = np.dtype({"names": ["x", "y", "z", "r"], "formats": [">f8", ">f8", ">f8", ">u2"],
                   "offsets": [0, 8, 16, 26], "itemsize": 34})
    arr = np.zeros(6, dt)
    arr["x"], arr["y"], arr["z"], arr["r"] = xyz[:, 0], xyz[:, 1], xyz[:, 2], inten
    arr["x"][1] = np.nan  # is_dense false: a missing return
    rows = arr.tobytes()
    padded = b"".join(rows[r * 102:(r + 1) * 102] + b"\xff" * 10 for r in range(2))  # row_step 112 > 3 x 34
    msg = NS(fields=pc_fields(("x", 0, 8), ("y", 8, 8), ("z", 16, 8), ("ring", 24, 4), ("reflectivity", 26, 4)),
             is_bigendian=True, point_step=34, row_step=112, height=2, width=3, data=np.frombuffer(padded, np.uint8))
    pts, code = pc2.pointcloud2_to_points(msg, "bag: /ouster")
    keep = [0, 2, 3, 4, 5]
    np.testing.assert_allclose(pts[:, :3], xyz[keep].astype(np.float32))
    np.testing.assert_array_equal(pts[:, 3], inten[keep].astype(np.float32))
    assert code == "u2" and pc2.intensity_scale_for(code, pts[:, 3].max()) == 1 / 65535
    msg.data = msg.data[:-20]
    with pytest.raises(RobustCalibError, match=r"bag: /ouster: PointCloud2 data is .* \(truncated"):
        pc2.pointcloud2_to_points(msg, "bag: /ouster")
    msg.fields = pc_fields(("x", 0, 8), ("y", 8, 8), ("z", 16, 8))
    with pytest.raises(RobustCalibError, match="lack intensity"):
        pc2.pointcloud2_to_points(msg, "bag: /ouster")


def test_intensity_scale_rules():
    assert pc2.intensity_scale_for("u1", 12) == 1 / 255
    assert pc2.intensity_scale_for("f4", 1.0) == 1.0
    assert pc2.intensity_scale_for("f4", 1.5) == 1 / 255
    assert pc2.intensity_scale_for("u2", 255) == 1 / 255
    assert pc2.intensity_scale_for("u2", 256) == 1 / 65535
    assert pc2.intensity_scale_for("f4", 1e6) == 1e-6


def img_msg(img, encoding, step=None, big=False):
    h, w = img.shape[:2]
    raw = img.astype(">u2" if big else img.dtype).reshape(h, -1).view(np.uint8)
    step = step or raw.shape[1]
    data = np.zeros((h, step), np.uint8)
    data[:, :raw.shape[1]] = raw
    return NS(encoding=encoding, height=h, width=w, step=step, is_bigendian=big, data=data.reshape(-1))


def smooth_rgb(h=24, w=32):
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    return np.stack([20 + 3 * xx + yy, 200 - 2 * yy, 50 + 2 * xx + 2 * yy], axis=2)  # linear ramps


def test_image_encodings():
    rgb = smooth_rgb().astype(np.uint8)
    np.testing.assert_array_equal(pc2.image_to_rgb(img_msg(rgb, "rgb8"), "b: /c"), rgb)
    np.testing.assert_array_equal(pc2.image_to_rgb(img_msg(rgb[..., ::-1].copy(), "bgr8", step=32 * 3 + 4), "b: /c"), rgb)
    np.testing.assert_array_equal(pc2.image_to_rgb(img_msg(rgb[..., :1].copy(), "mono8"), "b: /c"),
                                  np.repeat(rgb[..., :1], 3, 2))
    mono16 = (rgb[..., 0].astype(np.uint16) * 16)[..., None]  # a 12-bit camera: scaled by 255 / max
    got = pc2.image_to_rgb(img_msg(mono16, "mono16", big=True), "b: /c")
    np.testing.assert_array_equal(got[..., 0], np.rint(mono16[..., 0] * (255 / mono16.max())).astype(np.uint8))
    with pytest.raises(RobustCalibError, match=r"b: /c: unsupported image encoding 'yuv422'"):
        pc2.image_to_rgb(img_msg(rgb, "yuv422"), "b: /c")
    short = img_msg(rgb, "rgb8")
    short.data = short.data[:-1]
    with pytest.raises(RobustCalibError, match="truncated"):
        pc2.image_to_rgb(short, "b: /c")


@pytest.mark.parametrize("pattern", pc2.BAYER)
def test_bayer_demosaic(pattern, monkeypatch):
    """Mosaic a linear ramp image with ``pattern``; both demosaics must give it back in the interior (bilinear
    interpolation is exact on ramps); a swapped pattern would put red where blue is and fail."""
    rgb = smooth_rgb()
    h, w = rgb.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]
    cell = (yy % 2) * 2 + (xx % 2)
    mosaic = np.zeros((h, w), np.uint8)
    for k, letter in enumerate(pattern):
        mosaic[cell == k] = rgb[..., "rgb".index(letter)][cell == k]
    msg = img_msg(mosaic[..., None], f"bayer_{pattern}8")
    inner = (slice(2, -2), slice(2, -2))
    got_cv = pc2.image_to_rgb(msg, "b: /c").astype(float)
    np.testing.assert_allclose(got_cv[inner], rgb[inner], atol=1.01)
    monkeypatch.setitem(sys.modules, "cv2", None)  # the numpy path
    got_np = pc2.image_to_rgb(msg, "b: /c").astype(float)
    np.testing.assert_allclose(got_np[inner], rgb[inner], atol=1.01)


def info(model="plumb_bob", d=(0.1, -0.05, 0.001, 0.002, 0.01), w=640, h=480, K=(500, 0, 320, 0, 505, 240, 0, 0, 1)):
    return NS(width=w, height=h, K=np.array(K, float), D=np.array(d, float), distortion_model=model,
              binning_x=0, binning_y=0)


def test_camera_info_models():
    w, h, K, d, model = pc2.camera_info_to_intrinsics(info(), "b: /info")
    assert model == "pinhole"
    assert (w, h) == (640, 480) and K[1, 1] == 505 and d.tolist() == [0.1, -0.05, 0.001, 0.002, 0.01]
    _, _, _, d8, _ = pc2.camera_info_to_intrinsics(info("rational_polynomial", (0.1, -0.05, 0.001, 0.002, 0.01, 0, 0, 0)), "x")
    assert d8.tolist() == [0.1, -0.05, 0.001, 0.002, 0.01]
    # a mild rational denominator is refitted as plumb_bob: the radial factor matches within the pixel bound
    ks = (0.1, -0.05, 0.001, 0.002, 0.01, 0.02, 0.001, 0.0)
    _, _, K, dfit, _ = pc2.camera_info_to_intrinsics(info("rational_polynomial", ks), "x")
    r2 = np.linspace(0, 0.8, 50)
    rat = (1 + ks[0] * r2 + ks[1] * r2 ** 2 + ks[4] * r2 ** 3) / (1 + ks[5] * r2 + ks[6] * r2 ** 2)
    poly = 1 + dfit[0] * r2 + dfit[1] * r2 ** 2 + dfit[4] * r2 ** 3
    assert np.max(np.abs(rat - poly) * np.sqrt(r2)) * 505 < 0.5 and dfit[2:4].tolist() == [0.001, 0.002]
    with pytest.raises(RobustCalibError, match="not representable"):
        pc2.camera_info_to_intrinsics(info("rational_polynomial", (0.1, 0, 0, 0, 0, 2.0, 0, 0)), "x")
    *_, dfish, fish = pc2.camera_info_to_intrinsics(info("equidistant", (0.1, 0.01, 0.002, -0.001)), "b: /info")
    assert fish == "fisheye" and dfish.tolist() == [0.1, 0.01, 0.002, -0.001]
    with pytest.raises(RobustCalibError, match=r"b: /info: equidistant distortion must be k1 k2 k3 k4"):
        pc2.camera_info_to_intrinsics(info("equidistant", (0.1, 0.01, 0, 0, 0.5)), "b: /info")
    with pytest.raises(RobustCalibError, match="uncalibrated.*--intrinsics"):
        pc2.camera_info_to_intrinsics(info(K=[0] * 9), "b: /info")


def test_tf_chain_and_stamps():
    def T(rz, t):
        M = np.eye(4)
        M[:3, :3] = Rotation.from_euler("z", rz).as_matrix()
        M[:3, 3] = t
        return M

    A, B, C = T(0.3, [1, 2, 3]), T(-1.0, [0, 1, 0]), T(2.0, [4, 0, 1])
    edges = {("base", "lidar"): A, ("base", "mount"): B, ("mount", "cam"): C}
    M, path = tf_chain(edges, "cam", "lidar")
    assert path == ["cam", "mount", "base", "lidar"]
    np.testing.assert_allclose(M, np.linalg.inv(B @ C) @ A, atol=1e-12)
    with pytest.raises(KeyError):
        tf_chain(edges, "cam", "radar")
    import struct

    ros1 = struct.pack("<III", 7, 12, 34) + b"rest"
    assert header_stamp(ros1, False, 99) == 12 * 10**9 + 34
    cdr_be = b"\x00\x00\x00\x00" + struct.pack(">iI", 5, 6)
    assert header_stamp(cdr_be, True, 99) == 5 * 10**9 + 6
    assert header_stamp(b"\x00\x01\x00\x00" + struct.pack("<iI", 0, 0), True, 99) == 99  # zero stamp: bag time
    assert CameraTopic.parse("front=/cam/image_raw/compressed").info_topic == "/cam/camera_info"
    assert CameraTopic.parse("front=/cam/img:/cam/info").info_topic == "/cam/info"


# --- bad inputs: one line naming bag and topic, exit 2, DST not created ------------------------------------------

def tiny_frames():
    K = np.array([[40.0, 0, 16], [0, 40, 12], [0, 0, 1]])
    T = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1.0]])
    cam = Camera("cam", 32, 24, K, T)
    rng = np.random.default_rng(1)
    pts = np.c_[rng.uniform(2, 10, (50, 1)), rng.uniform(-2, 2, (50, 2)), rng.uniform(0, 1, (50, 1))].astype(np.float32)
    img = rng.integers(0, 255, (24, 32, 3), dtype=np.uint8)
    return [NS(points=pts, images={"cam": img}, cameras={"cam": cam})] * 3


def bad_case(tmp_path, capsys, kind, needle, topic, msgs_kw=None, convert_kw=None, cli_extra=(), corrupt=None):
    msgs, img_topic = rig_messages(kind, tiny_frames(), "cam", **(msgs_kw or {}))
    bag = write_bag(tmp_path / ("b.bag" if kind == "ros1" else "b2"), kind, msgs)
    if corrupt:
        corrupt(bag)
    dst = tmp_path / "out"
    kw = dict(lidar_topic="/velodyne_points", cameras=[f"cam={img_topic}"], progress=False, log=None)
    kw.update(convert_kw or {})
    with pytest.raises(RobustCalibError) as exc:
        convert_rosbag(bag, dst, **kw)
    msg = str(exc.value)
    assert needle in msg and str(bag) in msg and (topic is None or topic in msg) and "\n" not in msg, msg
    args = ["convert", "rosbag", str(bag), str(dst), "--lidar-topic", kw["lidar_topic"],
            "--camera-topic", kw["cameras"][0], *cli_extra]
    assert main(args) == 2
    err = capsys.readouterr().err.replace("\r", "\n").strip().splitlines()[-1]  # after the progress bar
    assert err.startswith("robustcalib: error:") and needle in err
    assert not dst.exists() and not list(tmp_path.glob(".out.tmp-*"))
    return msg


def test_bad_missing_topic(tmp_path, capsys):
    msg = bad_case(tmp_path, capsys, "ros1", "LiDAR topic not in the bag", "/nope",
                   convert_kw={"lidar_topic": "/nope"})
    assert "/velodyne_points (PointCloud2)" in msg  # lists what the bag has


def test_bad_missing_camera_info(tmp_path, capsys):
    msg = bad_case(tmp_path, capsys, "sqlite3", "no CameraInfo topic for camera cam", "/cam/camera_info",
                   msgs_kw={"info": False})
    assert "--intrinsics" in msg


def test_missing_camera_info_with_intrinsics_file(tmp_path):
    frames = tiny_frames()
    msgs, img_topic = rig_messages("mcap", frames, "cam", info=False)
    bag = write_bag(tmp_path / "b2", "mcap", msgs)
    cam = frames[0].cameras["cam"]
    calib = tmp_path / "cam.yaml"  # a ROS camera_calibration file
    calib.write_text(__import__("yaml").safe_dump({
        "image_width": 32, "image_height": 24, "camera_name": "cam", "distortion_model": "plumb_bob",
        "camera_matrix": {"rows": 3, "cols": 3, "data": cam.K.ravel().tolist()},
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0.01, 0, 0, 0, 0]}}))
    rig = convert_rosbag(bag, tmp_path / "out", "/velodyne_points", [f"cam={img_topic}"], intrinsics=[calib],
                         intensity_scale=0.5, progress=False, log=None)
    src = read_rig(rig)
    assert src.cameras["cam"].distortion.tolist() == [0.01, 0, 0, 0, 0] and src.intensity_scale == 0.5
    np.testing.assert_allclose(src[0].points[:, 3], frames[0].points[:, 3] * np.float32(0.5), rtol=1e-6)


def test_equidistant_converts_as_fisheye_and_calibrates(tmp_path, capsys):
    """An ``equidistant`` CameraInfo is read as the OpenCV fisheye model; the rig calibrates; a Kalibr camchain
    (pinhole-equi, omni-radtan) supplies the intrinsics instead."""
    import dataclasses

    frames = tiny_frames()
    fish = dataclasses.replace(frames[0].cameras["cam"], distortion=np.array([0.05, -0.01, 0.002, 0.0]),
                               model="fisheye")
    frames = [NS(points=f.points, images=f.images, cameras={"cam": fish}) for f in frames]
    msgs, img_topic = rig_messages("mcap", frames, "cam", model="equidistant")
    bag = write_bag(tmp_path / "b2", "mcap", msgs)
    rig = convert_rosbag(bag, tmp_path / "out", "/velodyne_points", [f"cam={img_topic}"], progress=False, log=None)
    cam = read_rig(rig).cameras["cam"]
    assert cam.model == "fisheye" and cam.distortion.tolist() == [0.05, -0.01, 0.002, 0.0]
    out = tmp_path / "result.yaml"
    assert main(["calibrate", str(rig), "--frames", "1", "--out", str(out)]) == 0
    assert "cam" in __import__("yaml").safe_load(out.read_text())["cameras"]
    camchain = tmp_path / "camchain.yaml"
    camchain.write_text(__import__("yaml").safe_dump({"cam0": {
        "camera_model": "omni", "intrinsics": [0.8, 60.0, 61.0, 16.0, 12.0], "distortion_model": "radtan",
        "distortion_coeffs": [-0.1, 0.02, 0.001, 0.0], "resolution": [32, 24], "rostopic": img_topic}}))
    rig = convert_rosbag(bag, tmp_path / "out2", "/velodyne_points", [f"cam={img_topic}"], intrinsics=[camchain],
                         progress=False, log=None)
    cam = read_rig(rig).cameras["cam"]
    assert (cam.model, cam.xi, cam.K[1, 1], cam.distortion.tolist()) == ("mei", 0.8, 61.0, [-0.1, 0.02, 0.001, 0.0])
    camchain.write_text(__import__("yaml").safe_dump({"cam0": {
        "camera_model": "pinhole", "intrinsics": [40.0, 40.0, 16.0, 12.0], "distortion_model": "equidistant",
        "distortion_coeffs": [0.01, 0.0, 0.0, 0.0], "resolution": [32, 24], "rostopic": "/other"}}))
    from robustcalib.data.rosbag import read_intrinsics

    assert read_intrinsics([camchain], ["cam"])["cam"][4] == "fisheye"   # the only camera and the only entry
    camchain.write_text(__import__("yaml").safe_dump({"cam0": {
        "camera_model": "pinhole", "intrinsics": [40.0, 40.0, 16.0, 12.0], "distortion_model": "fov",
        "distortion_coeffs": [0.9], "resolution": [32, 24]}}))
    with pytest.raises(RobustCalibError, match="camchain.yaml: cam0: Kalibr model pinhole-fov is not supported"):
        read_intrinsics([camchain], ["cam"])


def test_point_times_become_a_t_column(tmp_path):
    """An Ouster-style ``t`` field (uint32 ns from the sweep's stamp) is written as the rig's ``t`` column (s)."""
    frames = tiny_frames()
    times_ns = np.arange(len(frames[0].points)) * 1_000_000   # 0 .. 49 ms
    msgs, img_topic = rig_messages("ros1", frames, "cam", times_ns=times_ns)
    bag = write_bag(tmp_path / "b.bag", "ros1", msgs)
    rig = convert_rosbag(bag, tmp_path / "out", "/velodyne_points", [f"cam={img_topic}"], progress=False, log=None)
    assert __import__("yaml").safe_load(rig.read_text())["lidar"]["fields"] == ["x", "y", "z", "intensity", "t"]
    frame = read_rig(rig)[0]
    np.testing.assert_allclose(frame.extras["point_time"], times_ns * 1e-9, atol=1e-8)
    np.testing.assert_array_equal(frame.points, frames[0].points)


def test_bad_no_pairs(tmp_path, capsys):
    msg = bad_case(tmp_path, capsys, "ros1", "no LiDAR sweep has an image within 1 ms", "/velodyne_points",
                   convert_kw={"max_offset_ms": 1.0}, cli_extra=("--max-offset-ms", "1"))
    assert "--max-offset-ms" in msg


def test_bad_unknown_encoding(tmp_path, capsys):
    bad_case(tmp_path, capsys, "ros1", "unsupported image encoding 'yuv422'", "/cam/image_raw",
             msgs_kw={"encoding": "yuv422"})


def test_bad_no_tf(tmp_path, capsys):
    bad_case(tmp_path, capsys, "ros1", "no /tf_static transforms to place camera cam; give --initial", "/tf_static",
             msgs_kw={"tf": False})


def _truncate(path):
    f = path if path.is_file() else next(f for f in path.iterdir() if f.suffix in (".mcap", ".db3"))
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])


@pytest.mark.parametrize("kind", ["ros1", "mcap", "sqlite3"])
def test_bad_truncated_bag(tmp_path, capsys, kind):
    bad_case(tmp_path, capsys, kind, "cannot read the bag", None, corrupt=_truncate)


def test_dst_not_empty_and_not_a_bag(tmp_path, capsys):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "keep.txt").write_text("x")
    assert main(["convert", "rosbag", str(tmp_path / "x.bag"), str(tmp_path / "out"), "--lidar-topic", "/l",
                 "--camera-topic", "c=/i"]) == 2
    assert "already exists" in capsys.readouterr().err and (tmp_path / "out" / "keep.txt").is_file()
    (tmp_path / "x.txt").write_text("hello")
    assert main(["convert", "rosbag", str(tmp_path / "x.txt"), str(tmp_path / "o2"), "--lidar-topic", "/l",
                 "--camera-topic", "c=/i"]) == 2
    assert "not a ROS bag" in capsys.readouterr().err and not (tmp_path / "o2").exists()


def test_calibrate_takes_a_bag(tmp_path, capsys):
    """``calibrate BAG`` with the bag options: converted on the fly, calibrated, result.yaml names the bag;
    without --lidar-topic it is a one-line error (exit 2)."""
    msgs, img_topic = rig_messages("sqlite3", tiny_frames(), "cam")
    bag = write_bag(tmp_path / "b2", "sqlite3", msgs)
    out = tmp_path / "result.yaml"
    args = ["calibrate", str(bag), "--camera-topic", f"cam={img_topic}", "--frames", "1", "--out", str(out)]
    assert main(args) == 2
    assert "needs --lidar-topic" in capsys.readouterr().err and not out.exists()
    assert main(args + ["--lidar-topic", "/velodyne_points"]) == 0
    text = capsys.readouterr().out
    assert "1 frames written" in text and "tf_static cam_optical <- rig_mount <- base_link <- velodyne" in text
    result = __import__("yaml").safe_load(out.read_text())
    assert result["rig"] == str(bag) and "cam" in result["cameras"]


def test_every_and_max_frames(tmp_path):
    msgs, img_topic = rig_messages("ros1", tiny_frames(), "cam")
    bag = write_bag(tmp_path / "b.bag", "ros1", msgs)
    kw = dict(progress=False, log=None)
    src = read_rig(convert_rosbag(bag, tmp_path / "e2", "/velodyne_points", [f"cam={img_topic}"], every=2, **kw))
    assert [f["stamp_ns"] for f in __import__("yaml").safe_load((tmp_path / "e2/rig.yaml").read_text())["frames"]] == [T0]
    assert src.extra["pairing"]["sweeps_considered"] == 2 and src.extra["pairing"]["skipped_pairs"] == {"cam": 1}
    src = read_rig(convert_rosbag(bag, tmp_path / "m1", "/velodyne_points", [f"cam={img_topic}"], max_frames=1, **kw))
    assert len(src) == 1 and src.extra["pairing"]["sweeps_paired"] == 2
