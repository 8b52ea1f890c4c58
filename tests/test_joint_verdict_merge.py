"""benchmarks/joint_verdict_calibration.py --merge: runs made side by side join into one stored file, and a
seed stored twice is refused (the tuning choice must not count a run twice)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("joint_verdict_calibration",
                                                  REPO / "benchmarks" / "joint_verdict_calibration.py")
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
