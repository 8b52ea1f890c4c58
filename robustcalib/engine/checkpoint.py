"""Checkpoints: atomic writes, safe reads (``weights_only=True``), and rebuilding networks from them.

A checkpoint is a ``torch.save``'d dict of plain containers and tensors only:

==================  ==========================================================================
key                 content
==================  ==========================================================================
``format``          ``"robustcalib-checkpoint"``; ``version``: 1
``config``          the full training config (plain dict, see :mod:`robustcalib.config`)
``model``           ``{"posenet": state_dict, "intensitynet": ..., "depthnet": ...}`` (dense nets optional)
``optimizer``       optimiser state dict (training checkpoints only); ``scheduler``, ``scaler`` likewise
``step``            number of optimiser steps taken
``rng``             torch / numpy / python (/ cuda) RNG states, for exact ``--resume``
``best``            best validation score so far; ``metrics``: the last validation summary
==================  ==========================================================================

Writes go to a temporary file in the same folder, are fsync'ed, then ``os.replace``'d over the target:
a kill mid-write leaves the previous checkpoint intact.
"""

from __future__ import annotations

import os
import random
import tempfile
from pathlib import Path

import numpy as np
import torch

from robustcalib.errors import fail

FORMAT = "robustcalib-checkpoint"
VERSION = 1


