"""ROS recordings -> the rig format: ROS 1 ``.bag``, ROS 2 bag folders (sqlite3 or mcap storage) and plain ``.mcap``
/ ``.db3`` files, read with the pure-Python ``rosbags`` library (no ROS install; ``pip install 'robustcalib[ros]'``).

:func:`convert_rosbag` writes ``DST/rig.yaml`` + ``DST/frames/`` in two streaming passes over the chosen topics:

1. **index**: the header stamp of every LiDAR sweep and image (read from the message's first bytes, no decode;
   a zero stamp falls back to the bag's receive time), the first ``CameraInfo`` per camera and all of
   ``/tf_static``. Sweeps are thinned (``every``), each is paired with the nearest image of each camera by
   header stamp; pairs further apart than ``max_offset_ms`` are skipped and counted; a sweep with no camera
   paired is dropped; the first ``max_frames`` frames are kept.
2. **write**: the same stream again; only the chosen messages are decoded and written at once
   (``frames/NNNNNN.bin`` float32 x, y, z, raw intensity; ``frames/NNNNNN_<cam>.png``, or the original
   ``.jpg``/``.png`` bytes of a ``CompressedImage``), so memory holds one message at a time, whatever the bag size.

Calibration: K, distortion and image size from each camera's ``CameraInfo`` (see
:func:`~robustcalib.data.pointcloud2.camera_info_to_intrinsics`) or an ``intrinsics`` file; the initial
``T_cam_lidar`` from a ``/tf_static`` chain between the LiDAR's and the camera's ``frame_id`` (composed through
any frames in between, in either direction) or an ``initial`` file. ``lidar.intensity_scale`` is detected from
the intensity field's type and the largest value written (:func:`~robustcalib.data.pointcloud2.intensity_scale_for`)
unless given. Everything is written into a temporary folder beside ``DST`` and renamed at the end, so a failure
leaves no ``DST``. Every problem is a one-line :class:`~robustcalib.errors.RobustCalibError` naming the bag
and the topic.
"""

from __future__ import annotations

import shutil
import struct
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from robustcalib.data import pointcloud2 as pc2
from robustcalib.data.frame import Camera
from robustcalib.data.io import read_yaml_mapping
from robustcalib.errors import RobustCalibError, fail

BAG_SUFFIXES = (".bag", ".mcap", ".db3")
PC2, IMAGE, COMPRESSED, INFO, TF = ("sensor_msgs/msg/PointCloud2", "sensor_msgs/msg/Image",
                                     "sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/CameraInfo",
                                     "tf2_msgs/msg/TFMessage")
TF_STATIC = "/tf_static"


def is_bag(path) -> bool:
    """True for a ``.bag`` / ``.mcap`` / ``.db3`` file or a ROS 2 bag folder (``metadata.yaml``, no ``rig.yaml``)."""
    path = Path(path)
    if path.is_file():
        return path.suffix.lower() in BAG_SUFFIXES
    return path.is_dir() and (path / "metadata.yaml").is_file() and not (path / "rig.yaml").is_file()


@dataclass
class CameraTopic:
    """One camera of ``--camera-topic NAME=IMAGE_TOPIC[:CAMERA_INFO_TOPIC]``; the info topic defaults to
    ``camera_info`` beside the image topic (``/cam/image_raw[/compressed]`` -> ``/cam/camera_info``)."""

    name: str
    image_topic: str
    info_topic: str

    @classmethod
    def parse(cls, spec: str) -> "CameraTopic":
        name, eq, topics = str(spec).partition("=")
        image, _, info = topics.partition(":")
        if not eq or not name or not image:
            raise fail(f"--camera-topic {spec}", "expected NAME=IMAGE_TOPIC[:CAMERA_INFO_TOPIC]")
        if not info:
            parts = image.rstrip("/").split("/")
            parts = parts[:-2] if parts[-1] == "compressed" and len(parts) > 2 else parts[:-1]
            info = "/".join(parts + ["camera_info"])
        return cls(name, image, info)


# --- reading --------------------------------------------------------------------------------------------------

