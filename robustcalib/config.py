"""Training configs: YAML files merged over :data:`DEFAULTS`, ``key=value`` dotted overrides, validation.

A config is a plain nested ``dict`` (so it can be stored in checkpoints and read back with
``weights_only=True``). Every key a file or an override sets must exist in :data:`DEFAULTS` -- a typo is an
error naming the file and the key -- except inside the free-form ``data.train`` / ``data.val`` sections,
whose keys depend on the data source (see :func:`robustcalib.data.build.build_source`).

Overrides: ``model.posenet.backbone=resnet18 train.lr=0.005 data.image_size=[96,320]``; values are parsed
as YAML (so ``null``, ``true``, numbers and ``[a, b]`` lists work) and must match the default's type (an
int is accepted for a float).

>>> cfg = load_config(None, ["train.lr=0.02", "model.posenet.num_layers=2"])
>>> cfg["train"]["lr"], cfg["model"]["posenet"]["num_layers"], cfg["train"]["momentum"]
(0.02, 2, 0.9)
>>> load_config(None, ["train.lrr=1"])
Traceback (most recent call last):
...
robustcalib.errors.RobustCalibError: override 'train.lrr=1': unknown key 'train.lrr' (did you mean 'train.lr'?)
"""

from __future__ import annotations

import copy
import difflib
from pathlib import Path

import yaml

from robustcalib.constants import KITTI_INTENSITY_THRESHOLD, MAX_ROTATION_DEG, MAX_TRANSLATION_M, ONE_DEGREE
from robustcalib.errors import fail

