"""Simulate many frames on all cores: a process pool over whole streets, output byte-identical to one process.

Frame ``i`` of a :class:`~robustcalib.sim.source.SimulatedSource` depends only on ``(seed, i)`` and the
source's options, never on which frames were rendered before it in the same process (the per-process
caches -- a street's BVH, ray directions -- hold only what is derived from those). So the pool gives each
worker whole streets (``frames_per_scene`` consecutive frames: the street and its BVH are built once per
worker and street, as in one process), the frames come back in order and the parent writes them with the
same :func:`~robustcalib.data.rig.write_rig_dataset` as the serial run: same files, same bytes
(``tests/test_sim_parallel.py``).

Workers are forked from a ``forkserver`` that imported the simulator once (never a fork of this process, which
may hold OpenMP or Embree threads; and not ``spawn``, where every worker pays the imports again: several CPU
seconds each), each with one torch thread; they get the source by pickle (its caches are dropped, see
``SimulatedSource.__getstate__``).
"""

from __future__ import annotations

import itertools
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Callable, Iterator

_SOURCE = None  # the worker's own SimulatedSource (and so its own caches)


def _init_worker(source) -> None:
    global _SOURCE
    import torch

    torch.set_num_threads(1)  # the pool is the parallelism
    _SOURCE = source


def _render(indices: range) -> list:
    return [_SOURCE[i] for i in indices]


#: frames per worker below which a pool loses to one process: its start-up (~3 s on a 2-core machine: the fork
#: server imports torch, each worker loads numba's cache and builds its first street) is ~30 frames' work
#: (benchmarks/bench_sim.py: 64 frames on 2 workers were only 1.05x one process, 128 frames 1.4-1.6x)
FRAMES_PER_WORKER = 32


def auto_workers(n_frames: int, frames_per_scene: int, cores: int | None = None) -> int:
    """The pool size ``--workers 0`` means: one per usable core, at most one per street and one per
    :data:`FRAMES_PER_WORKER` frames, at least 1.

    >>> auto_workers(1280, 2, cores=2), auto_workers(40, 4, cores=2), auto_workers(1000, 1000, cores=16)
    (2, 1, 1)
    """
    import os

    cores = cores or len(os.sched_getaffinity(0))
    streets = -(-n_frames // frames_per_scene)
    return max(1, min(cores, streets, n_frames // FRAMES_PER_WORKER))


def street_chunks(n_frames: int, frames_per_scene: int) -> list[range]:
    """Frame index ranges, one per street (the last may be shorter).

    >>> street_chunks(10, 4)
    [range(0, 4), range(4, 8), range(8, 10)]
    """
    return [range(s, min(s + frames_per_scene, n_frames)) for s in range(0, n_frames, frames_per_scene)]


def frames_in_order(source, workers: int = 1) -> Iterator:
    """Every frame of ``source`` in index order, rendered by ``workers`` processes (1: in this process)."""
    if workers <= 1:
        yield from (source[i] for i in range(len(source)))
        return
    chunks = street_chunks(len(source), source.frames_per_scene)
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["robustcalib.sim.source"])  # imported once, in the server
    with ProcessPoolExecutor(max_workers=min(workers, len(chunks)), mp_context=ctx, initializer=_init_worker,
                             initargs=(source,)) as pool:
        for frames in pool.map(_render, chunks):
            yield from frames


def simulate_to_rig(out_dir, source, workers: int = 1, progress: Callable | None = None) -> Path:
    """Render every frame of ``source`` with ``workers`` processes and write them as a rig (``rig.yaml``).

    Args:
        out_dir: output folder; source: a :class:`~robustcalib.sim.source.SimulatedSource`.
        workers: processes (1: this one); progress: optional wrapper of the frame iterator (e.g. ``tqdm``).

    Returns:
        Path of the written ``rig.yaml``; with ``rig="random"`` (a rig per street, and a rig.yaml holds one
        calibration) one rig folder per street, ``out_dir/scene_NNNN/rig.yaml``, and the path of ``out_dir``.
    """
    from robustcalib.data.rig import write_rig_dataset
    from robustcalib.errors import fail

    if workers < 1:
        raise fail("--workers", f"must be >= 1, got {workers}")
    frames = frames_in_order(source, workers)
    frames = progress(frames) if progress else frames
    if not getattr(source, "random_rig", False):
        return write_rig_dataset(out_dir, frames, cameras=source.cameras)
    for scene, group in itertools.groupby(enumerate(frames), key=lambda item: item[0] // source.frames_per_scene):
        write_rig_dataset(Path(out_dir) / f"scene_{scene:04d}", (f for _, f in group),
                          cameras=source.rig_of_scene(scene).cameras)
    return Path(out_dir)
