"""Ego motion of a drive from its LiDAR alone (LiDAR odometry), for frames that carry no ``ego_pose``.

Why: the sequence pipeline must know how far the ego moved between frames. Frames from one standing place are
one view seen many times, and held-back frames that repeat the fitted ones confirm whatever the fit found
(docs/methods.md, "Independent views"); a spinning LiDAR's skew is undone only with the ego motion
(:mod:`robustcalib.data.deskew`). Most drives (a raw KITTI folder, a ROS bag without odometry) have no poses.

How: KISS-ICP (Vizzo et al., RA-L 2023; the ``kiss-icp`` package), point-to-point ICP against a local voxel map
with an adaptive threshold and a constant-velocity prediction: a well-kept LiDAR odometry that needs no tuning
per sensor. Poses are ``world <- LiDAR`` at each frame's reference time, ``world`` being the first frame's
LiDAR frame.

Accuracy needed here is modest (views 1 m apart, a twist over 0.1 s): odometry drift over a drive does not
matter, a frame-to-frame error of centimetres does not either.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robustcalib.errors import fail

#: Ranges used by the odometry (m): beyond 100 m a 64-beam scan is sparse; under 1 m are the ego's own returns.
MAX_RANGE, MIN_RANGE = 100.0, 1.0


class LidarOdometry:
    """Incremental LiDAR odometry: :meth:`update` each scan in time order, get its pose.

    Scans are registered as they are: a sweep that is not motion-compensated is skewed alike in consecutive
    scans at a steady speed, so their relative poses stay accurate (tests/test_odometry.py: within 2 cm at 12 m/s).

    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> walls = np.concatenate([np.c_[rng.uniform(-20, 20, 4000), np.full(4000, s * 8.0), rng.uniform(-2, 3, 4000)]
    ...                         for s in (-1, 1)] + [np.c_[np.full(2000, 25.0), rng.uniform(-8, 8, 2000),
    ...                                                    rng.uniform(-2, 3, 2000)]])
    >>> odo = LidarOdometry()
    >>> poses = [odo.update(walls - [0.5 * k, 0, 0]) for k in range(4)]  # the ego drives 0.5 m a frame
    >>> np.round(poses[-1][:3, 3], 1).tolist()
    [1.5, 0.0, 0.0]
    """

    def __init__(self):
        from kiss_icp.config import KISSConfig
        from kiss_icp.kiss_icp import KissICP

        config = KISSConfig()
        config.data.max_range, config.data.min_range = MAX_RANGE, MIN_RANGE
        config.data.deskew = False  # see the class doc; its deskew also takes a sweep to last one frame interval
        config.mapping.voxel_size = MAX_RANGE / 100.0  # KISS-ICP's own default rule
        config.registration.max_num_threads = 1  # deterministic, and the callers run one process per core
        self._icp = KissICP(config)

    def update(self, points: np.ndarray) -> np.ndarray:
        """Register the next scan ``points (N, >= 3)`` (LiDAR frame); returns its ``(4, 4)`` world <- LiDAR pose."""
        pts = np.asarray(points)
        if pts.ndim != 2 or pts.shape[1] < 3 or len(pts) == 0:
            raise fail("lidar odometry", f"a scan must be a non-empty (N, >= 3) array, got shape {pts.shape}")
        xyz = np.ascontiguousarray(pts[:, :3], dtype=np.float64)
        xyz = xyz[np.isfinite(xyz).all(1)]
        self._icp.register_frame(xyz, np.zeros(len(xyz)))  # per-point stamps: unused without KISS-ICP's deskew
        return np.array(self._icp.last_pose, dtype=np.float64)


def lidar_odometry(scans) -> np.ndarray:
    """``(F, 4, 4)`` world <- LiDAR poses of ``scans`` (an iterable of ``(N, >= 3)`` arrays in time order; see
    :class:`LidarOdometry`)."""
    odo = LidarOdometry()
    poses = [odo.update(s) for s in scans]
    if not poses:
        raise fail("lidar odometry", "no scans")
    return np.stack(poses)


class EgoMotion:
    """Each frame's world <- LiDAR pose along a drive read in time order: the frame's own ``ego_pose`` when the
    data has one, else LiDAR odometry (:class:`LidarOdometry`, over every frame given, in order) when the frame
    has a time (``extras["time"]``: it belongs to a drive), else ``None`` (frames that may be unrelated scenes:
    odometry between them would be meaningless). Poses are cached by frame name, so the cameras of one rig share
    one odometry.

    ``source``: ``"ego_pose"`` (from the data), :data:`ODOMETRY` or ``"none"``, set by the first frame; a drive
    whose frames mix them is an error (their world frames differ).
    """

    ODOMETRY = "lidar odometry (KISS-ICP)"

    def __init__(self):
        self.source, self._odo, self._cache = None, None, {}

    def pose(self, frame) -> np.ndarray | None:
        """``(4, 4)`` world <- LiDAR pose of ``frame`` (a :class:`~robustcalib.data.frame.Frame`), or ``None``."""
        if frame.name in self._cache:
            return self._cache[frame.name]
        time = frame.extras.get("time")
        own = "ego_pose" if frame.ego_pose is not None else self.ODOMETRY if time is not None else "none"
        if self.source is None:
            self.source = own
        elif own != self.source:
            raise fail(f"frame {frame.name}", f"its ego motion comes from {own!r}, the frames before it from "
                                              f"{self.source!r}: the drive's ego motion cannot be followed")
        T = None
        if own == "ego_pose":
            T = np.asarray(frame.ego_pose, dtype=np.float64)
        elif own == self.ODOMETRY:
            self._odo = self._odo or LidarOdometry()
            T = self._odo.update(frame.points)
        self._cache[frame.name] = T
        return T


def add_ego_motion(rig, sweep_s: float | None = None, progress: bool = True):
    """Give every frame of a rig (``rig.yaml`` or its folder) an ``ego_pose`` from LiDAR odometry, and with
    ``sweep_s`` set ``lidar.sweep_s``, so that the loader deskews the frames (:mod:`robustcalib.data.deskew`).
    Rewrites ``rig.yaml`` in place and returns its path; records what was done under ``ego_motion``.

    Every frame needs a ``time`` (``convert`` writes it for KITTI raw and ROS bags); frames that already have an
    ``ego_pose`` are refused (the data's own poses are better than odometry), and so is a rig that already
    asks for deskewing.
    """
    import yaml
    from tqdm import tqdm

    from robustcalib.data.io import read_yaml_mapping
    from robustcalib.data.rig import RIG_FILE, read_rig

    path = Path(rig)
    path = path / RIG_FILE if path.is_dir() else path
    doc = read_yaml_mapping(path, "rig file", "must be a mapping with keys lidar, cameras, frames")
    if (doc.get("lidar") or {}).get("sweep_s") is not None:
        raise fail(f"{path}: lidar.sweep_s", "is already set: its frames' ego poses are the data's, not odometry's")
    frames = doc.get("frames") or []
    for i, fr in enumerate(frames):
        if isinstance(fr, dict) and fr.get("ego_pose") is not None:
            raise fail(f"{path}: frames[{i}]", "already has an ego_pose (the data's own): odometry is not needed")
        if not isinstance(fr, dict) or fr.get("time") is None:
            raise fail(f"{path}: frames[{i}]", "has no time: LiDAR odometry follows a drive in time order")
    if sweep_s is not None and not 0 < sweep_s <= 1:
        raise fail(f"{path}: sweep_s", f"must be a number of seconds in (0, 1], got {sweep_s}")
    source = read_rig(path)  # validates the rig, its files and that the times are numbers
    times = [float(fr["time"]) for fr in frames]
    if any(b <= a for a, b in zip(times, times[1:])):
        raise fail(f"{path}: frames", "times must increase (frames in time order)")
    odo = LidarOdometry()
    for i in tqdm(range(len(source)), desc="lidar odometry", disable=not progress):
        frames[i]["ego_pose"] = odo.update(source[i].points).tolist()
    if sweep_s is not None:
        doc.setdefault("lidar", {})["sweep_s"] = float(sweep_s)
    doc["ego_motion"] = {"ego_pose": EgoMotion.ODOMETRY, "world": "the first frame's LiDAR frame"}
    tmp = path.with_suffix(".yaml.tmp")
    tmp.write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=200))
    tmp.replace(path)
    read_rig(path)  # the rewritten rig must load (deskewing, when sweep_s is set)
    return path