DEFAULTS = {
    "seed": 0,
    "data": {
        "source": "simulator",       # simulator | rig | kitti_odometry | nuscenes | mix
        "root": None,                # dataset folder (kitti_odometry, nuscenes, rig)
        "train": {},                 # source-specific split settings (free-form)
        "val": {},
        "cameras": None,             # camera names to use (null: all of the source)
        "image_size": [256, 512],    # network input (H, W); multiples of 32
        "max_points": 8192,          # points kept per sample (random subset)
        "max_translation": MAX_TRANSLATION_M,  # decalibration range (m) ...
        "max_rotation_deg": MAX_ROTATION_DEG,  # ... and degrees, per axis
        "max_depth": 80.0,           # m, the LCCNet / paper range
        "intensity_threshold": KITTI_INTENSITY_THRESHOLD,  # binary intensity label on the [0, 1] scale (30/255)
        "val_frames": None,          # cap on validation samples (null: all)
        "val_perturbations": None,   # CSV of fixed validation perturbations (null: drawn from seed)
        "num_workers": 2,
        "fast_path": True,           # per-(frame, camera) cache of the resized image, K and a point superset
        "color_jitter": None,        # training only: [brightness, contrast, saturation, hue] of torchvision's
                                     # ColorJitter on each sample's image (null: off); sim-to-real appearance
        "intensity_gamma": None,     # training only: [lo, hi], each sample's LiDAR intensity i -> i ** g with g
                                     # log-uniform in [lo, hi] (null: off); LiDAR intensity is uncalibrated
                                     # across sensors (median 0.03 on tri_dgp, 0.05 nuScenes, 0.18 KITTI)
        "mismatch": 0.0,             # training only: share of samples given another pair's image, with the
                                     # target "no correction" (a model that cannot match should not correct)
        "sharpness": None,           # training only: [lo, hi] of torchvision's adjust_sharpness factor per image
                                     # (0 smoothed, 1 as is, 2 sharpened); null: off. Lenses and resampling differ
        "noise_std": 0.0,            # training only: Gaussian pixel noise, std uniform in [0, noise_std]; 0: off
    },
    "model": {
        "coord_scale": 10.0,         # metres per unit for the pseudo-image x, y, z channels inside the nets
        "depth_scale": 10.0,         # DepthNet output = depth_scale * softplus(x), in metres
        "posenet": {
            "backbone": "resnet50", "pretrained": None, "d_model": 256, "nhead": 8, "num_queries": 16,
            "num_layers": 3, "dim_feedforward": 1024, "dropout": 0.1,
            "encoder_stages": 4,         # ResNet layers kept (3: stride 16, for small CPU inputs)
            "fusion": "early",           # early (the paper) | correlation (image/LiDAR encoders + cost volume)
            "corr_radius": 3,            # correlation: displacements +-r cells at stride 4
            "corr_channels": 32,         # correlation: feature width of each branch at stride 4
            "translation_scale": 0.1,    # m per unit of the translation head output
            "rotation_scale": ONE_DEGREE,  # rad per unit of the rotation head output
            "intensity_median": None,    # null | (0, 1): each sample's LiDAR intensity put to this median by a
                                         # power inside the model (sensors' intensity scales differ)
        },
        "dense": {
            "backbone": "resnet18", "pretrained": None, "decoder_channels": [256, 128, 64, 32, 16],
            "input_channels": "pseudo_image",  # pseudo_image (paper) | rgb
            "encoder_stages": 4,         # decoder_channels then needs encoder_stages + 1 widths
        },
    },
    "loss": {
        "intensity": 1.0,            # w_I (0 = the paper's "without appearance-consistency" ablation)
        "depth": 1.0,                # w_D (0 = "without geometric-consistency")
        "pose": 0.0,                 # optional direct pose term (the paper uses none)
        "match": 0.0,                # correspondence CE on the correlation cost volume (losses/correspondence.py)
        "match_temperature": 0.1,    # softmax temperature of that term (on cosines)
        "pose_translation_weight": 1.0,  # translation : rotation weight inside the pose term (their mean stays 1)
        "detach_dense_in_pred_branch": True,
        "pyramid_levels": 1,         # >1: also sample 2x, 4x ... average-pooled maps (wider basin)
        "outside": "drop",           # points T_pred moves out of the image: drop | border | zeros
        "pred_branch_start": 0,      # steps during which only the T_gt terms train the dense nets
    },
    "train": {
        "iterations": 240000,
        "batch_size": 16,            # GLOBAL batch; each of the W DDP ranks takes batch_size / W
        "lr": 0.01, "momentum": 0.9, "weight_decay": 1e-4,
        "optimizer": "sgd",          # sgd (the paper: momentum SGD) | adamw (faster from scratch on small budgets)
        "scheduler": "cosine",       # cosine | constant
        "warmup_iterations": 0,
        "init_weights": None,        # fine-tuning: a checkpoint whose network weights start this run
        "grad_clip": 0.0,            # max grad norm (0: off)
        "amp": True,                 # mixed precision on CUDA (ignored on CPU)
        "max_bad_steps": 10,         # abort after this many non-finite losses in a row
        "log_every": 20,
        "image_every": 500,
        "val_every": 2000,
        "ckpt_every": 1000,
        "device": "auto",            # auto | cpu | cuda
        "threads": None,             # torch CPU threads (null: torch's default; 1 is best on a busy CPU)
        "net_threads": 1,            # CPU, one process: run PoseNet / IntensityNet / DepthNet on this many threads
        "channels_last": True,       # NHWC activations and weights (faster convolutions on CPU and GPU)
        "cpu_bf16": False,           # bfloat16 autocast on CPU (AMX / AVX512-BF16): faster, not fp32-identical
        "skip_idle_posenet": True,   # no PoseNet backward while no loss uses it (zero grads: the same updates)
        "progress": True,
    },
}

#: sections whose content is free-form (validated by their consumer).
FREE_SECTIONS = {"data.train", "data.val"}