@contextmanager
def _bag_errors(where: str):
    """Turn whatever rosbags or a decoder raises on a broken bag into one line naming ``where``."""
    try:
        yield
    except RobustCalibError:
        raise
    except Exception as exc:  # rosbags raises ReaderError, SerdeError, struct.error, KeyError... on corrupt bags
        text = " ".join(str(exc).split())[:200]
        raise fail(where, f"cannot read the bag ({type(exc).__name__}: {text})") from None


def open_bag(bag: Path):
    """An opened ``rosbags.highlevel.AnyReader`` (a default typestore for ROS 2 bags without definitions)."""
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise fail(bag, "reading ROS bags needs the 'rosbags' package: pip install 'robustcalib[ros]'") from None
    if not bag.exists():
        raise fail(bag, "bag not found")
    if not is_bag(bag):
        raise fail(bag, f"not a ROS bag (expected a {'/'.join(BAG_SUFFIXES)} file or a ROS 2 bag folder "
                        "with metadata.yaml)")
    with _bag_errors(str(bag)):
        store = get_typestore(Stores.ROS1_NOETIC if bag.suffix == ".bag" else Stores.ROS2_HUMBLE)
        reader = AnyReader([bag], default_typestore=store)
        reader.open()
    return reader


def header_stamp(raw, ros2: bool, fallback: int) -> int:
    """Header stamp (ns) from a serialised message whose first field is ``std_msgs/Header`` (ROS 1: seq, sec,
    nsec little-endian; CDR: 4-byte encapsulation, then sec, nsec in its byte order); ``fallback`` when 0."""
    if ros2:
        order = "<" if raw[1] & 1 else ">"
        sec, nsec = struct.unpack_from(order + "iI", raw, 4)
    else:
        sec, nsec = struct.unpack_from("<II", raw, 4)
    stamp = int(sec) * 1_000_000_000 + int(nsec)
    return stamp if stamp > 0 else int(fallback)


def _frame_id(msg) -> str:
    return str(msg.header.frame_id).lstrip("/")


# --- calibration inputs ---------------------------------------------------------------------------------------

def _matrix4(value, where) -> np.ndarray:
    from robustcalib.geometry.transforms import check_rigid

    try:
        T = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise fail(where, "must be a 4x4 matrix") from None
    if T.shape != (4, 4):
        raise fail(where, f"must be a 4x4 matrix, got shape {T.shape}")
    return check_rigid(T, where)


def _load_yaml(path: Path) -> dict:
    return read_yaml_mapping(path, "file")


def read_initial(path, names) -> dict:
    """``--initial`` file -> camera name -> 4x4 ``T_cam_lidar``. Accepted: a rig.yaml / result.yaml
    (``cameras.<name>.T_cam_lidar``), a mapping ``<name>: 4x4`` (or ``<name>: {T_cam_lidar: 4x4}``), or one
    top-level ``T_cam_lidar: 4x4`` used for every camera."""
    path = Path(path)
    doc = _load_yaml(path)
    table = doc.get("cameras", doc)
    out = {}
    for name in names:
        entry = table.get(name, doc.get("T_cam_lidar")) if isinstance(table, dict) else None
        if isinstance(entry, dict):
            entry = entry.get("T_cam_lidar")
        if entry is None:
            raise fail(path, f"no T_cam_lidar for camera '{name}' (expected cameras.{name}.T_cam_lidar, "
                             f"{name}: 4x4 or T_cam_lidar: 4x4)")
        out[name] = _matrix4(entry, f"{path}: {name}.T_cam_lidar")
    return out


#: Kalibr camchain model (camera_model-distortion_model) -> this project's camera model
KALIBR_MODELS = {("pinhole", "radtan"): "pinhole", ("pinhole", "equidistant"): "fisheye", ("omni", "radtan"): "mei"}


