"""Networks: shapes, identity at init, N-channel stem, checkpoint round trips and their errors."""

from __future__ import annotations

import pytest
import torch
import torchvision

from robustcalib.config import load_config
from robustcalib.engine.checkpoint import (load_checkpoint, load_dense_nets, load_posenet, rng_state,
                                           save_checkpoint, set_rng_state)
from robustcalib.errors import RobustCalibError
from robustcalib.geometry.transforms import pose_to_matrix
from robustcalib.models import build_model, build_posenet_from_config
from robustcalib.models.backbone import ResNetEncoder

TINY = ["model.posenet.backbone=resnet18", "model.posenet.d_model=32", "model.posenet.nhead=4",
        "model.posenet.dim_feedforward=64", "model.posenet.num_layers=1", "model.posenet.num_queries=4",
        "model.dense.decoder_channels=[32,16,16,8,8]", "data.image_size=[64,96]"]


@pytest.fixture(scope="module")
def cfg():
    return load_config(None, TINY)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def random_T(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    pose = torch.cat([torch.rand(n, 3, generator=g) - 0.5, 0.2 * (torch.rand(n, 3, generator=g) - 0.5)], dim=1)
    return pose_to_matrix(pose)


def test_shapes_and_identity_at_init(cfg):
    model = build_model(cfg).eval()
    x, T = torch.randn(2, 7, 64, 96), random_T(2)
    out = model(x, T)
    assert out["pose"].shape == (2, 6) and out["T_delta"].shape == (2, 4, 4) and out["T_pred"].shape == (2, 4, 4)
    assert out["intensity_logits"].shape == (2, 2, 64, 96)
    assert out["depth"].shape == (2, 1, 64, 96) and bool((out["depth"] > 0).all())
    assert torch.equal(out["pose"], torch.zeros(2, 6))
    assert torch.allclose(out["T_pred"], T, atol=0, rtol=0)  # untrained PoseNet returns T_init exactly


def test_posenet_gradient_reaches_encoder_after_one_step(cfg):
    net = build_posenet_from_config(cfg)
    opt = torch.optim.SGD(net.parameters(), lr=0.1)
    x, T = torch.randn(2, 7, 64, 96), random_T(2)
    for _ in range(2):  # zero heads: the first step moves the heads, the second reaches the encoder
        opt.zero_grad()
        net(x, T)["pose"].pow(2).sum().add(net(x, T)["pose"].sum()).backward()
        opt.step()
    assert net.encoder.stem[0].weight.grad.abs().sum() > 0
    assert net(x, T)["pose"].abs().sum() > 0


def test_posenet_rejects_bad_inputs(cfg):
    net = build_posenet_from_config(cfg)
    with pytest.raises(ValueError, match="7, H, W"):
        net(torch.randn(1, 4, 64, 96), torch.eye(4)[None])
    with pytest.raises(ValueError, match="T_init"):
        net(torch.randn(2, 7, 64, 96), torch.eye(4)[None])


def test_ablation_does_not_build_the_unused_net():
    model = build_model(load_config(None, TINY + ["loss.depth=0"]))
    assert model.intensitynet is not None and model.depthnet is None


def test_pretrained_stem_from_local_file(tmp_path):
    ref = torchvision.models.resnet18(weights=None)
    path = tmp_path / "resnet18-imagenet.pth"
    torch.save(ref.state_dict(), path)
    enc = ResNetEncoder("resnet18", 7, str(path))
    w = enc.stem[0].weight
    assert w.shape == (64, 7, 7, 7)
    assert torch.equal(w[:, :3], ref.conv1.weight)
    assert torch.allclose(w[:, 3], ref.conv1.weight.mean(1))
    assert torch.equal(enc.layers[0][0].conv1.weight, ref.layer1[0].conv1.weight)
    with pytest.raises(RobustCalibError, match="resnet18-imagenet.pth.*right depth"):
        ResNetEncoder("resnet50", 7, str(path))
    with pytest.raises(RobustCalibError, match="not found"):
        ResNetEncoder("resnet18", 7, str(tmp_path / "absent.pth"))


def save_model(path, cfg, model, **kw):
    states = {k: getattr(model, k).state_dict() for k in ("posenet", "intensitynet", "depthnet")
              if getattr(model, k) is not None}
    return save_checkpoint(path, states, cfg, **kw)


def test_checkpoint_round_trip(tmp_path, cfg):
    model = build_model(cfg)
    with torch.no_grad():
        model.posenet.translation_head.bias.fill_(0.01)
    path = save_model(tmp_path / "ck.pt", cfg, model, step=7)
    assert load_checkpoint(path)["step"] == 7
    net, cfg2 = load_posenet(path, expect={"image_size": [64, 96], "in_channels": 7})
    assert cfg2 == cfg and not net.training
    x, T = torch.randn(1, 7, 64, 96), random_T(1)
    model.eval()
    assert torch.equal(net(x, T)["T_pred"], model.posenet(x, T)["T_pred"])
    dense, _ = load_dense_nets(path)
    assert set(dense) == {"intensitynet", "depthnet"}
    assert torch.equal(dense["depthnet"](x), model.depthnet(x))
    assert not list(tmp_path.glob("*.tmp"))  # atomic write leaves no temp file


def test_checkpoint_errors_name_the_file(tmp_path, cfg):
    with pytest.raises(RobustCalibError, match="absent.pt: checkpoint not found"):
        load_posenet(tmp_path / "absent.pt")
    bad = tmp_path / "corrupt.pt"
    path = save_model(tmp_path / "good.pt", cfg, build_model(cfg))
    bad.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(RobustCalibError, match="corrupt.pt: not a readable checkpoint"):
        load_posenet(bad)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(RobustCalibError, match="other.pt: not a robustcalib checkpoint"):
        load_posenet(other)
    with pytest.raises(RobustCalibError, match="good.pt: checkpoint was trained for input size"):
        load_posenet(path, expect={"image_size": [256, 512]})
    with pytest.raises(RobustCalibError, match="good.pt: checkpoint takes 7 input channels, not 4"):
        load_posenet(path, expect={"in_channels": 4})
    # weights of another architecture than the stored config says
    cfg50 = load_config(None, TINY + ["model.posenet.d_model=64"])
    mism = save_checkpoint(tmp_path / "mismatch.pt", {"posenet": build_posenet_from_config(cfg50).state_dict()}, cfg)
    with pytest.raises(RobustCalibError, match="mismatch.pt: PoseNet weights do not match"):
        load_posenet(mism)
    # a pickle with arbitrary objects is refused by weights_only=True
    evil = tmp_path / "evil.pt"
    torch.save({"format": "robustcalib-checkpoint", "obj": torch.nn.Linear(1, 1)}, evil)
    with pytest.raises(RobustCalibError, match="evil.pt: not a readable checkpoint"):
        load_checkpoint(evil)


def test_rng_state_round_trip():
    import random

    import numpy as np

    state = rng_state()
    a = (torch.rand(3), np.random.rand(3), random.random())
    set_rng_state(state)
    b = (torch.rand(3), np.random.rand(3), random.random())
    assert torch.equal(a[0], b[0]) and np.array_equal(a[1], b[1]) and a[2] == b[2]


CORR = TINY + ["model.posenet.fusion=correlation", "model.posenet.backbone=resnet10",
               "model.posenet.encoder_stages=3", "model.posenet.corr_channels=8", "model.posenet.corr_radius=2"]


def _with_random_heads(net, seed=0):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for head in (net.rotation_head, net.translation_head):
            head.weight.copy_(torch.randn(head.weight.shape, generator=g))
    return net.eval()


def test_local_correlation_matches_a_direct_loop():
    from robustcalib.models.posenet_corr import local_correlation

    g = torch.Generator().manual_seed(1)
    a, b = torch.randn(2, 5, 6, 7, generator=g), torch.randn(2, 5, 6, 7, generator=g)
    out, r = local_correlation(a, b, 2), 2
    ref = torch.zeros(2, 25, 6, 7)
    for k, (dy, dx) in enumerate((dy, dx) for dy in range(-r, r + 1) for dx in range(-r, r + 1)):
        for y in range(6):
            for x in range(7):
                if 0 <= y + dy < 6 and 0 <= x + dx < 7:
                    ref[:, k, y, x] = (a[:, :, y, x] * b[:, :, y + dy, x + dx]).mean(1)
    torch.testing.assert_close(out, ref)


def test_correlation_posenet_reads_both_sensors_and_round_trips(tmp_path):
    """fusion=correlation: identity at init; with non-zero heads the answer changes when only the image or
    only the LiDAR channels change (the image enters through the cost volume alone); the checkpoint rebuilds
    the same variant."""
    from robustcalib.models.posenet_corr import CorrelationPoseNet

    cfg = load_config(None, CORR)
    net = build_posenet_from_config(cfg)
    assert isinstance(net, CorrelationPoseNet) and net.in_channels == 7
    g = torch.Generator().manual_seed(0)
    x, T = torch.rand(2, 7, 64, 96, generator=g), random_T(2)
    torch.testing.assert_close(net.eval()(x, T)["T_pred"], T)
    net = _with_random_heads(net)
    base = net(x, T)["pose"]
    other_image, other_lidar = x.clone(), x.clone()
    other_image[:, :3] = torch.rand(2, 3, 64, 96, generator=g)
    other_lidar[:, 3:] = torch.rand(2, 4, 64, 96, generator=g)
    assert (net(other_image, T)["pose"] - base).abs().max() > 1e-4
    assert (net(other_lidar, T)["pose"] - base).abs().max() > 1e-4
    path = save_checkpoint(tmp_path / "corr.pt", {"posenet": net.state_dict()}, cfg, step=1)
    net2, _ = load_posenet(path)
    assert isinstance(net2, CorrelationPoseNet)
    torch.testing.assert_close(net2(x, T)["pose"], base)
    with pytest.raises(RobustCalibError, match="fusion"):
        build_posenet_from_config(load_config(None, TINY + ["model.posenet.fusion=late"]))


def test_intensity_median_makes_posenet_blind_to_the_sensors_intensity_scale():
    from robustcalib.models.backbone import PseudoImageNorm

    g = torch.Generator().manual_seed(0)
    x = torch.rand(2, 7, 16, 24, generator=g)
    x[:, 5] = torch.where(torch.rand(2, 16, 24, generator=g) < 0.3, 5 + 20 * torch.rand(2, 16, 24, generator=g), 0.0)
    x[:, 3:7] *= (x[:, 5:6] > 0)                                   # empty pixels hold 0 in the LiDAR channels
    dim = x.clone()
    dim[0, 6] = dim[0, 6] ** 2.5                                   # sample 0 from a sensor with a darker scale
    norm = PseudoImageNorm(10.0, intensity_median=0.18)
    a, b = norm(x), norm(dim)
    assert torch.allclose(a, b, atol=1e-5)                         # the same after normalisation
    occ = x[:, 5] > 0
    assert all(abs(a[k, 6][occ[k]].median().item() - 0.18) < 1e-4 for k in range(2))  # at the asked median
    assert (a[:, 6][~occ] == 0).all() and torch.equal(a[:, :6], PseudoImageNorm(10.0)(x)[:, :6])
    assert torch.equal(PseudoImageNorm(10.0)(dim)[:, 6], dim[:, 6])  # off by default: raw intensity
    empty = torch.zeros(1, 7, 4, 4)
    assert torch.equal(norm(empty), empty)                          # no point: nothing to normalise, no NaN
    net = build_posenet_from_config(load_config(None, TINY + ["model.posenet.intensity_median=0.18"])).eval()
    assert net.norm.intensity_median == 0.18
    T = random_T(2)
    assert torch.allclose(net(x, T)["pose"], net(dim, T)["pose"], atol=1e-4)
    with pytest.raises(RobustCalibError, match="intensity_median"):
        build_posenet_from_config(load_config(None, TINY + ["model.posenet.intensity_median=1.5"]))
