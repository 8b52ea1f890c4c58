"""DistributedDataParallel set-up for ``torchrun`` (env:// rendezvous; no home-made launcher).

``torchrun`` sets ``RANK``, ``LOCAL_RANK``, ``WORLD_SIZE``, ``MASTER_ADDR`` and ``MASTER_PORT``; without them the
run is a single process. Backend: NCCL when the device is CUDA, gloo on the CPU. Each rank takes
``global_batch / world_size`` samples per step (the config's ``train.batch_size`` is the global batch; it must
divide evenly) and DDP averages the gradients, so the optimisation equals one process with the global batch
(up to BatchNorm, whose statistics stay per rank).
"""

from __future__ import annotations

import os

import torch
import torch.distributed as dist

from robustcalib.errors import fail


def env_world() -> tuple[int, int, int]:
    """``(rank, local_rank, world_size)`` from the torchrun environment (``(0, 0, 1)`` without it)."""
    return (int(os.environ.get("RANK", 0)), int(os.environ.get("LOCAL_RANK", 0)),
            int(os.environ.get("WORLD_SIZE", 1)))


def init_distributed(device_kind: str) -> tuple[int, int, int]:
    """Join the process group when launched by torchrun; returns ``(rank, local_rank, world_size)``."""
    rank, local_rank, world = env_world()
    if world > 1 and not dist.is_initialized():
        backend = "nccl" if device_kind == "cuda" else "gloo"
        if backend == "nccl":
            torch.cuda.set_device(local_rank)
        dist.init_process_group(backend=backend, init_method="env://")
    return rank, local_rank, world


def world_size() -> int:
    return dist.get_world_size() if dist.is_initialized() else 1


def barrier() -> None:
    if dist.is_initialized():
        dist.barrier()


def all_true(flag: bool, device) -> bool:
    """True only if ``flag`` holds on every rank (so every rank takes the same branch)."""
    if not dist.is_initialized():
        return bool(flag)
    t = torch.tensor([0.0 if flag else 1.0], device=device)
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return bool(t.item() == 0)


def mean_over_ranks(values: dict, device) -> dict:
    """Average scalar tensors over ranks (for logging)."""
    if not dist.is_initialized() or not values:
        return {k: float(v) for k, v in values.items()}
    keys = sorted(values)
    t = torch.stack([torch.as_tensor(values[k], dtype=torch.float64, device=device).detach() for k in keys])
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    t /= dist.get_world_size()
    return {k: float(v) for k, v in zip(keys, t.tolist())}


def per_rank_batch(global_batch: int, world: int, where: str) -> int:
    """``global_batch / world``, refusing uneven splits.

    >>> per_rank_batch(16, 8, "cfg")
    2
    """
    if global_batch % world:
        raise fail(where, f"train.batch_size {global_batch} is not divisible by the {world} processes (ranks)")
    return global_batch // world


def cleanup() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()
