"""The project's own rig format (``rig.yaml``): any LiDAR with any number of cameras.

::

    lidar: {intensity_scale: 1.0}          # raw intensity x scale -> [0, 1]; optional point_size (default 4)
    cameras:
      cam_front:
        width: 1242
        height: 375
        K: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
        distortion: [k1, k2, p1, p2, k3]    # OpenCV; omit or [] for none
        model: pinhole                      # optional: pinhole (default), fisheye (distortion k1..k4) or mei
                                            # (xi: 1.2, distortion radtan k1 k2 p1 p2)
        T_cam_lidar: [[...], [...], [...], [0, 0, 0, 1]]   # LiDAR -> camera, 4x4
    frames:
      - lidar: frames/000000.bin            # .bin (float32 x point_size), .npy (N x 4), .pcd
        images: {cam_front: frames/000000_cam_front.png}   # paths relative to rig.yaml
        ego_pose: [[...]]                   # optional: world <- LiDAR 4x4
        time: 12.30                         # optional: seconds (the camera's time)
        name: "..."                         # optional: id used in reports

Optional keys: ``lidar.fields`` (names of the ``.bin`` / ``.npy`` columns, default ``[x, y, z, intensity]``; a
column ``t`` is each point's time in seconds relative to the frame's ``time``, and the frames are then deskewed
with those times when every frame has ``ego_pose`` and ``time``, unless ``lidar.deskew: false``: points already
motion-compensated by the driver), ``lidar.point_size`` (float32 values per point in ``.bin``; 4, or ``len(fields)``),
``lidar.sweep_s`` (seconds per
revolution of a spinning LiDAR whose points are *not* motion-compensated: the frames are then deskewed with
their ``ego_pose`` and ``time``, :class:`robustcalib.data.deskew.DeskewSource`, and every frame needs both), per
frame ``ego_pose``, ``time`` and ``name``; any other top-level key (e.g. ``source``) is kept as metadata in
:attr:`RigSource.extra`.
A frame may list images for only some cameras. Every field is validated with a one-line error naming
``rig.yaml`` and the key.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

import numpy as np
import yaml

from robustcalib.data.frame import Camera
from robustcalib.data.io import FileFrameSource, read_yaml_mapping, write_bin, write_png
from robustcalib.errors import fail
from robustcalib.geometry.transforms import check_rigid

RIG_FILE = "rig.yaml"


class RigSource(FileFrameSource):
    """Frames of a ``rig.yaml`` (see the module docstring). ``extra`` holds unknown top-level keys."""

    def __init__(self, path: Path, records, cameras: dict, point_size, intensity_scale, extra, nonfinite,
                 fields=None):
        super().__init__(records, list(cameras), point_size, intensity_scale, nonfinite, where=str(path),
                         fields=fields)
        self.path, self.extra, self._cameras = path, extra, cameras

    @property
    def cameras(self) -> dict:
        return dict(self._cameras)


def _matrix(value, shape, where):
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise fail(where, f"must be a numeric {shape[0]}x{shape[1]} matrix") from None
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise fail(where, f"must be a finite {shape[0]}x{shape[1]} matrix, got {value!r}"[:300])
    return arr


CAMERA_KEYS = ("width", "height", "K", "T_cam_lidar", "distortion", "model", "xi")
LIDAR_KEYS = ("intensity_scale", "point_size", "sweep_s", "fields", "deskew")


def _unknown_keys(where: str, spec: dict, known) -> None:
    """One-line error naming the first key of ``spec`` that is not in ``known`` (a typo must not be ignored)."""
    unknown = [str(k) for k in spec if k not in known]
    if unknown:
        raise fail(f"{where}.{unknown[0]}", f"unknown key (known: {', '.join(known)})")


def _parse_camera(rig: Path, name: str, spec) -> Camera:
    key = f"{rig}: cameras.{name}"
    if not isinstance(spec, dict):
        raise fail(key, "must be a mapping with width, height, K, T_cam_lidar")
    _unknown_keys(key, spec, CAMERA_KEYS)
    model = spec.get("model", "pinhole")
    if model not in ("pinhole", "fisheye", "mei"):
        raise fail(f"{key}.model", f"must be pinhole, fisheye or mei, got {model!r}")
    xi = spec.get("xi", 0.0)
    if (model == "mei") != ("xi" in spec):
        raise fail(f"{key}.xi", "a mei camera needs xi (and only a mei camera has one)")
    if not isinstance(xi, (int, float)) or isinstance(xi, bool) or not np.isfinite(xi) or xi < 0:
        raise fail(f"{key}.xi", f"must be a number >= 0, got {xi!r}")
    for k in ("width", "height", "K", "T_cam_lidar"):
        if k not in spec:
            raise fail(key, f"missing key '{k}'")
    for k in ("width", "height"):
        if not isinstance(spec[k], int) or isinstance(spec[k], bool) or spec[k] <= 0:
            raise fail(f"{key}.{k}", f"must be a positive integer, got {spec[k]!r}")
    K = _matrix(spec["K"], (3, 3), f"{key}.K")
    dist = spec.get("distortion") or []
    try:
        dist = np.asarray(dist, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise fail(f"{key}.distortion", "must be a list of numbers") from None
    sizes, want = {"pinhole": ((0, 4, 5), "[] or OpenCV [k1, k2, p1, p2(, k3)]"),
                   "fisheye": ((0, 4), "OpenCV fisheye [k1, k2, k3, k4]"),
                   "mei": ((0, 4), "[] or radtan [k1, k2, p1, p2]")}[model]
    if dist.size not in sizes:
        raise fail(f"{key}.distortion", f"must be {want} for a {model} camera, got {dist.size} values")
    T = check_rigid(_matrix(spec["T_cam_lidar"], (4, 4), f"{key}.T_cam_lidar"), f"{key}.T_cam_lidar")
    try:
        return Camera(name, spec["width"], spec["height"], K, T, dist, model=model, xi=float(xi))
    except ValueError as exc:
        raise fail(key, str(exc)) from None


def read_rig(path_or_dir, nonfinite: str = "drop", check_files: bool = True):
    """Parse and validate ``rig.yaml`` (or a folder holding one) -> a lazily loading :class:`RigSource` (inside a
    :class:`~robustcalib.data.deskew.DeskewSource` when ``lidar.sweep_s`` asks for motion compensation).

    Checks every key, every calibration (rigid ``T_cam_lidar``, positive focal lengths, distortion size),
    camera names used by frames and, with ``check_files``, that every referenced file exists.
    """
    path = Path(path_or_dir)
    if path.is_dir():
        path = path / RIG_FILE
    doc = read_yaml_mapping(path, "rig file", "must be a mapping with keys lidar, cameras, frames")
    lidar = doc.get("lidar") or {}
    if not isinstance(lidar, dict):
        raise fail(f"{path}: lidar", "must be a mapping, e.g. {intensity_scale: 1.0}")
    _unknown_keys(f"{path}: lidar", lidar, LIDAR_KEYS)
    scale = lidar.get("intensity_scale", 1.0)
    if not isinstance(scale, (int, float)) or isinstance(scale, bool) or not np.isfinite(scale) or scale <= 0:
        raise fail(f"{path}: lidar.intensity_scale", f"must be a positive number, got {scale!r}")
    fields = lidar.get("fields")
    if fields is not None:
        if (not isinstance(fields, list) or not all(isinstance(f, str) for f in fields)
                or len(set(fields)) != len(fields) or not {"x", "y", "z", "intensity"} <= set(fields)):
            raise fail(f"{path}: lidar.fields", f"must list distinct column names including x, y, z, intensity "
                                                f"(and t for per-point time), got {fields!r}"[:300])
    point_size = lidar.get("point_size", len(fields) if fields else 4)
    if not isinstance(point_size, int) or point_size < 4:
        raise fail(f"{path}: lidar.point_size", f"must be an integer >= 4, got {point_size!r}")
    if fields and len(fields) > point_size:
        raise fail(f"{path}: lidar.fields", f"names {len(fields)} columns but lidar.point_size is {point_size}")
    sweep_s = lidar.get("sweep_s")
    if sweep_s is not None and (not isinstance(sweep_s, (int, float)) or isinstance(sweep_s, bool)
                                or not 0 < sweep_s <= 1):
        raise fail(f"{path}: lidar.sweep_s", f"must be a number of seconds in (0, 1], got {sweep_s!r}")
    cams = doc.get("cameras")
    if not isinstance(cams, dict) or not cams:
        raise fail(f"{path}: cameras", "must be a non-empty mapping of camera name -> calibration")
    cameras = {str(n): _parse_camera(path, str(n), s) for n, s in cams.items()}
    frames = doc.get("frames")
    if not isinstance(frames, list) or not frames:
        raise fail(f"{path}: frames", "must be a non-empty list of {lidar: ..., images: {...}}")
    root = path.parent
    records = []
    for i, fr in enumerate(frames):
        key = f"{path}: frames[{i}]"
        if not isinstance(fr, dict) or not isinstance(fr.get("lidar"), str):
            raise fail(key, "must be a mapping with a 'lidar' file path")
        images = fr.get("images") or {}
        if not isinstance(images, dict):
            raise fail(f"{key}.images", "must be a mapping camera name -> image path")
        for cam in images:
            if cam not in cameras:
                raise fail(f"{key}.images", f"unknown camera '{cam}' (cameras: {sorted(cameras)})")
        rec = {"lidar": root / fr["lidar"], "images": {c: root / p for c, p in images.items()},
               "cameras": cameras, "name": str(fr.get("name", fr["lidar"]))}
        if fr.get("ego_pose") is not None:
            rec["ego_pose"] = check_rigid(_matrix(fr["ego_pose"], (4, 4), f"{key}.ego_pose"), f"{key}.ego_pose")
        if fr.get("time") is not None:
            t = fr["time"]
            if not isinstance(t, (int, float)) or isinstance(t, bool) or not np.isfinite(t):
                raise fail(f"{key}.time", f"must be a number of seconds, got {t!r}")
            rec["extras"] = {"time": float(t)}
        if sweep_s is not None and ("ego_pose" not in rec or "extras" not in rec):
            raise fail(key, "lidar.sweep_s asks for motion compensation: every frame needs ego_pose and time")
        if check_files:
            for f in [rec["lidar"], *rec["images"].values()]:
                if not f.is_file():
                    raise fail(key, f"file not found: {f}")
        records.append(rec)
    extra = {k: v for k, v in doc.items() if k not in ("lidar", "cameras", "frames")}
    source = RigSource(path, records, cameras, point_size, float(scale), extra, nonfinite, fields)
    deskew = lidar.get("deskew", True)
    if not isinstance(deskew, bool) or (not deskew and sweep_s is not None):
        raise fail(f"{path}: lidar.deskew", f"must be true or false (false: the driver already motion-compensates; "
                                            f"then no sweep_s), got {deskew!r}")
    explicit = sweep_s is not None  # per-point times without poses: kept (Frame.extras), nothing to deskew with
    if not deskew or (not explicit and not _has_point_times(records, fields)):
        return source
    times = [r["extras"]["time"] if "extras" in r else None for r in records]
    usable = (all("ego_pose" in r for r in records) and None not in times and len(records) >= 2
              and all(b > a for a, b in zip(times, times[1:])))
    if not usable:
        if not explicit:
            return source  # a PCD with a time field but no poses: nothing to compensate with
        raise fail(f"{path}: frames", "lidar.sweep_s asks for motion compensation: it needs at least two frames, "
                                      "each with ego_pose and time, with increasing time")
    from robustcalib.data.deskew import DeskewSource

    return DeskewSource(source, None if sweep_s is None else float(sweep_s),
                        poses_times=[(r["ego_pose"], r["extras"]["time"]) for r in records])


def _has_point_times(records: list, fields) -> bool:
    """Whether the frames' points carry their own times: a ``t`` column in ``lidar.fields``, or a time field in the
    first frame's PCD file (its header only)."""
    if fields and "t" in fields:
        return True
    first = records[0]["lidar"] if records else None
    if first is None or first.suffix.lower() != ".pcd" or not first.is_file():
        return False
    from robustcalib.data.pointcloud2 import TIME_FIELDS

    with open(first, "rb") as f:
        head = f.read(4096).decode("ascii", "replace")
    line = next((ln for ln in head.splitlines() if ln.upper().startswith("FIELDS")), "")
    return any(n in TIME_FIELDS for n in line.split()[1:])