def _kalibr_camera(entry: dict, where: str) -> tuple:
    """One ``camchain.yaml`` camera (``camera_model``, ``intrinsics``, ``distortion_model``, ``distortion_coeffs``,
    ``resolution``) -> ``(width, height, K, params, model)`` (params: :attr:`~robustcalib.data.frame.Camera.params`)."""
    key = (str(entry.get("camera_model", "")), str(entry.get("distortion_model", "")))
    if key not in KALIBR_MODELS:
        raise fail(where, f"Kalibr model {key[0]}-{key[1]} is not supported (pinhole-radtan, pinhole-equi, omni-radtan)")
    model = KALIBR_MODELS[key]
    try:
        intr = [float(v) for v in entry.get("intrinsics") or []]
        d = np.asarray([float(v) for v in entry.get("distortion_coeffs") or []], np.float64)
        width, height = (int(v) for v in entry.get("resolution") or [0, 0])
    except (TypeError, ValueError):
        raise fail(where, "intrinsics, distortion_coeffs and resolution must be lists of numbers") from None
    if len(intr) != (5 if model == "mei" else 4) or d.size != 4 or width <= 0 or height <= 0:
        raise fail(where, f"{key[0]}-{key[1]} needs intrinsics [{'xi, ' if model == 'mei' else ''}fu, fv, pu, pv], "
                          f"4 distortion_coeffs and resolution [w, h]")
    xi, (fu, fv, pu, pv) = (intr[0], intr[1:]) if model == "mei" else (0.0, intr)
    K = np.array([[fu, 0.0, pu], [0.0, fv, pv], [0.0, 0.0, 1.0]])
    return width, height, K, (np.r_[xi, d] if model == "mei" else d), model


def camera_from_intrinsics(name: str, intr: tuple, T_cam_lidar) -> Camera:
    """A :class:`Camera` from ``(width, height, K, params, model)`` (``--intrinsics``, CameraInfo)."""
    w, h, K, params, model = intr
    if model == "mei":
        return Camera(name, w, h, K, T_cam_lidar, params[1:], model="mei", xi=float(params[0]))
    return Camera(name, w, h, K, T_cam_lidar, params, model=model)


def read_intrinsics(paths, names, topics: dict | None = None) -> dict:
    """``--intrinsics`` files -> camera name -> ``(width, height, K, params, model)``. Each file is a rig-style
    ``cameras: {<name>: {width, height, K, distortion[, model, xi]}}`` mapping, a ROS ``camera_calibration`` YAML
    (``image_width``, ``image_height``, ``camera_name``, ``camera_matrix``, ``distortion_model``,
    ``distortion_coefficients``), which applies to the camera named ``camera_name`` (or the only camera), or a
    Kalibr ``camchain.yaml`` (``cam0: {camera_model, intrinsics, distortion_model, distortion_coeffs,
    resolution, rostopic}``; models pinhole-radtan, pinhole-equi, omni-radtan), whose entries apply to the camera
    of the same name, else the one whose image topic (``topics``: name -> topic) is the entry's ``rostopic``, else
    the only camera."""
    out = {}
    for p in paths or []:
        p = Path(p)
        doc = _load_yaml(p)
        kalibr = {k: v for k, v in doc.items() if isinstance(v, dict) and "camera_model" in v}
        if kalibr:
            by_topic = {t: n for n, t in (topics or {}).items()}
            for key, entry in kalibr.items():
                name = (key if key in names else by_topic.get(entry.get("rostopic"))
                        or (names[0] if len(names) == 1 and len(kalibr) == 1 else None))
                if name is not None:
                    out[name] = _kalibr_camera(entry, f"{p}: {key}")
            if not set(out) & set(names):
                raise fail(p, f"no camchain entry ({', '.join(kalibr)}) matches a camera {list(names)} by name or "
                              "rostopic")
        elif isinstance(doc.get("cameras"), dict):
            for name, spec in doc["cameras"].items():
                if name in names and isinstance(spec, dict):
                    if spec.get("model", "pinhole") != "pinhole":
                        from robustcalib.data.rig import _parse_camera

                        c = _parse_camera(p, name, {**spec, "T_cam_lidar": np.eye(4).tolist()})
                        out[name] = (c.width, c.height, c.K, c.params, c.model)
                        continue
                    msg = SimpleNamespace(width=spec.get("width", 0), height=spec.get("height", 0),
                                          K=spec.get("K", [0] * 9), D=spec.get("distortion") or [],
                                          distortion_model="plumb_bob")
                    out[name] = _checked_info(msg, f"{p}: cameras.{name}")
        elif "camera_matrix" in doc:
            name = doc.get("camera_name") if doc.get("camera_name") in names else (names[0] if len(names) == 1 else None)
            if name is None:
                raise fail(p, f"camera_name '{doc.get('camera_name')}' is none of the cameras {list(names)}")
            msg = SimpleNamespace(width=doc.get("image_width", 0), height=doc.get("image_height", 0),
                                  K=(doc.get("camera_matrix") or {}).get("data", [0] * 9),
                                  D=(doc.get("distortion_coefficients") or {}).get("data", []),
                                  distortion_model=doc.get("distortion_model", "plumb_bob"))
            out[name] = _checked_info(msg, str(p))
        else:
            raise fail(p, "not an intrinsics file (expected 'cameras:' as in rig.yaml or a ROS camera_calibration "
                          "YAML with camera_matrix)")
    return out


