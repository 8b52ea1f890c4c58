"""Convert a dataset into the rig format (``DST/rig.yaml`` + ``DST/frames/``).

Every frame is fully loaded first (scan size and NaN check, image decode, image size == calibration size,
rigid extrinsic), so a broken dataset is reported at conversion, not hours into training. Scans stored as
KITTI-style float32 x 4 with intensity already in [0, 1] are hard-linked (``link=True``, falling back to a
copy across file systems) or copied; other scans (nuScenes x 5, PCD) are rewritten as float32 x 4 ``.bin``
with normalised intensity. Images are linked or copied as they are.

Calibration groups: frames whose calibrations differ (KITTI object's per-frame calib files) cannot share one
``cameras`` entry, so conversion writes one rig per distinct calibration, ``DST/calib_000/rig.yaml``,
``DST/calib_001/rig.yaml``, ... (numbered in order of first appearance). When all frames share one
calibration the output is ``DST/rig.yaml``.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
from tqdm import tqdm

from robustcalib.data.io import write_bin
from robustcalib.data.rig import _same_camera, write_rig


def _place(src: Path, dst: Path, link: bool) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.exists():
        dst.unlink()
    if link:
        try:
            os.link(src, dst)
            return
        except OSError:
            pass
    shutil.copyfile(src, dst)


def convert_source(source, dst, link: bool = False, source_name: str = "", progress: bool = True) -> list:
    """Write ``source`` (a FileFrameSource) as one or more rigs under ``dst``; returns the rig.yaml paths."""
    dst = Path(dst)
    groups = []  # [(cameras, [(index, frame-entry)])]
    raw_bin = source.point_size == 4 and source.intensity_scale == 1.0
    for i in tqdm(range(len(source)), desc=f"convert {source_name}", disable=not progress):
        frame = source[i]  # loads and checks everything
        rec = source.records[i]
        cams = {c: frame.cameras[c] for c in frame.images}
        for g_cams, members in groups:
            if set(g_cams) >= set(cams) and all(_same_camera(g_cams[c], cams[c]) for c in cams):
                members.append((i, rec, frame))
                break
        else:
            groups.append((dict(frame.cameras), [(i, rec, frame)]))
    outputs = []
    for g, (cams, members) in enumerate(groups):
        out = dst if len(groups) == 1 else dst / f"calib_{g:03d}"
        entries, timed = [], False
        for i, rec, frame in members:
            stem = f"frames/{i:06d}"
            lidar_rel = f"{stem}.bin"
            times = frame.extras.get("point_time")
            if raw_bin and Path(rec["lidar"]).suffix == ".bin" and times is None:
                _place(Path(rec["lidar"]), out / lidar_rel, link)
            elif times is not None:  # per-point time kept as a t column (lidar.fields)
                write_bin(out / lidar_rel, np.c_[frame.points, times], columns=5)
                timed = True
            else:
                write_bin(out / lidar_rel, frame.points)
            images = {}
            for cam, path in rec["images"].items():
                rel = f"{stem}_{cam}{Path(path).suffix.lower()}"
                _place(Path(path), out / rel, link)
                images[cam] = rel
            entry = {"lidar": lidar_rel, "images": images, "name": frame.name}
            if frame.ego_pose is not None:
                entry["ego_pose"] = np.asarray(frame.ego_pose).tolist()
            if frame.extras.get("time") is not None:  # a drive's frame time (KITTI raw): keeps it a drive
                entry["time"] = float(frame.extras["time"])
            entries.append(entry)
        if timed and any(f.extras.get("point_time") is None for _, _, f in members):
            from robustcalib.errors import fail

            raise fail(source_name or "convert", "some frames have per-point times and some do not")
        outputs.append(write_rig(out, cams, entries, extra={"source": {"format": source_name,
                                                                         "path": str(getattr(source, "where", ""))}},
                                 fields=["x", "y", "z", "intensity", "t"] if timed else None))
    return outputs


def convert(format: str, src, dst, link: bool = False, progress: bool = True, **kwargs) -> list:
    """Open ``src`` as ``format`` (see :mod:`robustcalib.data.sources`) and write rigs under ``dst``."""
    from robustcalib.data.sources import open_source

    return convert_source(open_source(src, format=format, **kwargs), dst, link=link, source_name=format,
                          progress=progress)
