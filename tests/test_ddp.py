"""DistributedDataParallel under a real ``torchrun --nproc_per_node=2`` on the CPU (gloo backend)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
from toy_frames import TINY  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_torchrun_two_ranks_gloo(tmp_path):
    steps, global_batch = 3, 4
    overrides = TINY + [f"train.batch_size={global_batch}", f"train.iterations={steps}", "train.val_every=0",
                        "train.device=cpu", "model.posenet.dropout=0.0"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--nnodes=1",
           f"--master_addr=127.0.0.1", f"--master_port={free_port()}", str(HERE / "ddp_worker.py"), str(tmp_path)]
    proc = subprocess.run(cmd + overrides, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    r1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    assert (r0["world"], r1["world"]) == (2, 2) and r0["batch_size"] == r1["batch_size"] == global_batch // 2
    assert r0["weights"].keys() == r1["weights"].keys()
    for k in r0["weights"]:
        if "running" in k or "num_batches" in k:  # BatchNorm statistics are per rank by design
            continue
        assert torch.equal(r0["weights"][k], r1["weights"][k]), k
    # the weights moved, and every step used global_batch distinct samples split over the ranks
    assert any(r0["weights"][k].abs().sum() > 0 for k in r0["weights"] if "translation_head.weight" in k)
    assert len(r0["seen"]) == len(r1["seen"]) == steps
    for a, b in zip(r0["seen"], r1["seen"]):
        assert len(a) == len(b) == global_batch // 2 and not set(a) & set(b)
    ck = torch.load(tmp_path / "last.pt", weights_only=True)
    assert ck["step"] == steps and ck["config"]["train"]["batch_size"] == global_batch