def _checked_info(msg, where):
    try:
        return pc2.camera_info_to_intrinsics(msg, where)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, RobustCalibError):
            raise
        raise fail(where, f"malformed intrinsics ({exc})") from None


def tf_chain(edges: dict, target: str, source: str) -> tuple[np.ndarray, list]:
    """``T_target_source`` composed through ``/tf_static`` and the frames on the way.

    ``edges`` maps ``(parent, child) -> T_parent_child`` (a ``TransformStamped`` maps child coordinates into
    the parent). Breadth-first search from ``target`` over edges in both directions (the reverse one inverted).
    Returns ``(4x4, [target, ..., source])``; raises ``KeyError`` when no chain exists.
    """
    graph = {}
    for (parent, child), T in edges.items():
        graph.setdefault(parent, []).append((child, T))
        graph.setdefault(child, []).append((parent, np.linalg.inv(T)))
    best = {target: (np.eye(4), [target])}
    queue = [target]
    while queue:
        node = queue.pop(0)
        if node == source:
            return best[node]
        T_t_node, path = best[node]
        for nxt, T_node_nxt in graph.get(node, []):
            if nxt not in best:
                best[nxt] = (T_t_node @ T_node_nxt, path + [nxt])
                queue.append(nxt)
    raise KeyError(source)


def _tf_edges(msg) -> dict:
    from scipy.spatial.transform import Rotation

    edges = {}
    for tr in msg.transforms:
        q, t = tr.transform.rotation, tr.transform.translation
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        T[:3, 3] = [t.x, t.y, t.z]
        edges[(str(tr.header.frame_id).lstrip("/"), str(tr.child_frame_id).lstrip("/"))] = T
    return edges


# --- conversion -----------------------------------------------------------------------------------------------

def _pair(lidar_stamps, cam_stamps: dict, max_offset_ns: int):
    """Nearest image per camera for each sweep -> ``(pairs [(sweep_i, {cam: (img_j, offset_ns)})], skipped)``."""
    pairs, skipped = [], {c: 0 for c in cam_stamps}
    sorted_cams = {c: (np.argsort(s, kind="stable"), np.sort(s)) for c, s in cam_stamps.items()}
    for i, t in enumerate(lidar_stamps):
        chosen = {}
        for cam, (order, st) in sorted_cams.items():
            if len(st) == 0:
                skipped[cam] += 1
                continue
            k = int(np.searchsorted(st, t))
            cands = [j for j in (k - 1, k) if 0 <= j < len(st)]
            j = min(cands, key=lambda j: abs(int(st[j]) - t))
            off = int(st[j]) - t
            if abs(off) <= max_offset_ns:
                chosen[cam] = (int(order[j]), off)
            else:
                skipped[cam] += 1
        if chosen:
            pairs.append((i, chosen))
    return pairs, skipped


@dataclass
class _Index:
    """What the index pass learns: stamps and stream ordinals of sweeps and images, intrinsics, frame ids, tf."""

    lidar_stamps: list
    lidar_ords: list
    img_stamps: dict
    img_ords: dict
    lidar_frame: str | None = None
    infos: dict = field(default_factory=dict)
    cam_frames: dict = field(default_factory=dict)
    edges: dict = field(default_factory=dict)


