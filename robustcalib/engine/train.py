"""The training engine: ``robustcalib train CONFIG [key=value ...] [--resume] [--out DIR]``.

One step: a batch of samples (CPU workers: frame loading, resizing, decalibration, point sub-sampling) is
moved to the device, where the 7-channel pseudo-image is built (z-buffer splatting is a scatter -- fastest
on the accelerator, and it keeps the workers' output small); PoseNet, IntensityNet and DepthNet run in
``channels_last`` (``train.channels_last``) under ``torch.autocast`` (CUDA ``train.amp``; CPU bfloat16 only with
``train.cpu_bf16``), the consistency losses in float32; SGD with momentum and a cosine
schedule (paper Sec. 4.2). Every ``val_every`` steps rank 0 runs PoseNet alone on the validation set and
prints the metric table (initial vs corrected); ``best.pt`` keeps the best validation score, ``last.pt``
the latest state. All of this runs unchanged under ``torchrun`` (DDP, see :mod:`robustcalib.engine.distributed`).

Exact resume: the state holds the weights, optimiser, scheduler, grad scaler, step, RNG states and the
best score; the data order of epoch ``e`` is a function of ``(seed, e)`` (``DistributedSampler``) and the
decalibrations of ``(seed, e, index)``, and a resumed run skips the batches already seen in its epoch,
so N steps + resume M steps == N + M steps.
"""

from __future__ import annotations

import math
import time
import warnings
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader
from torch.utils.data.distributed import DistributedSampler

from robustcalib.config import dump_config
from robustcalib.data.build import build_dataset, validation_indices
from robustcalib.data.samples import collate_samples
from robustcalib.engine import distributed as D
from robustcalib.engine.checkpoint import (load_checkpoint, load_state_checked, rng_state, save_checkpoint,
                                           set_rng_state)
from robustcalib.engine.logging import TrainLogger
from robustcalib.errors import fail
from robustcalib.evaluation.metrics import calibration_errors, format_table, summarize_errors
from robustcalib.losses.consistency import build_criterion
from robustcalib.models import build_model
from robustcalib.models.inference import batch_pseudo_image

TENSOR_KEYS = ("rgb", "points", "point_mask", "K", "distortion", "T_gt", "T_init", "perturbation", "image_matches",
               "model")
NETS = ("posenet", "intensitynet", "depthnet")


class EpochBatches(torch.utils.data.Sampler):
    """Per-rank batches of one epoch: ``DistributedSampler``'s shuffled share, cut into ``batch_size`` chunks
    (incomplete last chunk dropped), starting at batch ``start``."""

    def __init__(self, sampler: DistributedSampler, batch_size: int, start: int = 0):
        self.sampler, self.batch_size, self.start = sampler, batch_size, start

    def __len__(self):
        return len(self.sampler) // self.batch_size - self.start

    def __iter__(self):
        idx = list(self.sampler)
        for b in range(self.start, len(idx) // self.batch_size):
            yield idx[b * self.batch_size:(b + 1) * self.batch_size]


def resolve_device(kind: str, local_rank: int) -> torch.device:
    if kind == "auto":
        kind = "cuda" if torch.cuda.is_available() else "cpu"
    if kind == "cuda":
        if not torch.cuda.is_available():
            raise fail("config train.device", "cuda requested but no CUDA device is available")
        return torch.device("cuda", local_rank)
    return torch.device("cpu")


def build_optimizer(cfg: dict, params):
    t = cfg["train"]
    # foreach: one kernel call per update step instead of several per parameter (same arithmetic, same bits)
    if t["optimizer"] == "adamw":  # momentum is unused: Adam's own moments take its place
        opt = torch.optim.AdamW(params, lr=t["lr"], weight_decay=t["weight_decay"], foreach=True)
    else:
        # (not fused=True: faster on the CPU, but its update rounds differently -- the losses of
        # configs/default_sim.yaml left foreach's after 8 steps and were 3 % apart after 20)
        opt = torch.optim.SGD(params, lr=t["lr"], momentum=t["momentum"], weight_decay=t["weight_decay"], foreach=True)
    warm = min(t["warmup_iterations"], t["iterations"] - 1)
    if t["scheduler"] == "cosine":
        main = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, t["iterations"] - warm))
    else:
        main = torch.optim.lr_scheduler.ConstantLR(opt, factor=1.0, total_iters=0)
    if warm > 0:
        ramp = torch.optim.lr_scheduler.LinearLR(opt, start_factor=1e-3, total_iters=warm)
        sched = torch.optim.lr_scheduler.SequentialLR(opt, [ramp, main], milestones=[warm])
    else:
        sched = main
    return opt, sched


