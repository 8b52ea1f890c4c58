"""Motion compensation ("deskew") of a spinning LiDAR's sweep with the ego motion between frames.

A spinning LiDAR that is not motion-compensated (KITTI raw, many ROS drivers) returns each column of points in
the sensor frame of the moment it fired, while the camera saw the scene at one instant. A joint fit over frames
takes that skew for an extrinsic (docs/methods.md, "What the held-back test cannot see"). With each frame's
``ego_pose`` (world <- LiDAR at the frame's reference time) and time, the ego's motion is known, and each point
can be moved into the sensor frame of the reference time.

Conventions (Velodyne's and the simulator's, ``robustcalib.sim.lidar``): LiDAR frame x forward, y left, z up;
the sweep starts behind the sensor (azimuth +180 deg), turns clockwise seen from above (azimuth decreasing) and
takes ``sweep_s`` seconds; the reference time is when it faces forward (azimuth 0, mid-sweep), when KITTI's
camera fires. The motion over a sweep is taken as one constant body twist (first order in the sweep time:
over 0.1 s at 15 m/s and 30 deg/s the neglected term is under a millimetre).

Points with their own time (``Frame.extras["point_time"]``, s relative to the frame's time: a ``t`` column or a
driver's time field, :func:`robustcalib.data.io.read_points_times`) are deskewed with those times, whatever the
mounting or the driver's stamping; the azimuth model above is only the fallback for points without times.

>>> import numpy as np
>>> pts = np.array([[-10.0, 0.0, 0.0, 0.5], [10.0, 0.0, 0.0, 0.5]], np.float32)  # behind, ahead
>>> point_times(pts, 0.1).round(3).tolist()   # fired first (-0.05 s) and at the reference time
[-0.05, 0.0]
>>> deskew_points(pts, omega=np.zeros(3), v=np.array([10.0, 0, 0]), sweep_s=0.1)[:, 0].round(3).tolist()
[-10.5, 10.0]
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from robustcalib.errors import fail
from robustcalib.geometry.transforms import invert_np


def point_times(points: np.ndarray, sweep_s: float) -> np.ndarray:
    """``(N,)`` firing time of each point relative to the reference time (s, in ``[-sweep_s/2, sweep_s/2)``),
    from its azimuth in the sensor frame (module conventions); ``points`` ``(N, >= 3)``."""
    az = np.degrees(np.arctan2(points[:, 1].astype(np.float64), points[:, 0].astype(np.float64)))
    return ((((180.0 - az) % 360.0) / 360.0) - 0.5) * float(sweep_s)


def body_twist(T_ref: np.ndarray, T_a: np.ndarray, T_b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Constant body twist ``(omega rad/s, v m/s)``, in the sensor frame of world <- LiDAR pose ``T_ref``, of the
    motion from pose ``T_a`` to pose ``T_b``, ``dt`` seconds apart (``dt`` > 0; ``T_ref`` is one of them at the
    ends of a sequence, the pose between them otherwise: a central difference)."""
    if not dt > 0:
        raise fail("deskew", f"frame times must increase, got a step of {dt} s")
    inv = invert_np(np.asarray(T_ref, np.float64))
    Da, Db = inv @ np.asarray(T_a, np.float64), inv @ np.asarray(T_b, np.float64)
    rot = lambda D: Rotation.from_matrix(D[:3, :3]).as_rotvec()  # noqa: E731
    return (rot(Db) - rot(Da)) / dt, (Db[:3, 3] - Da[:3, 3]) / dt