def _select_connections(reader, bag, lidar_topic, cams, fixed_K, use_tf) -> list:
    """Check that every topic exists with the right type; the connections both passes read."""
    topics = reader.topics

    def check(topic, types, what):
        info = topics.get(topic)
        if info is None:
            listed = ", ".join(f"{t} ({i.msgtype.split('/')[-1]})" for t, i in sorted(topics.items()))[:400]
            raise fail(f"{bag}: {topic}", f"{what} topic not in the bag (topics: {listed})")
        if info.msgtype not in types:
            raise fail(f"{bag}: {topic}", f"is {info.msgtype}, expected {' or '.join(types)} for the {what}")

    check(lidar_topic, (PC2,), "LiDAR")
    for c in cams:
        check(c.image_topic, (IMAGE, COMPRESSED), f"camera {c.name} image")
        if c.name not in fixed_K and c.info_topic not in topics:
            raise fail(f"{bag}: {c.info_topic}", f"no CameraInfo topic for camera {c.name}; record it or give the "
                                                 "intrinsics with --intrinsics FILE.yaml")
        if c.name not in fixed_K:
            check(c.info_topic, (INFO,), f"camera {c.name} CameraInfo")
    wanted = {lidar_topic} | {c.image_topic for c in cams} | {c.info_topic for c in cams if c.name not in fixed_K}
    if use_tf and TF_STATIC in topics:
        wanted.add(TF_STATIC)
    return [cn for cn in reader.connections if cn.topic in wanted]


def _index_pass(reader, bag, conns, lidar_topic, cams, fixed_K) -> _Index:
    """Pass 1: header stamps (no decode), the first CameraInfo per camera, frame ids, all of /tf_static."""
    ros2 = bag.suffix != ".bag"
    idx = _Index([], [], {c.name: [] for c in cams}, {c.name: [] for c in cams})
    by_image = {}
    for c in cams:
        by_image.setdefault(c.image_topic, []).append(c.name)
    info_of = {c.info_topic: c.name for c in cams if c.name not in fixed_K}
    with _bag_errors(f"{bag}: index pass"):
        for k, (cn, t, raw) in enumerate(reader.messages(connections=conns)):
            where = f"{bag}: {cn.topic}"
            if cn.topic == lidar_topic:
                idx.lidar_stamps.append(header_stamp(raw, ros2, t))
                idx.lidar_ords.append(k)
                if idx.lidar_frame is None:
                    with _bag_errors(where):
                        idx.lidar_frame = _frame_id(reader.deserialize(raw, cn.msgtype))
            for name in by_image.get(cn.topic, ()):
                idx.img_stamps[name].append(header_stamp(raw, ros2, t))
                idx.img_ords[name].append(k)
                if name not in idx.cam_frames:
                    with _bag_errors(where):
                        idx.cam_frames[name] = _frame_id(reader.deserialize(raw, cn.msgtype))
            name = info_of.get(cn.topic)
            if name is not None and name not in idx.infos:
                with _bag_errors(where):
                    msg = reader.deserialize(raw, cn.msgtype)
                idx.infos[name] = pc2.camera_info_to_intrinsics(msg, where)
                idx.cam_frames[name] = _frame_id(msg) or idx.cam_frames.get(name, "")
            if cn.topic == TF_STATIC:
                with _bag_errors(where):
                    idx.edges.update(_tf_edges(reader.deserialize(raw, cn.msgtype)))
    if not idx.lidar_stamps:
        raise fail(f"{bag}: {lidar_topic}", "no LiDAR message in the bag")
    for c in cams:
        if not idx.img_stamps[c.name]:
            raise fail(f"{bag}: {c.image_topic}", f"no image message for camera {c.name}")
        if c.name not in fixed_K and c.name not in idx.infos:
            raise fail(f"{bag}: {c.info_topic}", f"CameraInfo topic of camera {c.name} has no message; "
                                                 "give the intrinsics with --intrinsics FILE.yaml")
    return idx


