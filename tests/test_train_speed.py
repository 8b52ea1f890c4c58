"""Training-speed changes that must not change what is learned: ``train.skip_idle_posenet`` (while no loss uses
PoseNet -- before ``loss.pred_branch_start``, no pose term -- it runs without autograd and gets zero gradients:
the same training, bit for bit, as the full backward) and the dense decoders' up-sampling gradient layout."""

from __future__ import annotations

import sys
from pathlib import Path

import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).parent))
from toy_frames import TINY, ToyPlanes  # noqa: E402

from robustcalib.config import load_config  # noqa: E402
from robustcalib.engine.train import Trainer  # noqa: E402
from robustcalib.models.dense_heads import upsample_bilinear  # noqa: E402


def _trainer(tmp_path, skip: bool, extra=()):
    cfg = load_config(None, TINY + ["train.batch_size=2", "train.iterations=4", "train.val_every=0",
                                    "train.ckpt_every=100", "train.image_every=0", "loss.pred_branch_start=2",
                                    "train.weight_decay=0.01", "train.momentum=0.9", "train.grad_clip=0",
                                    f"train.skip_idle_posenet={str(skip).lower()}", *extra])
    torch.set_num_threads(1)
    return Trainer(cfg, tmp_path / str(skip), train_source=ToyPlanes(0, 4, 600))


def test_idle_posenet_skip_gives_the_same_weights_and_losses(tmp_path):
    """4 steps, pred_branch_start = 2: two idle steps, then two where PoseNet learns. Weight decay and momentum
    move PoseNet's weights even with zero gradients, so leaving its gradients None would differ here."""
    runs = {}
    for skip in (True, False):
        tr = _trainer(tmp_path, skip)
        idle = []
        orig = tr.posenet_idle

        def spy():
            idle.append(orig())
            return idle[-1]
        tr.posenet_idle = spy
        tr.run()
        runs[skip] = (tr, idle)
    (a, idle_a), (b, idle_b) = runs[True], runs[False]
    assert idle_a == [True, True, False, False] and idle_b == [False] * 4
    assert [s[1]["loss"] for s in a.loss_history] == [s[1]["loss"] for s in b.loss_history]
    pa, pb = a.model.state_dict(), b.model.state_dict()
    assert all(torch.equal(pa[k], pb[k]) for k in pa)
    # the two idle steps alone move PoseNet (weight decay, momentum): gradients left None would not
    tr = _trainer(tmp_path / "idle", True)
    before = {k: v.clone() for k, v in tr.model.posenet.state_dict().items() if v.is_floating_point()}
    tr.run(stop_at=2)
    after = tr.model.posenet.state_dict()
    moved = [k for k in before if k.endswith("weight") and before[k].any() and not torch.equal(before[k], after[k])]
    assert len(moved) == sum(1 for k in before if k.endswith("weight") and before[k].any()), moved


def test_posenet_is_not_idle_with_a_pose_or_match_term(tmp_path):
    tr = _trainer(tmp_path, True, ["loss.pose=0.5"])
    tr.criterion.pred_branch_factor = 0.0
    assert not tr.posenet_idle()
    tr = _trainer(tmp_path / "b", True)
    tr.criterion.pred_branch_factor = 0.0
    assert tr.posenet_idle()
    tr.criterion.pred_branch_factor = 1.0
    assert not tr.posenet_idle()
    # the correspondence term trains PoseNet's encoders through its cost volume: not idle either
    tr = _trainer(tmp_path / "c", True, ["model.posenet.fusion=correlation", "model.posenet.encoder_stages=3",
                                         "loss.match=1"])
    tr.criterion.pred_branch_factor = 0.0
    assert not tr.posenet_idle()


def test_upsample_gradient_in_channels_last_is_bit_identical():
    """The decoder's up-sampled map is concatenated with a skip: its gradient arrives as a channel slice of the
    concatenation's gradient. Handing it on as channels_last (the fast kernel) gives the same bits as the plain
    ``F.interpolate`` backward; an NCHW input is left alone."""
    g = torch.Generator().manual_seed(0)
    for shape, cskip in (((2, 8, 5, 7), 3), ((3, 16, 4, 12), 16)):
        x0 = torch.randn(*shape, generator=g)
        skip = torch.randn(shape[0], cskip, 2 * shape[2], 2 * shape[3], generator=g)
        w = torch.randn(4, shape[1] + cskip, 3, 3, generator=g)
        grads = {}
        for name, up in (("plain", lambda x, s: F.interpolate(x, size=s, mode="bilinear", align_corners=False)),
                         ("ours", upsample_bilinear)):
            for cl in (True, False):
                fmt = torch.channels_last if cl else torch.contiguous_format
                x = torch.empty_like(x0, memory_format=fmt).copy_(x0).requires_grad_(True)
                y = up(x, skip.shape[-2:])
                assert y.is_contiguous(memory_format=fmt)
                assert (type(y.grad_fn).__name__ == "_GradInLayoutBackward") == (name == "ours" and cl)
                out = F.conv2d(torch.cat([y, skip.contiguous(memory_format=fmt)], 1), w.contiguous(memory_format=fmt))
                (out * out).sum().backward()
                grads[name, cl] = x.grad
        assert torch.equal(grads["ours", True], grads["plain", True])
        assert torch.equal(grads["ours", False], grads["plain", False])
        torch.testing.assert_close(grads["ours", True], grads["plain", False], rtol=1e-4, atol=1e-4)  # conv order



def test_networks_side_by_side_give_the_same_training(tmp_path):
    """``train.net_threads`` 2 and 3 (PoseNet, IntensityNet, DepthNet forward and backward on threads, the loss
    on detached outputs) against the serial step: 4 steps across ``pred_branch_start`` (idle PoseNet, then
    PoseNet in the loss), with a pose term too; same losses and weights bit for bit. A split that lost a
    gradient path (e.g. PoseNet's through the T_pred terms, or a net whose outputs were not back-propagated)
    moves some weights differently."""
    for extra in ([], ["loss.pose=0.5", "train.skip_idle_posenet=false"]):
        runs = {}
        for nt in (1, 2, 3):
            tr = _trainer(tmp_path / f"{nt}{len(extra)}", True, [f"train.net_threads={nt}", *extra])
            assert (tr.net_pool is None) == (nt == 1)
            tr.run()
            runs[nt] = tr
        ref = runs[1].model.state_dict()
        for nt in (2, 3):
            assert [s[1] for s in runs[nt].loss_history] == [s[1] for s in runs[1].loss_history]
            sd = runs[nt].model.state_dict()
            assert all(torch.equal(ref[k], sd[k]) for k in ref), nt
    # the weights did move (a step that skipped the nets' backward would also agree with itself)
    fresh = _trainer(tmp_path / "fresh", True).model.state_dict()
    assert not torch.equal(fresh["depthnet.head.weight"], ref["depthnet.head.weight"])
    assert not torch.equal(fresh["intensitynet.head.weight"], ref["intensitynet.head.weight"])


def test_net_threads_below_one_is_an_error(tmp_path):
    import pytest

    from robustcalib.errors import RobustCalibError

    with pytest.raises(RobustCalibError, match="train.net_threads"):
        _trainer(tmp_path, True, ["train.net_threads=0"])