def deskew_points(points: np.ndarray, omega: np.ndarray, v: np.ndarray, sweep_s: float | None = None,
                  times: np.ndarray | None = None) -> np.ndarray:
    """``points`` ``(N, C)`` (x, y, z first, sensor frame at each point's own firing time) moved into the sensor
    frame of the reference time: ``p_ref = R(tau omega) p + tau v`` with ``tau`` the per-point ``times`` (s
    relative to the reference time) when given, else from the azimuth (:func:`point_times` with ``sweep_s``).
    Extra columns (intensity, ...) are kept; the dtype too."""
    if times is not None:
        tau = np.asarray(times, dtype=np.float64)
        if tau.shape != (len(points),):
            raise fail("deskew", f"need one time per point ({len(points)}), got shape {tau.shape}")
    elif sweep_s is None:
        raise fail("deskew", "needs per-point times or sweep_s")
    else:
        tau = point_times(points, sweep_s)
    turn = Rotation.from_rotvec(tau[:, None] * np.asarray(omega, np.float64)[None])
    xyz = turn.apply(points[:, :3].astype(np.float64))
    out = points.copy()
    out[:, :3] = xyz + tau[:, None] * np.asarray(v, np.float64)[None]
    return out


class DeskewSource:
    """A frame source whose points are motion-compensated (:func:`deskew_points`) with the ego motion from the
    neighbouring frames' ``ego_pose`` and times (central difference; one-sided at the ends).

    Args:
        source: frames with ``ego_pose`` and a time (``extras["time"]`` seconds, else ``index * frame_dt``).
        sweep_s: seconds per LiDAR revolution (0.1 for a 10 Hz Velodyne), for frames without per-point times
            (``extras["point_time"]``, which are used when present); None: only frames with per-point times are
            deskewed, the others are left as they are.
        frame_dt: seconds between consecutive frames when the frames carry no time.
        poses_times: optional ``[(ego_pose (4, 4), time s)]`` per frame, when the source knows them without
            loading a frame (``rig.yaml``); else a neighbour's pose is read from the neighbour frame.

    Other attributes are the wrapped source's.

    A frame without ``ego_pose``, or a sequence of one frame, cannot be compensated: a one-line error.
    """

    def __init__(self, source, sweep_s: float | None, frame_dt: float | None = None, poses_times: list | None = None):
        if sweep_s is not None and not 0 < sweep_s <= 1:
            raise fail("deskew", f"sweep_s must be in (0, 1] seconds, got {sweep_s}")
        if len(source) < 2:
            raise fail("deskew", "needs at least two frames (the ego motion comes from consecutive ego poses)")
        self.sweep_s = None if sweep_s is None else float(sweep_s)
        self.source, self.frame_dt, self.poses_times = source, frame_dt, poses_times
        self.camera_names = source.camera_names
        #: what was done to the points, for result.yaml (``calibrate_rig`` copies it)
        self.deskew = {"sweep_s": self.sweep_s, "method": "robustcalib.data.deskew (ego poses, central difference; "
                                                          "per-point times where the points have them)"}

    def __getattr__(self, name):  # cameras, extra, frame_cameras, ...: the wrapped source's
        if name == "source":
            raise AttributeError(name)
        return getattr(self.source, name)

    def __len__(self) -> int:
        return len(self.source)

    def _pose_time(self, index: int):
        if self.poses_times is not None:
            T, t = self.poses_times[index]
            return None, np.asarray(T), float(t)
        frame = self.source[index]
        if frame.ego_pose is None:
            raise fail(f"deskew: frame {frame.name}", "has no ego_pose (world <- LiDAR); cannot motion-compensate")
        t = frame.extras.get("time")
        if t is None:
            if self.frame_dt is None:
                raise fail(f"deskew: frame {frame.name}", "has no time and no frame_dt was given")
            t = index * self.frame_dt
        return frame, np.asarray(frame.ego_pose), float(t)

    def __getitem__(self, index: int):
        import dataclasses

        index %= len(self)
        frame, T, t = self._pose_time(index)
        frame = self.source[index] if frame is None else frame  # read once
        times = frame.extras.get("point_time")
        if times is None and self.sweep_s is None:
            return frame
        a, b = max(index - 1, 0), min(index + 1, len(self) - 1)
        (_, Ta, ta), (_, Tb, tb) = [(frame, T, t) if i == index else self._pose_time(i) for i in (a, b)]
        omega, v = body_twist(T, Ta, Tb, tb - ta)
        extras = {k: val for k, val in frame.extras.items() if k != "point_time"}  # deskewed: no longer per point
        return dataclasses.replace(frame, points=deskew_points(frame.points, omega, v, self.sweep_s, times),
                                   extras=extras)