def _initial_extrinsics(bag, cams, idx: _Index, fixed_T, initial) -> tuple[dict, dict]:
    """camera name -> ``T_cam_lidar`` and -> where it came from (the file, or the printed tf chain)."""
    extrinsic, chains = {}, {}
    where = f"{bag}: {TF_STATIC}"
    for c in cams:
        if fixed_T is not None:
            extrinsic[c.name], chains[c.name] = fixed_T[c.name], f"file {initial}"
            continue
        if not idx.edges:
            raise fail(where, f"no /tf_static transforms to place camera {c.name}; give --initial T.yaml")
        cam_frame = idx.cam_frames.get(c.name, "")
        try:
            T, path = tf_chain(idx.edges, cam_frame, idx.lidar_frame)
        except KeyError:
            frames = sorted({f for e in idx.edges for f in e})
            raise fail(where, f"no transform chain from LiDAR frame '{idx.lidar_frame}' to camera {c.name} frame "
                              f"'{cam_frame}' (frames: {frames}); give --initial T.yaml") from None
        extrinsic[c.name] = _matrix4(T, f"{where}: chain {' <- '.join(path)}")
        chains[c.name] = "tf_static " + " <- ".join(path)
    return extrinsic, chains


def _plan(bag, lidar_topic, idx: _Index, every, max_frames, max_offset_ms):
    """Pair sweeps and images -> ``(plan {ordinal: [(frame, camera or None)]}, rig frame entries, stats)``."""
    stamps = np.asarray(idx.lidar_stamps, dtype=np.int64)
    sweeps = np.argsort(stamps, kind="stable")[::every]
    pairs, skipped = _pair(stamps[sweeps].tolist(), {n: np.asarray(s, np.int64) for n, s in idx.img_stamps.items()},
                           int(max_offset_ms * 1e6))
    if not pairs:
        raise fail(f"{bag}: {lidar_topic}", f"no LiDAR sweep has an image within {max_offset_ms:g} ms on any camera "
                                            f"({len(sweeps)} sweeps; check the clocks or raise --max-offset-ms)")
    stats = {"sweeps": len(stamps), "sweeps_considered": len(sweeps), "sweeps_paired": len(pairs),
             "paired": {n: sum(n in chosen for _, chosen in pairs) for n in idx.img_stamps}, "skipped_pairs": skipped}
    plan, entries = {}, []
    t0 = int(stamps[int(sweeps[pairs[0][0]])])  # the first paired sweep: frame times count from it
    for f, (i, chosen) in enumerate(pairs[:max_frames] if max_frames else pairs):
        s = int(sweeps[i])
        stamp = int(stamps[s])
        plan.setdefault(idx.lidar_ords[s], []).append((f, None))
        for name, (j, _) in chosen.items():
            plan.setdefault(idx.img_ords[name][j], []).append((f, name))
        entries.append({"lidar": f"frames/{f:06d}.bin", "images": {},
                        "name": f"{stamp // 1_000_000_000}.{stamp % 1_000_000_000:09d}", "stamp_ns": stamp,
                        "time": (stamp - t0) / 1e9,  # s since the first frame: a drive (docs/data.md)
                        "offsets_ms": {n: round(off / 1e6, 3) for n, (_, off) in chosen.items()}})
    return plan, entries, stats


