"""benchmarks/flow_solver_probe.py's solver: exact on exact flow, so its probe measures the cost volume, not itself."""

import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from flow_solver_probe import fit_intrinsics, soft_flow, solve_pose  # noqa: E402

from robustcalib.geometry.transforms import pose_to_matrix  # noqa: E402


def test_solver_recovers_a_correction_from_exact_flow():
    rng = np.random.default_rng(0)
    z = rng.uniform(4, 30, 3000)
    X = torch.tensor(np.c_[rng.uniform(-0.8, 0.8, 3000) * z, rng.uniform(-0.3, 0.3, 3000) * z, z])
    k = torch.tensor([220.0, 191.5, 240.0, 63.5], dtype=torch.float64)
    D = pose_to_matrix(torch.tensor([0.06, -0.04, 0.08, 0.012, -0.009, 0.015], dtype=torch.float64))

    def project(P):
        return torch.stack([k[0] * P[:, 0] / P[:, 2] + k[1], k[2] * P[:, 1] / P[:, 2] + k[3]], 1)

    uv = project(X)
    flow = project(X @ D[:3, :3].T + D[:3, 3]) - uv
    assert torch.allclose(fit_intrinsics(X, uv), k)
    T = solve_pose(X, flow, torch.ones(len(X), dtype=torch.float64), k)
    assert torch.allclose(T, D, atol=1e-7)
    # a tenth of the flows replaced by garbage: the Huber weights keep the answer near (not at) the truth
    bad = flow.clone()
    bad[:300] = torch.tensor(rng.uniform(-12, 12, (300, 2)))
    T = solve_pose(X, bad, torch.ones(len(X), dtype=torch.float64), k)
    assert (T[:3, 3] - D[:3, 3]).norm() < 0.02 and (T[:3, :3] - D[:3, :3]).abs().max() < 2e-3


def test_soft_flow_reads_the_displacement_of_a_peaked_volume():
    r, n = 2, 5
    corr = torch.full((1, n * n, 3, 4), -1.0)
    corr[0, 3 * n + 0] = 1.0  # displacement (dy, dx) = (+1, -2) everywhere
    flow, var = soft_flow(corr, r, temperature=0.01)
    assert torch.allclose(flow[0, 0], torch.tensor(-2.0, dtype=torch.float64)) and torch.allclose(
        flow[0, 1], torch.tensor(1.0, dtype=torch.float64))
    assert var.max() < 1e-6
