"""Does a correlation PoseNet's cost volume alone carry the pose? Flow + robust Gauss-Newton instead of the heads.

    python benchmarks/flow_solver_probe.py --checkpoint robustcalib/weights/crossmodal.pt --solver flow --name flow
    python benchmarks/flow_solver_probe.py --checkpoint robustcalib/weights/crossmodal.pt --solver head_then_flow

A diagnostic, not a method of the library (issue 10, session 10). ``loss.match`` trains the cost volume to point
every LiDAR cell at its true image cell, and the pose heads then regress 6 numbers from it. Whether the heads
waste what the volume knows -- translation shows in the flow only through depth parallax, which a geometric solver
uses exactly -- is measured here by replacing the heads with a solver that has no trained part:

1. the volume's soft-argmax per cell (softmax at the training temperature ``loss.match_temperature``) is the
   flow of every LiDAR pixel in it, weighted by ``1 / (variance of that softmax + 0.1 cells^2)``;
2. the intrinsics at the network's size are fitted from the pseudo-image itself (``u = fx x / z + cx``, least
   squares over its LiDAR pixels: the model's interface carries no ``K``);
3. the correction ``T_delta`` minimises the Huber (2 px) reprojection error of the camera-frame points against
   their flowed pixels, by 8 Gauss-Newton steps from the identity.

``--solver head_then_flow`` applies the heads, rebuilds the pseudo-image at their answer and solves from the flow
there (two network passes, ``--iterations 2`` of the probe). The output is benchmarks/image_reliance.py's
(``OUT/image_reliance_<name>.md``), for the same sets and fixed decalibrations as every probe.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import roma
import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent))
import image_reliance  # noqa: E402  (the probe's script: its sets, perturbation files and tables)

import robustcalib.evaluation.probe as probe  # noqa: E402

HUBER_PX, GN_STEPS, VAR_FLOOR = 2.0, 8, 0.1


def soft_flow(corr: torch.Tensor, radius: int, temperature: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``(B, (2r+1)^2, h, w)`` cost volume -> expected displacement ``(B, 2, h, w)`` (dx, dy cells) and the
    softmax's variance ``(B, h, w)`` (cells^2), in :func:`~robustcalib.models.posenet_corr.local_correlation`'s
    row-major displacement order."""
    n = 2 * radius + 1
    p = F.softmax(corr.double() / temperature, dim=1)
    d = torch.arange(n, dtype=torch.float64) - radius
    dy, dx = d.repeat_interleave(n).view(1, -1, 1, 1), d.repeat(n).view(1, -1, 1, 1)
    ex, ey = (p * dx).sum(1), (p * dy).sum(1)
    var = (p * ((dx - ex[:, None]) ** 2 + (dy - ey[:, None]) ** 2)).sum(1)
    return torch.stack([ex, ey], 1), var


