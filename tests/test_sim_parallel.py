"""``robustcalib simulate --workers N``: the process pool writes the same files, byte for byte, as one process."""

from __future__ import annotations

import multiprocessing
import threading
import time
from concurrent.futures import ProcessPoolExecutor

import pytest

from robustcalib.cli import main as cli_main
from robustcalib.errors import RobustCalibError
from robustcalib.sim import parallel
from robustcalib.sim.parallel import auto_workers, frames_in_order, simulate_to_rig, street_chunks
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


def within(seconds, fn):
    """``fn()`` on a daemon thread: its result or its exception, or a test failure (not a hang) after ``seconds``."""
    out = {}
    thread = threading.Thread(target=lambda: out.update(value=_call(fn)), daemon=True)
    thread.start()
    thread.join(seconds)
    assert not thread.is_alive(), f"still running after {seconds} s"
    kind, value = out["value"]
    if kind == "error":
        raise value
    return value


def _call(fn):
    try:
        return "ok", fn()
    except BaseException as exc:  # noqa: BLE001 -- handed to the test's thread
        return "error", exc


def parent_renders(monkeypatch) -> list:
    """Frame indices rendered in this process from now on (the workers unpickle the unpatched class)."""
    seen, render = [], SimulatedSource.__getitem__
    monkeypatch.setattr(SimulatedSource, "__getitem__", lambda self, i: (seen.append(i), render(self, i))[1])
    return seen


class SlowStartPool(ProcessPoolExecutor):
    """A pool whose first ``submit`` blocks 1 s more, as the fork server's preload does (here the server may
    already run, started by an earlier test): this process renders the last streets meanwhile."""

    def submit(self, *args, **kwargs):
        if not getattr(self, "_started", False):
            self._started = True
            time.sleep(1.0)
        return super().submit(*args, **kwargs)


def test_streets_rendered_while_the_pool_starts_keep_their_place(tmp_path, monkeypatch):
    # 7 frames, 2 per street: 4 streets (the last shorter), more workers than streets
    src = SimulatedSource(seed=11, n_frames=7, render_scale=0.06, frames_per_scene=2)
    simulate_to_rig(tmp_path / "serial", src, workers=1)
    monkeypatch.setattr(parallel, "ProcessPoolExecutor", SlowStartPool)
    seen = parent_renders(monkeypatch)
    within(120, lambda: simulate_to_rig(tmp_path / "pool", src, workers=8))
    # whole streets from the end, and not street 0 (the pool claims it first)
    assert seen and seen == [i for start in (6, 4, 2) for i in range(start, min(start + 2, 7))][:len(seen)]
    assert len(seen) in (1, 3, 5)
    a, b = tree_bytes(tmp_path / "serial"), tree_bytes(tmp_path / "pool")
    assert len(a) == 1 + 7 * 2 and a.keys() == b.keys() and [k for k in a if a[k] != b[k]] == []
    assert len({a[f"frames/{i:06d}.bin"] for i in range(7)}) == 7  # a frame out of place would differ


def test_a_workers_error_surfaces_from_the_generator(tmp_path):
    src = SimulatedSource(seed=3, n_frames=6, render_scale=0.06, frames_per_scene=1, cache_dir=tmp_path)
    src.cache_dir.mkdir(parents=True)
    (src.cache_dir / "000000.npz").write_bytes(b"not a frame")  # street 0: the pool's (this process starts at 5)
    with pytest.raises(RobustCalibError, match="unreadable simulator cache file") as info:
        within(120, lambda: list(frames_in_order(src, 2)))
    assert type(info.value.__cause__).__name__ == "_RemoteTraceback"  # raised in a worker, not here


def test_a_submit_error_surfaces_from_the_generator(monkeypatch):
    class NoProcesses(ProcessPoolExecutor):
        def submit(self, *args, **kwargs):
            raise OSError("cannot fork")

    monkeypatch.setattr(parallel, "ProcessPoolExecutor", NoProcesses)
    src = SimulatedSource(seed=3, n_frames=4, render_scale=0.06, frames_per_scene=1)
    with pytest.raises(OSError, match="cannot fork"):
        within(60, lambda: list(frames_in_order(src, 2)))


def test_closing_the_generator_early_stops_the_pool(tmp_path):
    # 200 one-frame streets; each rendered frame lands in the cache folder, by whichever process rendered it
    src = SimulatedSource(seed=4, n_frames=200, render_scale=0.06, frames_per_scene=1, cache_dir=tmp_path)
    frames = frames_in_order(src, 2)
    assert next(frames).name.endswith("000000")
    t = time.perf_counter()
    within(30, frames.close)
    closed_in = time.perf_counter() - t
    time.sleep(0.5)  # a pool left running would go on rendering
    rendered = len(list(src.cache_dir.glob("*.npz")))
    assert rendered < 100 and multiprocessing.active_children() == []
    assert closed_in < 10


def test_auto_workers_without_sched_getaffinity(monkeypatch):
    import os

    monkeypatch.delattr(os, "sched_getaffinity", raising=False)  # macOS and Windows have none
    monkeypatch.setattr(os, "cpu_count", lambda: 3)
    assert auto_workers(1280, 2) == 3
