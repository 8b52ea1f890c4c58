"""One entry point for every data source: ``open_source("path/to/rig.yaml")`` or
``open_source("kitti-raw:/data/2011_09_26")`` / ``open_source(path, format="nuscenes")``.

Formats: ``rig`` (default for a rig.yaml or a folder holding one), ``kitti-odometry``, ``kitti-raw``,
``kitti-object``, ``nuscenes``, ``pcd-rig``. Keyword arguments go to the format's reader.
"""

from __future__ import annotations

from pathlib import Path

from robustcalib.errors import fail


def _readers() -> dict:
    from robustcalib.data import kitti, nuscenes, pcd_rig, rig

    return {"rig": rig.read_rig, "kitti-odometry": kitti.read_kitti_odometry, "kitti-raw": kitti.read_kitti_raw,
            "kitti-object": kitti.read_kitti_object, "nuscenes": nuscenes.read_nuscenes,
            "pcd-rig": pcd_rig.read_pcd_rig}


FORMATS = ("rig", "kitti-odometry", "kitti-raw", "kitti-object", "nuscenes", "pcd-rig")


def open_source(spec, format: str | None = None, **kwargs):
    """Open ``spec`` (a path, or ``"<format>:<path>"``) as a :class:`~robustcalib.data.frame.FrameSource`."""
    spec = str(spec)
    if format is None and ":" in spec and spec.split(":", 1)[0] in FORMATS:
        format, spec = spec.split(":", 1)
    path = Path(spec)
    if not path.exists():
        raise fail(path, "data path not found")
    if format is None:
        if path.suffix in (".yaml", ".yml") or (path / "rig.yaml").is_file():
            format = "rig"
        else:
            raise fail(path, f"no rig.yaml here; name the format as '<format>:{spec}' ({', '.join(FORMATS)})")
    if format not in FORMATS:
        raise fail(spec, f"unknown data format '{format}' (known: {', '.join(FORMATS)})")
    return _readers()[format](path, **kwargs)