def _merge(base: dict, new: dict, where: str, prefix: str = "") -> dict:
    for key, value in new.items():
        dotted = f"{prefix}{key}"
        if key not in base:
            close = difflib.get_close_matches(dotted, list(_all_keys(DEFAULTS)), n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise fail(where, f"unknown key '{dotted}'{hint}")
        if dotted in FREE_SECTIONS:
            if value is not None and not isinstance(value, dict):
                raise fail(where, f"'{dotted}' must be a mapping, got {type(value).__name__}")
            # merged key by key, so that an override of one key (data.train.n_frames=8) keeps the others
            base[key] = _deep_update(base[key] if isinstance(base[key], dict) else {}, value or {})
        elif isinstance(base[key], dict):
            if not isinstance(value, dict):
                raise fail(where, f"'{dotted}' must be a mapping, got {type(value).__name__}")
            _merge(base[key], value, where, dotted + ".")
        else:
            base[key] = _check_type(base[key], value, where, dotted)
    return base


def _deep_update(base: dict, new: dict) -> dict:
    """``base`` updated from ``new`` recursively (free-form sections: no key checks, nested mappings merged)."""
    for key, value in new.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            _deep_update(base[key], value)
        else:
            base[key] = copy.deepcopy(value)
    return base


def _all_keys(d: dict, prefix: str = ""):
    for k, v in d.items():
        yield prefix + k
        if isinstance(v, dict):
            yield from _all_keys(v, prefix + k + ".")


def _check_type(default, value, where: str, key: str):
    if default is None or value is None:
        return value
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    else:
        ok = isinstance(value, type(default))
    if not ok:
        raise fail(where, f"'{key}' must be {type(default).__name__}, got {value!r}")
    return value


def parse_override(text: str):
    """``"a.b=1"`` -> ``(["a", "b"], 1)`` (value parsed as YAML)."""
    if "=" not in text:
        raise fail(f"override '{text}'", "expected key=value")
    key, raw = text.split("=", 1)
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError:
        value = raw
    return key.strip().split("."), value


def load_config(path=None, overrides=()) -> dict:
    """Read ``path`` (YAML, or ``None`` for the defaults), apply ``key=value`` overrides, validate."""
    cfg = copy.deepcopy(DEFAULTS)
    where = str(path) if path is not None else "defaults"
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise fail(path, "config file not found")
        try:
            raw = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as exc:
            raise fail(path, f"invalid YAML ({' '.join(str(exc).split())})") from None
        if not isinstance(raw, dict):
            raise fail(path, "top level must be a mapping")
        _merge(cfg, raw, where)
    for text in overrides:
        keys, value = parse_override(text)
        nested = value
        for k in reversed(keys):
            nested = {k: nested}
        _merge(cfg, nested, f"override '{text}'")
    validate_config(cfg, where)
    return cfg


def from_checkpoint_config(stored: dict, where: str) -> dict:
    """Rebuild a config stored in a checkpoint (defaults fill keys added since it was written)."""
    if not isinstance(stored, dict):
        raise fail(where, "checkpoint holds no config")
    cfg = _merge(copy.deepcopy(DEFAULTS), stored, where)
    validate_config(cfg, where)
    return cfg


def validate_config(cfg: dict, where: str) -> None:
    """Cross-field checks with one-line errors naming the config and key."""
    d, m, t, lo = cfg["data"], cfg["model"], cfg["train"], cfg["loss"]
    size = d["image_size"]
    if not (isinstance(size, list) and len(size) == 2 and all(isinstance(s, int) and s > 0 and s % 32 == 0 for s in size)):
        raise fail(where, f"'data.image_size' must be [H, W] with positive multiples of 32, got {size!r}")
    if d["source"] not in ("simulator", "rig", "kitti_odometry", "nuscenes", "mix"):
        raise fail(where, f"'data.source' must be simulator, rig, kitti_odometry, nuscenes or mix, got {d['source']!r}")
    for key, value in (("train.iterations", t["iterations"]), ("train.batch_size", t["batch_size"]),
                       ("model.posenet.num_queries", m["posenet"]["num_queries"]),
                       ("model.posenet.num_layers", m["posenet"]["num_layers"]),
                       ("loss.pyramid_levels", lo["pyramid_levels"])):
        if value < 1:
            raise fail(where, f"'{key}' must be >= 1, got {value}")
    if m["posenet"]["d_model"] % 4:
        raise fail(where, f"'model.posenet.d_model' must be divisible by 4, got {m['posenet']['d_model']}")
    if m["posenet"]["d_model"] % m["posenet"]["nhead"]:
        raise fail(where, "'model.posenet.d_model' must be divisible by 'model.posenet.nhead'")
    if t["optimizer"] not in ("sgd", "adamw"):
        raise fail(where, f"'train.optimizer' must be sgd or adamw, got '{t['optimizer']}'")
    if t["scheduler"] not in ("cosine", "constant"):
        raise fail(where, f"'train.scheduler' must be cosine or constant, got {t['scheduler']!r}")
    if t["device"] not in ("auto", "cpu", "cuda"):
        raise fail(where, f"'train.device' must be auto, cpu or cuda, got {t['device']!r}")
    if min(lo["intensity"], lo["depth"], lo["pose"], lo["match"]) < 0 or \
            lo["intensity"] + lo["depth"] + lo["pose"] + lo["match"] <= 0:
        raise fail(where, "loss weights must be >= 0 and not all zero")
    if lo["match"] > 0 and m["posenet"].get("fusion", "early") != "correlation":
        raise fail(where, "'loss.match' needs a cost volume: set model.posenet.fusion to correlation")
    cj = d["color_jitter"]
    if cj is not None and not (isinstance(cj, list) and len(cj) == 4 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and v >= 0 for v in cj) and cj[3] <= 0.5):
        raise fail(where, f"'data.color_jitter' must be null or [brightness, contrast, saturation, hue] >= 0 "
                          f"(hue <= 0.5), got {cj!r}")
    ig = d["intensity_gamma"]
    if ig is not None and not (isinstance(ig, list) and len(ig) == 2 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 for v in ig) and ig[0] <= ig[1]):
        raise fail(where, f"'data.intensity_gamma' must be null or [lo, hi] with 0 < lo <= hi, got {ig!r}")
    mm = d["mismatch"]
    if isinstance(mm, bool) or not isinstance(mm, (int, float)) or not 0.0 <= mm <= 0.5:
        raise fail(where, f"'data.mismatch' must be a share in [0, 0.5], got {mm!r}")
    sh = d["sharpness"]
    if sh is not None and not (isinstance(sh, list) and len(sh) == 2 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and v >= 0 for v in sh) and sh[0] <= sh[1]):
        raise fail(where, f"'data.sharpness' must be null or [lo, hi] with 0 <= lo <= hi, got {sh!r}")
    ns = d["noise_std"]
    if isinstance(ns, bool) or not isinstance(ns, (int, float)) or not 0.0 <= ns <= 0.5:
        raise fail(where, f"'data.noise_std' must be a standard deviation in [0, 0.5], got {ns!r}")
    ptw = lo["pose_translation_weight"]
    if isinstance(ptw, bool) or not isinstance(ptw, (int, float)) or not 0.0 < ptw <= 100.0:
        raise fail(where, f"'loss.pose_translation_weight' must be a number in (0, 100], got {ptw!r}")
    if lo["match_temperature"] <= 0:
        raise fail(where, f"'loss.match_temperature' must be > 0, got {lo['match_temperature']}")
    if m["dense"]["input_channels"] not in ("pseudo_image", "rgb"):
        raise fail(where, f"'model.dense.input_channels' must be pseudo_image or rgb, got {m['dense']['input_channels']!r}")
    if not 0.0 <= d["intensity_threshold"] <= 1.0:
        raise fail(where, f"'data.intensity_threshold' is on the [0, 1] intensity scale, got {d['intensity_threshold']}")


def dump_config(cfg: dict) -> str:
    """YAML text of a config (written next to checkpoints for humans)."""
    return yaml.safe_dump(cfg, sort_keys=False)