def to_device(batch: dict, device) -> dict:
    return {k: (v.to(device, non_blocking=True) if k in TENSOR_KEYS else v) for k, v in batch.items()}


def make_pseudo_image(batch: dict, max_depth: float) -> torch.Tensor:
    """The network input, projected with ``T_init`` (never the ground truth), on the batch's device."""
    with torch.no_grad():
        return batch_pseudo_image(batch, batch["T_init"], max_depth)


def validation_score(initial: dict, corrected: dict) -> float:
    """Lower is better: mean of the corrected/initial ratios of mean translation and rotation errors."""
    return 0.5 * (corrected["t_mean_cm"] / max(initial["t_mean_cm"], 1e-9)
                  + corrected["r_mean_deg"] / max(initial["r_mean_deg"], 1e-9))


@torch.no_grad()
def evaluate_posenet(posenet, dataset, cfg: dict, device, batch_size: int, num_workers: int = 0) -> dict:
    """PoseNet alone on ``dataset`` -> ``{"initial": summary, "corrected": summary, "T_pred", "T_gt"}``."""
    subset = torch.utils.data.Subset(dataset, validation_indices(len(dataset), cfg["data"]["val_frames"]).tolist())
    loader = DataLoader(subset, batch_size=batch_size, shuffle=False, num_workers=num_workers,
                        collate_fn=collate_samples, generator=torch.Generator().manual_seed(0))
    was_training = posenet.training
    posenet.eval()
    preds, gts, inits = [], [], []
    for batch in loader:
        batch = to_device(batch, device)
        out = posenet(make_pseudo_image(batch, cfg["data"]["max_depth"]), batch["T_init"])
        preds.append(out["T_pred"].double().cpu())
        gts.append(batch["T_gt"].double().cpu())
        inits.append(batch["T_init"].double().cpu())
    posenet.train(was_training)
    T_pred, T_gt, T_init = (torch.cat(x).numpy() for x in (preds, gts, inits))
    return {"initial": summarize_errors(calibration_errors(T_init, T_gt)),
            "corrected": summarize_errors(calibration_errors(T_pred, T_gt)), "T_pred": T_pred, "T_gt": T_gt}