def fit_intrinsics(X: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """``fx, cx, fy, cy`` from camera-frame points ``(m, 3)`` and their pixels ``(m, 2)`` (least squares)."""
    out = []
    for axis in (0, 1):
        A = torch.stack([X[:, axis] / X[:, 2], torch.ones_like(X[:, 2])], 1)
        out += torch.linalg.lstsq(A, uv[:, axis:axis + 1]).solution[:, 0].tolist()
    return torch.tensor(out, dtype=torch.float64)


def solve_pose(X: torch.Tensor, flow_px: torch.Tensor, weight: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """The ``(4, 4)`` left correction moving camera-frame points ``X (m, 3)`` by ``flow_px (m, 2)`` in the image,
    by Gauss-Newton on the Huber-weighted reprojection error (rotation updates as rotation vectors, roma)."""
    fx, cx, fy, cy = k.tolist()

    def project(P):
        return torch.stack([fx * P[:, 0] / P[:, 2] + cx, fy * P[:, 1] / P[:, 2] + cy], 1)

    target = project(X) + flow_px
    R, t = torch.eye(3, dtype=torch.float64), torch.zeros(3, dtype=torch.float64)
    for _ in range(GN_STEPS):
        P = X @ R.T + t
        x, y, z = P.unbind(1)
        zero = torch.zeros_like(z)
        J_uv = torch.stack([torch.stack([fx / z, zero, -fx * x / z ** 2], 1),
                            torch.stack([zero, fy / z, -fy * y / z ** 2], 1)], 1)        # (m, 2, 3) d pixel / d P
        # d P = d_omega x P + d_t: d P / d_omega = -[P]_x
        J = torch.cat([J_uv, -J_uv @ _skew(P)], 2).reshape(-1, 6)
        e = (project(P) - target).reshape(-1)
        w = weight.repeat_interleave(2) * torch.where(e.abs() <= HUBER_PX, 1.0, HUBER_PX / e.abs().clamp_min(1e-12))
        step = -torch.linalg.solve(J.T @ (J * w[:, None]) + 1e-6 * torch.eye(6, dtype=J.dtype), J.T @ (w * e))
        dR = roma.rotvec_to_rotmat(step[3:])
        R, t = dR @ R, dR @ t + step[:3]
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _skew(P: torch.Tensor) -> torch.Tensor:
    """``(m, 3)`` -> ``(m, 3, 3)`` cross-product matrices ``[P]_x``."""
    x, y, z = P.unbind(1)
    o = torch.zeros_like(x)
    return torch.stack([torch.stack([o, -z, y], 1), torch.stack([z, o, -x], 1), torch.stack([-y, x, o], 1)], 1)


class FlowSolver(torch.nn.Module):
    """PoseNet's interface (``forward(pseudo (B, 7, H, W), T_init (B, 4, 4)) -> {"T_delta": (B, 4, 4)}``) around a
    CorrelationPoseNet ``net``, answering from its cost volume (module doc). ``head_then_flow``: odd calls are the
    heads, even calls the solver (the probe's ``iterations=2`` alternates them, one batch at a time)."""

    def __init__(self, net, temperature: float, head_first: bool = False):
        super().__init__()
        if not hasattr(net, "cost_volume"):
            raise SystemExit("flow_solver_probe.py: the checkpoint's PoseNet has no cost volume (fusion: correlation)")
        self.net, self.temperature, self.head_first, self.calls = net, temperature, head_first, 0

    @torch.no_grad()
    def forward(self, pseudo: torch.Tensor, T_init: torch.Tensor) -> dict:
        self.calls += 1
        if self.head_first and self.calls % 2 == 1:
            return self.net(pseudo, T_init)
        corr, _ = self.net.cost_volume(pseudo)
        flow, var = soft_flow(corr, self.net.corr_radius, self.temperature)
        s, (H, W) = self.net.corr_stride, pseudo.shape[-2:]
        v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64) + 0.5, torch.arange(W, dtype=torch.float64) + 0.5,
                              indexing="ij")
        out = []
        for b in range(len(pseudo)):
            X = pseudo[b, 3:6].double()
            valid = X[2] > 0.1
            cy, cx = (v[valid] / s).long().clamp(max=flow.shape[2] - 1), (u[valid] / s).long().clamp(max=flow.shape[3] - 1)
            points = X[:, valid].T
            k = fit_intrinsics(points, torch.stack([u[valid], v[valid]], 1))
            out.append(solve_pose(points, flow[b, :, cy, cx].T * s, 1.0 / (var[b, cy, cx] + VAR_FLOOR), k))
        return {"T_delta": torch.stack(out).to(pseudo.dtype)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--solver", choices=("flow", "head_then_flow"), default="flow")
    ap.add_argument("--sets", default=",".join(s for s in image_reliance.SETS if s != "sim_kitti"))
    ap.add_argument("--name", help="output stem (default: flow_<solver>)")
    ap.add_argument("--out", default=str(image_reliance.REPO / "benchmarks" / "results"))
    args = ap.parse_args(argv)
    load = probe._load

    def solver_load(model, device):
        net, data_cfg = load(model, device)
        from robustcalib.engine.checkpoint import load_checkpoint

        temperature = load_checkpoint(args.checkpoint)["config"]["loss"].get("match_temperature", 0.1)
        return FlowSolver(net, temperature, args.solver == "head_then_flow").eval(), data_cfg

    probe._load = solver_load  # the probe loads the checkpoint, then asks this wrapper for every estimate
    command = "python benchmarks/flow_solver_probe.py " + " ".join(argv if argv is not None else sys.argv[1:])
    return image_reliance.main(["--checkpoint", args.checkpoint, "--out", args.out, "--name",
                                args.name or f"flow_{args.solver}", "--sets", args.sets,
                                "--perturbations", str(image_reliance.REPO / "benchmarks" / "perturbations"),
                                "--iterations", "2" if args.solver == "head_then_flow" else "1"], command=command)


if __name__ == "__main__":
    raise SystemExit(main())
