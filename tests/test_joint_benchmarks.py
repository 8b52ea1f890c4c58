"""The joint-refinement benchmarks' bookkeeping: ``joint_verdict_calibration.py --merge`` joins runs made side by
side into one stored file and refuses a seed stored twice (the tuning choice must not count a run twice);
``joint_refinement.py --null`` tables count every applied correction as a false apply."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _script(name: str = "joint_verdict_calibration"):
    spec = importlib.util.spec_from_file_location(name, REPO / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _stored(path: Path, seeds, command: str, total: float) -> Path:
    rows = [{"seed": s, "kind": k} for s in seeds for k in ("pert", "null")]
    path.write_text(json.dumps({"meta": {"command": command, "total_s": total, "threads": 1, "frames": 12},
                                "rows": rows}))
    return path


def test_merge_joins_side_by_side_runs(tmp_path):
    mod = _script()
    a = _stored(tmp_path / "a.json", [511, 510], "python x --seeds 510-511", 10.0)
    b = _stored(tmp_path / "b.json", [500], "python x --seeds 500", 5.0)
    mod.main(["--merge", str(a), str(b), "--name", "joint", "--out", str(tmp_path / "out")])
    d = json.loads((tmp_path / "out" / "joint.json").read_text())
    assert [(r["seed"], r["kind"]) for r in d["rows"]] == [(500, "null"), (500, "pert"), (510, "null"), (510, "pert"),
                                                          (511, "null"), (511, "pert")]
    assert d["meta"]["command"] == "python x --seeds 510-511` + `python x --seeds 500"
    assert d["meta"]["total_s"] == 15.0 and d["meta"]["frames"] == 12 and "2 processes" in d["meta"]["note"]


def test_merge_refuses_a_seed_stored_twice(tmp_path):
    mod = _script()
    a = _stored(tmp_path / "a.json", [500], "a", 1.0)
    b = _stored(tmp_path / "b.json", [500], "b", 1.0)
    with pytest.raises(SystemExit, match="a seed is stored twice"):
        mod.main(["--merge", str(a), str(b), "--out", str(tmp_path)])
    assert not (tmp_path / "joint_verdict_tune.json").exists()


def test_null_tables_count_false_applies():
    mod = _script("joint_refinement")
    row = {"set": "kitti_raw", "method": "learned+joint", "frames": 39, "time_per_frame_s": 1.0,
           "initial": [0.0] * 6, "candidate": [1.0] * 6}
    rows = [dict(row, status="ok", recommended=[1.0] * 6), dict(row, status="no_improvement", recommended=[0.0] * 6)]
    meta = {"command": "python benchmarks/joint_refinement.py --null", "threads": 1, "total_s": 2.0}
    assert "false apply: 1 of 2" in mod.format_tables(rows, dict(meta, null=True))
    assert "false apply" not in mod.format_tables(rows, meta)  # from a decalibration an applied correction is the aim


def test_windows_split_a_drive_into_contiguous_parts():
    mod = _script("joint_refinement")
    sets = [("kitti_raw", list(range(39))), ("tri_dgp/scene_01/CAMERA_01", [0, 1, 2])]
    assert mod.windows(sets, 1) == sets
    out = mod.windows(sets[:1], 3)
    assert [lab for lab, _ in out] == ["kitti_raw[w1 of 3]", "kitti_raw[w2 of 3]", "kitti_raw[w3 of 3]"]
    assert sum((f for _, f in out), []) == list(range(39)) and [len(f) for _, f in out] == [13, 13, 13]
    with pytest.raises(SystemExit, match="tri_dgp/scene_01/CAMERA_01 has 3 frames, under 2 per window"):
        mod.windows(sets, 2)
    with pytest.raises(SystemExit, match="must be >= 1"):
        mod.windows(sets, 0)


def test_deskew_needs_a_sweep(tmp_path):
    with pytest.raises(SystemExit, match="--deskew needs --lidar-sweep-s"):
        _script().main(["--deskew", "--out", str(tmp_path)])