def save_checkpoint(path, model_states: dict, config: dict, step: int = 0, optimizer=None, scheduler=None,
                    scaler=None, rng: dict | None = None, **extra) -> Path:
    """Atomically write a checkpoint (see the module docstring). ``model_states``: name -> state dict."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"format": FORMAT, "version": VERSION, "config": config, "step": int(step),
               "model": {k: {n: t.detach().cpu() for n, t in sd.items()} for k, sd in model_states.items()}}
    if optimizer is not None:
        payload["optimizer"] = optimizer.state_dict()
    if scheduler is not None:
        payload["scheduler"] = scheduler.state_dict()
    if scaler is not None:
        payload["scaler"] = scaler.state_dict()
    if rng is not None:
        payload["rng"] = rng
    payload.update(extra)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes the file private; a checkpoint is an ordinary file
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def load_checkpoint(path, map_location="cpu") -> dict:
    """Read a checkpoint safely (``weights_only=True``); a one-line error naming the file if it is missing,
    truncated/corrupt, or not a robustcalib checkpoint."""
    path = Path(path)
    if not path.is_file():
        raise fail(path, "checkpoint not found")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:
        msg = " ".join(str(exc).split())[:160]
        raise fail(path, f"not a readable checkpoint (corrupt, truncated or unsafe: {type(exc).__name__}: {msg})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise fail(path, "not a robustcalib checkpoint (no 'format: robustcalib-checkpoint' entry)")
    if ckpt.get("version", 0) > VERSION:
        raise fail(path, f"checkpoint version {ckpt['version']} is newer than this robustcalib ({VERSION})")
    if "posenet" not in ckpt.get("model", {}):
        raise fail(path, "checkpoint holds no PoseNet weights")
    return ckpt


def export_weights(src, dst, **meta) -> Path:
    """Write the inference/refinement part of training checkpoint ``src`` to ``dst``: config, step, network
    weights, validation metrics and ``meta`` (under ``"export"``); no optimiser, scheduler or RNG state.
    This is how the shipped ``robustcalib/weights/*.pt`` are made (``benchmarks/train_default.py --ship``)."""
    ckpt = load_checkpoint(src)
    keep = {k: ckpt[k] for k in ("step", "best", "metrics") if k in ckpt}
    return save_checkpoint(dst, ckpt["model"], ckpt["config"], export={"source": Path(src).name, **meta}, **keep)


def load_state_checked(module: torch.nn.Module, state: dict, where, name: str) -> None:
    """``load_state_dict(strict=True)`` with a one-line error that says how the architectures differ."""
    own = module.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    shapes = [(k, tuple(state[k].shape), tuple(v.shape)) for k, v in own.items()
              if k in state and tuple(state[k].shape) != tuple(v.shape)]
    if missing or unexpected or shapes:
        if shapes:
            k, got, want = shapes[0]
            what = f"{k} has shape {got} in the file but {want} in the model"
        else:
            what = f"missing {missing[:2]}" if missing else f"unexpected {unexpected[:2]}"
        raise fail(where, f"{name} weights do not match the architecture in its config ({what})")
    module.load_state_dict(state, strict=True)


def checkpoint_config(ckpt: dict, where) -> dict:
    """The full config stored in a checkpoint, completed with today's defaults and validated."""
    from robustcalib.config import from_checkpoint_config

    return from_checkpoint_config(ckpt.get("config"), str(where))


def load_posenet(path, device="cpu", expect: dict | None = None):
    """Rebuild PoseNet from the config stored in checkpoint ``path`` -> ``(posenet in eval mode, cfg)``.

    ``expect`` optionally names what the caller requires, e.g. ``{"image_size": [256, 512], "in_channels": 7}``;
    a checkpoint of another input size / channel count / architecture gives a one-line error naming the file.
    """
    from robustcalib.models import build_posenet_from_config

    ckpt = load_checkpoint(path)
    cfg = checkpoint_config(ckpt, path)
    net = build_posenet_from_config(cfg)
    _check_expect(cfg, net.in_channels, expect, path)
    load_state_checked(net, ckpt["model"]["posenet"], path, "PoseNet")
    return net.to(device).eval(), cfg


def load_dense_nets(path, device="cpu") -> tuple[dict, dict]:
    """``({"intensitynet": net, "depthnet": net}, cfg)`` from a training checkpoint (for test-time refinement).

    Only the nets stored in the file are returned (an ablation checkpoint may lack one); eval mode.
    """
    from robustcalib.models import build_dense_from_config

    ckpt = load_checkpoint(path)
    cfg = checkpoint_config(ckpt, path)
    nets = {}
    for name, net in build_dense_from_config(cfg).items():
        if name in ckpt["model"]:
            load_state_checked(net, ckpt["model"][name], path, name)
            nets[name] = net.to(device).eval()
    if not nets:
        raise fail(path, "checkpoint holds no IntensityNet/DepthNet weights (a PoseNet-only export, or a model "
                         "trained without the consistency losses such as the shipped crossmodal.pt; learned+refine "
                         "needs a training checkpoint with loss.intensity or loss.depth > 0)")
    return nets, cfg


def _check_expect(cfg: dict, in_channels: int, expect: dict | None, where) -> None:
    if not expect:
        return
    size = expect.get("image_size")
    if size is not None and list(size) != list(cfg["data"]["image_size"]):
        raise fail(where, f"checkpoint was trained for input size {cfg['data']['image_size']} (H, W), "
                          f"not {list(size)}")
    ch = expect.get("in_channels")
    if ch is not None and ch != in_channels:
        raise fail(where, f"checkpoint takes {in_channels} input channels, not {ch}")
    backbone = expect.get("backbone")
    if backbone is not None and backbone != cfg["model"]["posenet"]["backbone"]:
        raise fail(where, f"checkpoint PoseNet is a {cfg['model']['posenet']['backbone']}, not a {backbone}")


def rng_state() -> dict:
    """All RNG states as checkpoint-safe containers (lists and tensors only)."""
    np_state = np.random.get_state()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": [np_state[0], torch.from_numpy(np_state[1].astype(np.int64)), int(np_state[2]), int(np_state[3]),
                  float(np_state[4])],
        "python": _to_lists(random.getstate()),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict) -> None:
    """Inverse of :func:`rng_state`."""
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state((n[0], n[1].numpy().astype(np.uint32), n[2], n[3], n[4]))
    random.setstate(_to_tuples(state["python"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _to_lists(x):
    return [_to_lists(v) for v in x] if isinstance(x, (tuple, list)) else x


def _to_tuples(x):
    return tuple(_to_tuples(v) for v in x) if isinstance(x, list) else x