class Trainer:
    """Everything of one training run. ``Trainer(cfg, out_dir).run()``; sources may be injected (tests)."""

    def __init__(self, cfg: dict, out_dir, resume: bool = False, train_source=None, val_source=None,
                 config_name: str = "config"):
        self.cfg, self.out_dir, self.config_name = cfg, Path(out_dir), config_name
        t = cfg["train"]
        self.rank, self.local_rank, self.world = D.env_world()
        kind = t["device"] if t["device"] != "auto" else ("cuda" if torch.cuda.is_available() else "cpu")
        self.rank, self.local_rank, self.world = D.init_distributed(kind)
        self.device = resolve_device(t["device"], self.local_rank)
        self.main = self.rank == 0
        if t["threads"]:
            torch.set_num_threads(int(t["threads"]))
        self.batch_size = D.per_rank_batch(t["batch_size"], self.world, f"{config_name}")
        torch.manual_seed(cfg["seed"] + self.rank)
        np.random.seed((cfg["seed"] + self.rank) % 2**32)

        self.train_set = build_dataset(cfg, "train", train_source)
        self.val_set = build_dataset(cfg, "val", val_source) if (val_source is not None or cfg["data"]["val"]) else None
        if len(self.train_set) < t["batch_size"]:
            raise fail(config_name, f"the training set has {len(self.train_set)} samples, fewer than "
                                    f"train.batch_size = {t['batch_size']}")
        self.model = build_model(cfg).to(self.device)
        self.memory_format = torch.channels_last if t["channels_last"] else torch.contiguous_format
        self.model.to(memory_format=self.memory_format)  # NHWC: oneDNN's / cuDNN's native layout, no reorders
        self.criterion = build_criterion(cfg)
        self.optimizer, self.scheduler = build_optimizer(cfg, self.model.parameters())
        self.amp = bool(t["amp"]) and self.device.type == "cuda"
        self.cpu_bf16 = bool(t["cpu_bf16"]) and self.device.type == "cpu"  # bfloat16 autocast, no scaler needed
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp)
        # the networks side by side on CPU threads (one process only: DDP expects its own backward)
        net_threads = int(t["net_threads"])
        if net_threads < 1:
            raise fail(config_name, f"train.net_threads must be >= 1, got {t['net_threads']}")
        parallel = net_threads > 1 and self.device.type == "cpu" and self.world == 1
        self.net_pool_size = net_threads - 1 if parallel else 0
        self.net_pool = ThreadPoolExecutor(self.net_pool_size, thread_name_prefix="net") if parallel else None
        self.step, self.best, self.bad_steps, self.history = 0, math.inf, 0, []
        if resume:
            self._resume(self.out_dir / "last.pt")
        elif t["init_weights"]:
            self._init_weights(Path(t["init_weights"]))
        self.ddp = self.model
        if self.world > 1:
            ids = [self.local_rank] if self.device.type == "cuda" else None
            self.ddp = torch.nn.parallel.DistributedDataParallel(self.model, device_ids=ids)
        self.logger = TrainLogger(self.out_dir / "tb", enabled=self.main)
        self.seen = []  # (step, frame names) of this rank, for tests of the data split
        self.loss_history = []  # (step, losses of that step) every log_every steps

    # ------------------------------------------------------------------ state
    def state_dicts(self) -> dict:
        return {n: getattr(self.model, n).state_dict() for n in NETS if getattr(self.model, n) is not None}

    def save(self, name: str, metrics: dict | None = None) -> Path:
        return save_checkpoint(self.out_dir / name, self.state_dicts(), self.cfg, self.step, self.optimizer,
                               self.scheduler, self.scaler, rng_state(), best=self.best, bad_steps=self.bad_steps,
                               metrics=metrics or {})

    def _init_weights(self, path: Path) -> None:
        """Fine-tuning: start every network the config trains from ``path`` (a fresh optimiser and schedule);
        a network the file lacks keeps its random initialisation, with a warning."""
        ckpt = load_checkpoint(path)
        for n in NETS:
            net = getattr(self.model, n)
            if net is None:
                continue
            if n in ckpt["model"]:
                load_state_checked(net, ckpt["model"][n], path, n)
            else:
                warnings.warn(f"{path}: holds no {n} weights; {n} starts from random weights")

    def _resume(self, path: Path) -> None:
        if not path.is_file():
            raise fail(path, "--resume: no last.pt in the output folder (start without --resume)")
        ckpt = load_checkpoint(path)
        for n in NETS:
            net = getattr(self.model, n)
            if net is not None:
                if n not in ckpt["model"]:
                    raise fail(path, f"checkpoint holds no {n} weights but the config trains one")
                load_state_checked(net, ckpt["model"][n], path, n)
        if "optimizer" not in ckpt:
            raise fail(path, "not a training checkpoint (no optimiser state); cannot resume from it")
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.scheduler.load_state_dict(ckpt["scheduler"])
        if "scaler" in ckpt:
            self.scaler.load_state_dict(ckpt["scaler"])
        self.step, self.best, self.bad_steps = int(ckpt["step"]), float(ckpt.get("best", math.inf)), int(ckpt.get("bad_steps", 0))
        if self.world == 1 and "rng" in ckpt:
            set_rng_state(ckpt["rng"])
        else:  # per-rank streams: derive from the step (rank 0's state only was saved)
            torch.manual_seed(self.cfg["seed"] + self.rank + 7919 * self.step)

    # ------------------------------------------------------------------ steps
    def train_step(self, batch: dict) -> dict:
        t, dcfg = self.cfg["train"], self.cfg["data"]
        batch = to_device(batch, self.device)
        self.criterion.pred_branch_factor = float(self.step >= self.cfg["loss"]["pred_branch_start"])
        idle = self.posenet_idle()
        pseudo = make_pseudo_image(batch, dcfg["max_depth"]).contiguous(memory_format=self.memory_format)
        self.optimizer.zero_grad(set_to_none=True)
        if self.net_pool is not None:
            out, losses = self._parallel_nets_step(pseudo, batch, idle)
            loss = losses["loss"]
        else:
            with torch.autocast(self.device.type, enabled=self.amp or self.cpu_bf16):
                out = self.ddp(pseudo, batch["T_init"], posenet_grad=not idle)
            losses = self.criterion(out, batch)
            loss = losses["loss"]
            self.scaler.scale(loss).backward()  # always: every DDP rank must join the gradient all-reduce
        if idle:  # what the full backward gives PoseNet here: exact zeros (momentum and weight decay still act)
            for p in self.model.posenet.parameters():
                if p.requires_grad:  # (a frozen weight gets no gradient from the full backward either)
                    p.grad = torch.zeros_like(p)
        self.scaler.unscale_(self.optimizer)
        clip = t["grad_clip"] if t["grad_clip"] > 0 else math.inf
        grad_norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), clip, foreach=True)
        finite = D.all_true(bool(torch.isfinite(loss)) and (self.amp or bool(torch.isfinite(grad_norm))), self.device)
        if finite:
            self.scaler.step(self.optimizer)
            self.scaler.update()
            self.bad_steps = 0
        else:
            self.optimizer.zero_grad(set_to_none=True)
            self.bad_steps += 1
            warnings.warn(f"step {self.step}: non-finite loss or gradient ({float(loss.detach()):.4g}); step skipped "
                          f"({self.bad_steps} in a row, abort at {t['max_bad_steps']})")
            if self.bad_steps >= t["max_bad_steps"]:
                raise fail(self.config_name, f"{self.bad_steps} non-finite losses in a row at step {self.step}; "
                                             "aborting (try a lower train.lr, train.grad_clip or train.amp=false)")
        self.scheduler.step()
        stats = {k: v.detach() for k, v in losses.items()}
        stats["grad_norm"] = grad_norm.detach()
        return {"stats": stats, "out": out, "batch": batch, "pseudo": pseudo, "finite": finite}

    def _parallel_nets_step(self, pseudo: torch.Tensor, batch: dict, idle: bool):
        """Forward, loss and backward with the networks side by side (``train.net_threads`` > 1, CPU, one
        process): PoseNet, IntensityNet and DepthNet share no weights and their input (the pseudo-image) needs
        no gradient, so each one's forward and backward is an independent graph. Each runs on its own thread
        (the first ``net_threads - 1`` nets on the pool, the rest here, every op single-threaded as before); the
        loss sees detached copies of their outputs, its (small) backward gives the gradients at the outputs,
        which each net's backward then takes on its thread. Same operations on the same values as the joint
        backward: the same gradients (``tests/test_train_speed.py``). Only PoseNet may draw random numbers
        (dropout), and it runs on this thread, so the RNG stream is the one of the serial step."""
        m, grad_on = self.model, torch.is_grad_enabled()
        use_amp = self.amp or self.cpu_bf16
        jobs = [(n, getattr(m, n)) for n in ("intensitynet", "depthnet") if getattr(m, n) is not None]
        jobs.append(("posenet", None))

        def forward(name, net):  # grad mode and autocast are per thread: set them as the caller has them
            with torch.set_grad_enabled(grad_on and not (name == "posenet" and idle)), \
                    torch.autocast(self.device.type, enabled=use_amp):
                if name == "posenet":
                    return dict(m.posenet(pseudo, batch["T_init"]))
                return {"intensitynet": "intensity_logits", "depthnet": "depth"}[name], net(pseudo)

        def backward(roots):
            if roots:
                torch.autograd.backward([r for r, _ in roots], [g for _, g in roots])

        n_pool = self.net_pool_size
        futures = [self.net_pool.submit(forward, *j) for j in jobs[:n_pool]]
        results = [forward(*j) for j in jobs[n_pool:]]
        results = [f.result() for f in futures] + results
        raw = {}
        for r in results:
            raw.update(r if isinstance(r, dict) else {r[0]: r[1]})
        out = {k: (v.detach().requires_grad_() if isinstance(v, torch.Tensor) and v.requires_grad else v)
               for k, v in raw.items()}
        losses = self.criterion(out, batch)
        losses["loss"].backward()  # the loss's own graph: gradients at the nets' outputs
        owner = {"intensity_logits": "intensitynet", "depth": "depthnet"}
        roots = defaultdict(list)
        for k, v in raw.items():
            if out[k] is not v and out[k].grad is not None:
                roots[owner.get(k, "posenet")].append((v, out[k].grad))
        futures = [self.net_pool.submit(backward, roots[n]) for n, _ in jobs[:n_pool]]
        for n, _ in jobs[n_pool:]:
            backward(roots[n])
        for f in futures:
            f.result()
        return out, losses

    def posenet_idle(self) -> bool:
        """Whether no loss of this step depends on PoseNet: the ``T_pred`` terms at factor 0 (before
        ``loss.pred_branch_start``), no pose term and no correspondence term (``loss.match`` trains PoseNet's
        encoders through the cost volume). Then (``train.skip_idle_posenet``, one process: DDP
        expects every gradient from its backward) PoseNet runs without autograd and gets zero gradients, which
        is what its backward computes then (0 x finite), at about a fifth of a step less work."""
        return (bool(self.cfg["train"]["skip_idle_posenet"]) and self.world == 1
                and self.criterion.pred_branch_factor == 0.0 and self.criterion.weight_dict["pose"] == 0.0
                and self.criterion.weight_dict["match"] == 0.0)

    def validate(self) -> dict | None:
        if self.val_set is None:
            return None
        res = None
        if self.main:
            res = evaluate_posenet(self.model.posenet, self.val_set, self.cfg, self.device, self.batch_size,
                                   self.cfg["data"]["num_workers"])
            table = format_table({"initial": res["initial"], f"corrected (step {self.step})": res["corrected"]})
            print(f"\nvalidation at step {self.step} ({res['corrected']['n']} samples)\n{table}", flush=True)
            self.logger.scalars({k: v for k, v in res["corrected"].items() if k != "n"}, self.step, "val")
            self.logger.text("val/table", table, self.step)
        D.barrier()
        return res

    def _loader(self, epoch: int, start: int) -> DataLoader:
        self.train_set.set_epoch(epoch)
        sampler = DistributedSampler(self.train_set, num_replicas=self.world, rank=self.rank, shuffle=True,
                                     seed=self.cfg["seed"], drop_last=True)
        sampler.set_epoch(epoch)
        nw = self.cfg["data"]["num_workers"]
        return DataLoader(self.train_set, batch_sampler=EpochBatches(sampler, self.batch_size, start),
                          num_workers=nw, collate_fn=collate_samples, pin_memory=self.device.type == "cuda",
                          generator=torch.Generator().manual_seed(self.cfg["seed"] * 100003 + epoch),
                          prefetch_factor=4 if nw > 0 else None)

    # ------------------------------------------------------------------ loop
    def run(self, stop_at: int | None = None, max_seconds: float | None = None) -> dict:
        """Train until ``train.iterations`` (or, for tests and time-boxed jobs, until step ``stop_at`` or until
        ``max_seconds`` have passed, saving ``last.pt`` there so that ``--resume`` continues)."""
        cfg, t = self.cfg, self.cfg["train"]
        end = t["iterations"] if stop_at is None else min(stop_at, t["iterations"])
        if self.main:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            (self.out_dir / "config.yaml").write_text(dump_config(cfg))
        steps_per_epoch = len(DistributedSampler(self.train_set, num_replicas=self.world, rank=self.rank,
                                                 drop_last=True)) // self.batch_size
        progress = None
        if self.main and t["progress"]:
            from tqdm import tqdm

            progress = tqdm(total=t["iterations"], initial=self.step, desc="train", dynamic_ncols=True)
        last_val, t0, log_acc = None, time.time(), []
        self.model.train()
        try:
            while self.step < end:
                epoch, start = divmod(self.step, steps_per_epoch)
                for batch in self._loader(epoch, start):
                    self.seen.append((self.step, list(batch["frame"]), list(batch["camera"])))
                    res = self.train_step(batch)
                    self.step += 1
                    log_acc.append(res["stats"])
                    if self.step % t["log_every"] == 0 or self.step == end:  # a sync, so not every step
                        self.loss_history.append((self.step, {k: float(v) for k, v in res["stats"].items()}))
                    if progress is not None:
                        progress.update(1)
                        progress.set_postfix(loss=f"{float(res['stats']['loss']):.4f}",
                                             lr=f"{self.scheduler.get_last_lr()[0]:.2e}")
                    if self.step % t["log_every"] == 0 or self.step == t["iterations"]:
                        self._log(log_acc, res)
                        log_acc = []
                    if self.main and t["image_every"] and self.step % t["image_every"] == 0:
                        self.logger.panels(res["batch"], res["pseudo"], res["out"], self.step)
                    if t["val_every"] and (self.step % t["val_every"] == 0 or self.step == t["iterations"]):
                        val = self.validate()
                        if val is not None:
                            last_val = val
                            score = validation_score(val["initial"], val["corrected"])
                            self.history.append({"step": self.step, "score": score,
                                                 "t_mean_cm": val["corrected"]["t_mean_cm"],
                                                 "r_mean_deg": val["corrected"]["r_mean_deg"]})
                            if score < self.best:
                                self.best = score
                                self.save("best.pt", val["corrected"])
                    # every rank must agree to stop (a wall-clock limit can be reached on one rank first)
                    out_of_time = max_seconds is not None and not D.all_true(time.time() - t0 < max_seconds, self.device)
                    if out_of_time:
                        end = self.step
                    if self.main and (self.step % t["ckpt_every"] == 0 or self.step in (t["iterations"], end)):
                        self.save("last.pt", last_val["corrected"] if last_val else None)
                    if self.step >= end:
                        break
        finally:
            if progress is not None:
                progress.close()
            self.logger.close()
        D.barrier()
        return {"step": self.step, "val": last_val, "history": self.history, "seconds": time.time() - t0}

    def _log(self, acc: list, res: dict) -> None:
        keys = [k for k in acc[-1] if k.startswith("loss") or k in ("grad_norm", "n_points_pred")]
        mean = {k: torch.stack([a[k].float() for a in acc if k in a]).mean() for k in keys}
        mean = D.mean_over_ranks(mean, self.device)
        if self.main:
            err = summarize_errors(calibration_errors(res["out"]["T_pred"].detach().double().cpu().numpy(),
                                                      res["batch"]["T_gt"].double().cpu().numpy()))
            mean.update(batch_t_mean_cm=err["t_mean_cm"], batch_r_mean_deg=err["r_mean_deg"],
                        lr=self.scheduler.get_last_lr()[0])
            self.logger.scalars(mean, self.step)


def train(cfg: dict, out_dir, resume: bool = False, train_source=None, val_source=None,
          config_name: str = "config", stop_at: int | None = None, max_seconds: float | None = None) -> dict:
    """Run (or resume) a training; returns ``{"step", "val", "history", "seconds"}`` (``val`` on rank 0)."""
    trainer = Trainer(cfg, out_dir, resume, train_source, val_source, config_name)
    try:
        result = trainer.run(stop_at, max_seconds)
        result["trainer"] = trainer
        return result
    finally:
        D.cleanup()