def _write_pass(reader, bag, conns, plan, entries, cameras, out: Path, progress, timed: set | None = None) -> tuple[str, float]:
    """Pass 2: decode and write the planned messages -> ``(intensity field type, largest raw intensity)``.
    Sweeps with per-point times (:data:`~robustcalib.data.pointcloud2.TIME_FIELDS`) are written with a ``t``
    column (s from the sweep's stamp, which is the frame's time); their frame numbers are added to ``timed``."""
    from tqdm import tqdm

    from robustcalib.data.io import write_bin, write_png

    type_code, top, todo = "f4", 0.0, len(plan)
    with tqdm(total=todo, desc=f"convert {bag.name}", disable=not progress, unit="msg") as bar, \
            _bag_errors(f"{bag}: write pass"):
        for k, (cn, _, raw) in enumerate(reader.messages(connections=conns)):
            if todo == 0:
                break
            if k not in plan:
                continue
            where = f"{bag}: {cn.topic}"
            with _bag_errors(where):
                msg = reader.deserialize(raw, cn.msgtype)
            for f, name in plan[k]:
                if name is None:
                    pts, type_code, times = pc2.pointcloud2_to_points(msg, where, with_time=True,
                                                                      stamp_s=entries[f]["stamp_ns"] / 1e9)
                    top = max(top, float(pts[:, 3].max()))
                    if times is None:
                        write_bin(out / entries[f]["lidar"], pts)
                    else:
                        write_bin(out / entries[f]["lidar"], np.c_[pts, times], columns=5)
                        if timed is not None:
                            timed.add(f)
                    continue
                if cn.msgtype == COMPRESSED:
                    img, suffix = pc2.compressed_to_rgb(msg, where)
                else:
                    img, suffix = pc2.image_to_rgb(msg, where), ".png"
                cam = cameras[name]
                if img.shape[:2] != cam.image_size:
                    raise fail(where, f"image is {img.shape[1]}x{img.shape[0]} but camera {name}'s intrinsics are "
                                      f"for {cam.width}x{cam.height}")
                rel = f"frames/{f:06d}_{name}{suffix}"
                if cn.msgtype == IMAGE:
                    write_png(out / rel, img)
                else:  # keep the recorded JPEG/PNG bytes: no second compression
                    (out / rel).write_bytes(np.asarray(msg.data, dtype=np.uint8).tobytes())
                entries[f]["images"][name] = rel
            todo -= 1
            bar.update(1)
    if todo:
        raise fail(f"{bag}: write pass", f"{todo} indexed messages were not found again (bag changed?)")
    return type_code, top