def camera_to_yaml(cam: Camera) -> dict:
    """A :class:`Camera` as the ``cameras.<name>`` mapping of rig.yaml."""
    out = {"width": int(cam.width), "height": int(cam.height), "K": np.asarray(cam.K).tolist()}
    if cam.model != "pinhole":
        out["model"] = cam.model
    if cam.model == "mei":
        out["xi"] = float(cam.xi)
    out.update({"distortion": np.asarray(cam.distortion).tolist(), "T_cam_lidar": np.asarray(cam.T_cam_lidar).tolist()})
    return out


def write_rig(out_dir, cameras: dict, frames: list, intensity_scale: float = 1.0, extra: dict | None = None,
              point_size: int = 4, fields=None) -> Path:
    """Write ``out_dir/rig.yaml``; ``frames`` are dicts ``{"lidar": rel_path, "images": {cam: rel_path}}``
    (plus optional ``ego_pose``, ``name``), paths relative to ``out_dir``; ``fields``: ``lidar.fields`` (e.g. with a
    per-point time ``t``). Returns the rig.yaml path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    lidar = {"intensity_scale": float(intensity_scale)}
    if point_size != 4 and not (fields and len(fields) == point_size):
        lidar["point_size"] = int(point_size)
    if fields:
        lidar["fields"] = list(fields)
    doc = {"lidar": lidar, "cameras": {n: camera_to_yaml(c) for n, c in cameras.items()}, "frames": []}
    for fr in frames:
        out = {"lidar": str(fr["lidar"]), "images": {c: str(p) for c, p in fr.get("images", {}).items()}}
        for k, v in fr.items():
            if k not in out:
                out[k] = np.asarray(v).tolist() if isinstance(v, np.ndarray) else v
        doc["frames"].append(out)
    doc.update(extra or {})
    path = out_dir / RIG_FILE
    tmp = path.with_suffix(".yaml.tmp")
    tmp.write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=200))
    tmp.replace(path)
    return path


def _same_camera(a: Camera, b: Camera) -> bool:
    return (a.image_size == b.image_size and np.allclose(a.K, b.K) and np.allclose(a.T_cam_lidar, b.T_cam_lidar)
            and a.model == b.model and a.xi == b.xi
            and a.distortion.shape == b.distortion.shape and np.allclose(a.distortion, b.distortion))


def write_rig_dataset(out_dir, frames: Iterable, cameras: dict | None = None) -> Path:
    """Write in-memory frames as a rig: ``frames/NNNNNN.bin`` (float32 x 4, intensity already in [0, 1]),
    ``frames/NNNNNN_<cam>.png`` and ``rig.yaml`` (with each frame's ``ego_pose`` and ``extras["time"]`` when it
    has them).

    Args:
        out_dir: output folder (created).
        frames: iterable of :class:`~robustcalib.data.frame.Frame`, all with the same calibrations.
        cameras: camera name -> :class:`Camera`; default: the first frame's.

    Returns:
        Path of the written ``rig.yaml``.
    """
    out_dir = Path(out_dir)
    entries = []
    for i, frame in enumerate(frames):
        frame.check()
        if cameras is None:
            cameras = dict(frame.cameras)
        for name, img in frame.images.items():
            if name not in cameras:
                raise fail(frame.name, f"image for camera '{name}' not in the rig's cameras {sorted(cameras)}")
            if not _same_camera(frame.cameras[name], cameras[name]):
                raise fail(frame.name, f"calibration of camera {name} differs from the rig's; write one rig per calibration")
        stem = f"frames/{i:06d}"
        write_bin(out_dir / f"{stem}.bin", frame.points)
        entry = {"lidar": f"{stem}.bin", "images": {}}
        for name, img in frame.images.items():
            write_png(out_dir / f"{stem}_{name}.png", img)
            entry["images"][name] = f"{stem}_{name}.png"
        if frame.ego_pose is not None:
            entry["ego_pose"] = np.asarray(frame.ego_pose, dtype=np.float64).tolist()
        if frame.extras.get("time") is not None:
            entry["time"] = float(frame.extras["time"])
        entry["name"] = str(frame.name)
        entries.append(entry)
    if not entries:
        raise fail(out_dir, "no frames to write")
    return write_rig(out_dir, cameras, entries)


def write_rig_with_extrinsics(src_rig, out_dir, extrinsics: dict) -> Path:
    """Write ``out_dir/rig.yaml``: the rig ``src_rig`` with the ``T_cam_lidar`` of the cameras named in
    ``extrinsics`` (camera name -> 4x4) replaced; the same frames, their paths rewritten relative to
    ``out_dir`` (no frame file is copied); every other key kept. Used by ``robustcalib demo`` to write a
    decalibrated copy of a rig. Returns the new rig.yaml path.
    """
    import os

    src_rig = Path(src_rig)
    if src_rig.is_dir():
        src_rig = src_rig / RIG_FILE
    if not src_rig.is_file():
        raise fail(src_rig, "rig file not found")
    doc = yaml.safe_load(src_rig.read_text())
    unknown = sorted(set(extrinsics) - set(doc.get("cameras") or {}))
    if unknown:
        raise fail(src_rig, f"no camera {unknown[0]!r} to replace (cameras: {sorted(doc.get('cameras') or {})})")
    for name, T in extrinsics.items():
        doc["cameras"][name]["T_cam_lidar"] = check_rigid(T, f"new T_cam_lidar of {name}").tolist()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rel = Path(os.path.relpath(src_rig.parent.resolve(), out_dir.resolve()))
    for frame in doc.get("frames") or []:
        frame["lidar"] = str(rel / frame["lidar"])
        frame["images"] = {c: str(rel / p) for c, p in (frame.get("images") or {}).items()}
    path = out_dir / RIG_FILE
    path.write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=200))
    return path
