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

The pool's start-up is seconds (the fork server imports torch; in Python 3.11 ``submit`` spawns the worker and
waits for the fork server's reply, so even the first ``submit`` blocks; then each worker loads numba's cache and
builds its first street). So that the cores are not idle meanwhile, the submissions run on a helper thread and
this process renders streets itself, taken from the end of the list while the pool takes them from the front,
until the pool's first result arrives or none is left; it keeps them until their turn. Which process rendered a
street changes no byte of it (frames depend only on ``(seed, index)``).
"""

from __future__ import annotations

import itertools
import multiprocessing
import pickle
import threading
from concurrent.futures import Future, ProcessPoolExecutor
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


#: frames per worker below which a pool is not worth its start-up (~3 s on a 2-core machine: the fork server
#: imports torch, each worker loads numba's cache and builds its first street; ~30 frames of one process).
#: benchmarks/bench_sim.py on an idle machine, 64 frames, 2 workers / 1 process: 0.99x before this process rendered
#: streets during the start-up, 1.23x with it (session 6); lower counts were not measured, so the value stays.
FRAMES_PER_WORKER = 32


def auto_workers(n_frames: int, frames_per_scene: int, cores: int | None = None) -> int:
    """The pool size ``--workers 0`` means: one per usable core, at most one per street and one per
    :data:`FRAMES_PER_WORKER` frames, at least 1.

    >>> auto_workers(1280, 2, cores=2), auto_workers(40, 4, cores=2), auto_workers(1000, 1000, cores=16)
    (2, 1, 1)
    """
    import os

    if not cores:  # the cores this process may use (Linux); elsewhere (macOS, Windows) all of them
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    streets = -(-n_frames // frames_per_scene)
    return max(1, min(cores, streets, n_frames // FRAMES_PER_WORKER))


def street_chunks(n_frames: int, frames_per_scene: int) -> list[range]:
    """Frame index ranges, one per street (the last may be shorter).

    >>> street_chunks(10, 4)
    [range(0, 4), range(4, 8), range(8, 10)]
    """
    return [range(s, min(s + frames_per_scene, n_frames)) for s in range(0, n_frames, frames_per_scene)]


class _Streets:
    """Who renders which street, under one lock: the pool claims streets from the front (:meth:`submit_all`, on
    a helper thread), this process from the back (:meth:`claim_back`) until the pool's first result arrived."""

    def __init__(self, chunks: list[range], window: int):
        self.chunks, self.window = chunks, window
        self.cond = threading.Condition()
        self.front, self.back = 0, len(chunks)  # streets [front, back) are not claimed yet
        self.futures: dict[int, Future] = {}
        self.in_flight, self.pool_up, self.closed, self.error = 0, False, False, None

    def claim_back(self) -> int | None:
        """The last unclaimed street for this process, or None once the pool is up (or failed, or closed)."""
        with self.cond:
            if self.pool_up or self.closed or self.error is not None or self.front == self.back:
                return None
            self.back -= 1
            return self.back

    def submit_all(self, pool: ProcessPoolExecutor) -> None:
        """Submit streets from the front, at most ``window`` unfinished at a time: the rest stay unclaimed, so
        this process can still take them from the back while the workers start. Errors go to :meth:`result`."""
        try:
            while True:
                with self.cond:
                    self.cond.wait_for(lambda: self.closed or self.in_flight < self.window)
                    if self.closed or self.front == self.back:
                        return
                    i, self.front, self.in_flight = self.front, self.front + 1, self.in_flight + 1
                future = pool.submit(_render, self.chunks[i])  # blocks while a worker is spawned
                with self.cond:
                    self.futures[i] = future
                    self.cond.notify_all()
                future.add_done_callback(self._done)
        except BaseException as exc:  # noqa: BLE001 -- re-raised by result() in the generator
            with self.cond:
                self.error = exc
                self.cond.notify_all()

    def _done(self, _future: Future) -> None:
        with self.cond:
            self.pool_up, self.in_flight = True, self.in_flight - 1
            self.cond.notify_all()

    def ready(self, i: int) -> bool:
        with self.cond:
            return i in self.futures and self.futures[i].done()

    def result(self, i: int) -> list:
        """The frames of the pool's street ``i``: waits for its submission, then for the worker (its error)."""
        with self.cond:
            self.cond.wait_for(lambda: i in self.futures or self.error is not None)
            future = self.futures.get(i)
        if future is None:
            raise self.error
        return future.result()

    def close(self) -> None:
        with self.cond:
            self.closed = True
            self.cond.notify_all()


def frames_in_order(source, workers: int = 1) -> Iterator:
    """Every frame of ``source`` in index order, rendered by ``workers`` processes (1: in this process) and, while
    they start, by this one (see the module docstring)."""
    chunks = street_chunks(len(source), source.frames_per_scene)
    if workers <= 1 or len(chunks) == 1:
        yield from (source[i] for i in range(len(source)))
        return
    workers = min(workers, len(chunks))
    mine = pickle.loads(pickle.dumps(source))  # own copy: the helper thread pickles `source` while this renders
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["robustcalib.sim.source"])  # imported once, in the server
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=(source,))
    streets = _Streets(chunks, window=2 * workers)  # one running and one queued per worker
    submitter = threading.Thread(target=streets.submit_all, args=(pool,), name="frames_in_order-submit", daemon=True)
    submitter.start()
    own: dict[int, list] = {}  # streets this process rendered, until their turn
    try:
        for i in range(len(chunks)):
            while i not in own and not streets.ready(i):
                j = streets.claim_back()
                if j is None:
                    break
                own[j] = [mine[k] for k in chunks[j]]
            yield from own.pop(i) if i in own else streets.result(i)
    finally:  # also on an error or an early close: no new streets, queued ones cancelled, the workers stopped
        streets.close()
        submitter.join()
        pool.shutdown(wait=True, cancel_futures=True)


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