def convert_rosbag(bag, dst, lidar_topic: str, cameras, initial=None, intrinsics=None, max_offset_ms: float = 20.0,
                   every: int = 1, max_frames: int | None = None, intensity_scale: float | None = None,
                   progress: bool = True, log=print) -> Path:
    """Write ``dst/rig.yaml`` from a ROS bag (see the module docstring); returns its path.

    Args:
        bag: ``.bag`` file, ROS 2 bag folder, ``.mcap`` or ``.db3`` file.
        dst: output folder; must not exist (or be empty).
        lidar_topic: ``sensor_msgs/PointCloud2`` topic.
        cameras: :class:`CameraTopic` or ``"NAME=IMAGE_TOPIC[:CAMERA_INFO_TOPIC]"`` strings.
        initial: ``--initial`` file (:func:`read_initial`); ``None``: the ``/tf_static`` chain.
        intrinsics: ``--intrinsics`` files (:func:`read_intrinsics`), used instead of ``CameraInfo``.
        max_offset_ms: largest |image stamp - sweep stamp| for a pair.
        every: use every N-th sweep; max_frames: stop after N frames.
        intensity_scale: override of the detected ``lidar.intensity_scale``.
        log: where the summary lines go (``print``; ``None`` for silence).

    The rig.yaml also holds, as metadata: ``source`` (bag, topics, frame ids), ``initial_extrinsic`` (the tf
    chain or file per camera), ``intensity`` (field type, largest raw value, scale and whether it was detected),
    ``pairing`` (counts, skipped pairs per camera, |offset| median and max) and per frame ``stamp_ns`` and
    ``offsets_ms`` (image stamp - sweep stamp per camera).
    """
    from robustcalib.data.frame import Camera
    from robustcalib.data.rig import read_rig, write_rig

    log = log or (lambda *a: None)
    bag, dst = Path(bag), Path(dst)
    cams = [c if isinstance(c, CameraTopic) else CameraTopic.parse(c) for c in cameras]
    names = [c.name for c in cams]
    if not cams or len(set(names)) != len(names):
        raise fail(bag, f"give one --camera-topic NAME=IMAGE_TOPIC[:CAMERA_INFO_TOPIC] per camera, unique names (got {names})")
    if every < 1 or (max_frames is not None and max_frames < 1) or not max_offset_ms > 0:
        raise fail(bag, f"--every ({every}) and --max-frames ({max_frames}) must be >= 1, --max-offset-ms > 0")
    if intensity_scale is not None and not (np.isfinite(intensity_scale) and intensity_scale > 0):
        raise fail(bag, f"--intensity-scale must be a positive number, got {intensity_scale}")
    if dst.exists() and (not dst.is_dir() or any(dst.iterdir())):
        raise fail(dst, "already exists and is not empty; convert writes a new folder (never overwrites)")
    fixed_K = read_intrinsics(intrinsics, names, {c.name: c.image_topic for c in cams})
    fixed_T = read_initial(initial, names) if initial else None

    reader = open_bag(bag)
    try:
        conns = _select_connections(reader, bag, lidar_topic, cams, fixed_K, use_tf=fixed_T is None)
        idx = _index_pass(reader, bag, conns, lidar_topic, cams, fixed_K)
        extrinsic, chains = _initial_extrinsics(bag, cams, idx, fixed_T, initial)
        intr = {**idx.infos, **fixed_K}
        cameras = {c.name: camera_from_intrinsics(c.name, intr[c.name], extrinsic[c.name]) for c in cams}
        plan, entries, stats = _plan(bag, lidar_topic, idx, every, max_frames, max_offset_ms)
        dst.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{dst.name}.tmp-", dir=dst.parent))  # beside dst: rename is atomic
        try:
            (tmp / "frames").mkdir()
            timed = set()
            type_code, top = _write_pass(reader, bag, conns, plan, entries, cameras, tmp, progress, timed)
            scale = intensity_scale if intensity_scale is not None else pc2.intensity_scale_for(type_code, top)
            offsets = {n: [abs(e["offsets_ms"][n]) for e in entries if n in e["offsets_ms"]] for n in names}
            stats["abs_offset_ms"] = {n: {"median": float(np.median(v)) if v else None,
                                          "max": float(np.max(v)) if v else None} for n, v in offsets.items()}
            extra = {
                "source": {"format": "rosbag", "path": str(bag.resolve()), "lidar_topic": lidar_topic,
                           "lidar_frame": idx.lidar_frame,
                           "cameras": {c.name: {"image_topic": c.image_topic,
                                                "camera_info_topic": None if c.name in fixed_K else c.info_topic,
                                                "frame_id": idx.cam_frames.get(c.name, "")} for c in cams}},
                "initial_extrinsic": chains,
                "intensity": {"field_type": type_code, "max_raw": top, "scale": float(scale),
                              "scale_from": "--intensity-scale" if intensity_scale is not None else "detected"},
                "pairing": {"max_offset_ms": float(max_offset_ms), "every": int(every), "frames": len(entries),
                            **stats},
            }
            if timed and len(timed) != len(entries):
                raise fail(f"{bag}: {lidar_topic}", f"{len(timed)} of {len(entries)} sweeps have per-point times")
            write_rig(tmp, cameras, entries, intensity_scale=scale, extra=extra,
                      fields=["x", "y", "z", "intensity", "t"] if timed else None)
            read_rig(tmp)  # the written rig must load
            if dst.exists():
                dst.rmdir()  # empty (checked above)
            tmp.rename(dst)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    finally:
        reader.close()
    for c in cams:
        o = stats["abs_offset_ms"][c.name]
        fmt = "-" if o["median"] is None else f"median {o['median']:.1f} ms, max {o['max']:.1f} ms"
        log(f"camera {c.name}: initial T_cam_lidar from {chains[c.name]}")
        log(f"camera {c.name}: {stats['paired'][c.name]} of {stats['sweeps_considered']} sweeps paired, "
            f"{stats['skipped_pairs'][c.name]} skipped (> {max_offset_ms:g} ms); |offset| in the frames written: {fmt}")
    log(f"lidar: {len(entries)} frames written ({stats['sweeps_paired']} paired sweeps of {stats['sweeps']}, every "
        f"{every}{f', --max-frames {max_frames}' if max_frames else ''}); intensity field {type_code}, max {top:g} "
        f"-> intensity_scale {scale:g} ({extra['intensity']['scale_from']})")
    return dst / "rig.yaml"
