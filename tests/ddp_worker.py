"""Run by ``torchrun --nproc_per_node=2`` from tests/test_ddp.py: a few DDP steps on the CPU (gloo), then each
rank writes its weights and the frames it saw to ``OUT/rank<r>.pt``."""

import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from toy_frames import ToyPlanes  # noqa: E402

from robustcalib.config import load_config  # noqa: E402
from robustcalib.engine.train import train  # noqa: E402

if __name__ == "__main__":
    out = Path(sys.argv[1])
    torch.set_num_threads(1)
    cfg = load_config(None, sys.argv[2:])
    result = train(cfg, out, train_source=ToyPlanes(0, 8, 400))
    trainer = result["trainer"]
    torch.save({"rank": trainer.rank, "world": trainer.world, "batch_size": trainer.batch_size,
                "weights": trainer.model.state_dict(), "seen": [s[1] for s in trainer.seen]},
               out / f"rank{trainer.rank}.pt")
