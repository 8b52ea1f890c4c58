"""benchmarks/image_reliance.py's set table: the held-out part of a drive is the frames it names, no others."""

import importlib.util
import sys
from argparse import Namespace
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"


@pytest.fixture()
def bench(monkeypatch):
    monkeypatch.syspath_prepend(str(REPO / "benchmarks"))  # its sibling import (compare_methods)
    spec = importlib.util.spec_from_file_location("image_reliance", REPO / "benchmarks" / "image_reliance.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.skipif(not (SHARED / "kitti_raw").is_dir(), reason="../shared/data/kitti_raw is absent")
def test_kitti_raw_tail_is_frames_29_to_38_of_the_drive(bench):
    from robustcalib.data.sources import open_source

    src, stem, seed = bench.open_set("kitti_raw_tail", Namespace(data=str(SHARED)))
    full = open_source(f"kitti-raw:{SHARED / 'kitti_raw' / '2011_09_26'}")
    assert (len(src), stem) == (10, "kitti_raw_tail") and seed != bench.REAL_SETS["kitti_raw"][1]
    assert np.array_equal(src[0].points, full[29].points) and np.array_equal(src[9].points, full[38].points)
    assert "kitti_raw_tail" not in bench.SETS  # never in the default run: it is training data of most models


def test_part_sets_are_accepted_by_name_and_an_absent_folder_is_a_skip_reason(bench, tmp_path):
    ckpt = REPO / "robustcalib" / "weights" / "crossmodal.pt"
    assert bench.parse_args(["--checkpoint", str(ckpt), "--sets", "kitti_raw_tail"]).sets == "kitti_raw_tail"
    with pytest.raises(SystemExit):
        bench.parse_args(["--checkpoint", str(ckpt), "--sets", "kitti_raw_tale"])
    absent = bench.open_set("kitti_raw_tail", Namespace(data=str(tmp_path)))
    assert isinstance(absent, str) and "absent" in absent
