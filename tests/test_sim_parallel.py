"""``robustcalib simulate --workers N``: the process pool writes the same files, byte for byte, as one process."""

from __future__ import annotations

import pytest

from robustcalib.cli import main as cli_main
from robustcalib.sim.parallel import auto_workers, simulate_to_rig, street_chunks
from robustcalib.sim.source import SimulatedSource


def tree_bytes(root):
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_pool_output_is_byte_identical_to_serial(tmp_path):
    # 3 frames, 2 per street: 2 chunks over 2 workers, the last street shorter; frames differ from each other
    src = SimulatedSource(seed=7, n_frames=3, render_scale=0.06, frames_per_scene=2)
    simulate_to_rig(tmp_path / "serial", src, workers=1)
    simulate_to_rig(tmp_path / "pool", src, workers=2)
    a, b = tree_bytes(tmp_path / "serial"), tree_bytes(tmp_path / "pool")
    assert len(a) == 1 + 3 * 2 and a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == []
    assert a["frames/000000.bin"] != a["frames/000001.bin"] != a["frames/000002.bin"]


def test_cli_rejects_bad_workers(tmp_path, capsys):
    args = ["simulate", "--out", str(tmp_path / "o"), "--frames", "1", "--render-scale", "0.06"]
    assert cli_main(args + ["--workers", "-1"]) == 2
    assert "--workers: must be >= 0 (0: one per core), got -1" in capsys.readouterr().err


def test_auto_workers_uses_the_cores_only_when_a_pool_pays():
    assert auto_workers(1280, 2, cores=2) == 2 and auto_workers(1280, 2, cores=16) == 16
    assert auto_workers(63, 4, cores=2) == 1  # < 32 frames per worker: the start-up costs more than it gains
    assert auto_workers(64, 4, cores=2) == 2
    assert auto_workers(500, 250, cores=8) == 2  # a worker renders whole streets: no more workers than streets
    assert auto_workers(1, 1) == 1


def test_cli_default_workers_is_auto(tmp_path, capsys):
    out = tmp_path / "o"
    assert cli_main(["simulate", "--out", str(out), "--frames", "1", "--render-scale", "0.06"]) == 0
    assert "(1 worker)" in capsys.readouterr().out and (out / "rig.yaml").is_file()


def test_street_chunks_cover_every_frame_once():
    assert [i for c in street_chunks(11, 3) for i in c] == list(range(11))
    with pytest.raises(Exception, match="--workers"):
        simulate_to_rig("unused", SimulatedSource(n_frames=1, render_scale=0.06), workers=0)
