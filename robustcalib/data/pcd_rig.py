"""The SensorsCalibration ``pcd_rig`` layout: one folder with ``<stem>.pcd``, ``<stem>.jpg|png`` and
``<stem>.txt`` holding ``K:`` (3x3, row-major), ``D:`` (OpenCV k1 k2 p1 p2[ k3]) and ``T:`` (3x4 LiDAR -> camera).
The camera is *not* undistorted, so the distortion is part of the calibration. Intensity is 0-255 (scale 1/255).
The scans may also be ``<stem>.las`` / ``<stem>.laz`` (all of one kind), whose intensity is 16-bit as the LAS
specification asks (scale 1/65535).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robustcalib.data.frame import Camera
from robustcalib.data.io import FileFrameSource, image_size
from robustcalib.data.kitti import _get, read_calib_file
from robustcalib.errors import fail

CAMERA = "camera"


def read_pcd_rig(folder) -> FileFrameSource:
    """Every ``<stem>.pcd`` with a ``<stem>.txt`` calibration and an image in ``folder`` -> frames."""
    folder = Path(folder)
    if not folder.is_dir():
        raise fail(folder, "pcd_rig folder not found")
    records, names = [], []
    scans = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".pcd", ".las", ".laz"))
    kinds = {"las" if p.suffix.lower() in (".las", ".laz") else "pcd" for p in scans}
    if len(kinds) > 1:
        raise fail(folder, "mixes .pcd and .las/.laz scans (their intensity scales differ); one kind per folder")
    for pcd in scans:
        calib_path = pcd.with_suffix(".txt")
        img = next((pcd.with_suffix(e) for e in (".jpg", ".png", ".jpeg") if pcd.with_suffix(e).is_file()), None)
        if img is None:
            raise fail(pcd, "no image (.jpg/.png) with the same name")
        calib = read_calib_file(calib_path)
        T = np.vstack([_get(calib, "T", 12, calib_path).reshape(3, 4), [0, 0, 0, 1.0]])
        dist = calib.get("D", np.zeros(0))
        H, W = image_size(img)
        try:
            cam = Camera(CAMERA, W, H, _get(calib, "K", 9, calib_path).reshape(3, 3), T, dist)
        except ValueError as exc:
            raise fail(calib_path, str(exc)) from None
        records.append({"lidar": pcd, "images": {CAMERA: img}, "cameras": {CAMERA: cam}, "name": str(pcd)})
    scale = 1.0 / 65535.0 if kinds == {"las"} else 1.0 / 255.0
    return FileFrameSource(records, [CAMERA], intensity_scale=scale, where=str(folder))
