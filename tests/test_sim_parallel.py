"""``robustcalib simulate --workers N``: the process pool writes the same files, byte for byte, as one process."""

from __future__ import annotations

import pytest

from robustcalib.cli import main as cli_main
from robustcalib.sim.parallel import simulate_to_rig, street_chunks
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
    assert cli_main(args + ["--workers", "0"]) == 2
    assert "--workers: must be >= 1, got 0" in capsys.readouterr().err


def test_street_chunks_cover_every_frame_once():
    assert [i for c in street_chunks(11, 3) for i in c] == list(range(11))
    with pytest.raises(Exception, match="--workers"):
        simulate_to_rig("unused", SimulatedSource(n_frames=1, render_scale=0.06), workers=0)
