"""Training throughput (issue 13 item 2): samples/s of ``robustcalib train`` for a config, the legacy path
(``data.fast_path=false``, NCHW, the full PoseNet backward, one network after the other, CorrelationPoseNet's cost
volume by the torch loop instead of the numba kernel) against the default one, measured in ONE run on the same machine, and where a step's time goes.

Data: a small simulated set (``--frames`` frames at the training scale 0.3, 4 frames per street, like
``benchmarks/train_default.py``) written once to ``~/.cache/robustcalib/bench_data`` with the same code as
``robustcalib simulate``. Each variant is a full :class:`~robustcalib.engine.train.Trainer` (its own loader,
model, optimiser; same seed). After one warm-up epoch (the frame caches fill), the variants run in alternating
chunks of ``--chunk`` steps, so that a change of load on the shared CPU hits both alike; samples/s = batch /
median step time (step time = waiting for the batch + ``Trainer.train_step``). The split of the step comes from
timers around the pieces (hooks on the networks, the criterion and the optimiser; backward = the rest of
``train_step``), and a torch.profiler table of the top operators of a few steps of the default path.

Two clocks: wall time, and the process's CPU time (all its threads). With one thread the two agree on an idle
CPU; a variant that uses the second core (``--threads N``: torch intra-op threads; ``--net-threads N``: the
networks side by side, ``train.net_threads``) gains wall time only: its CPU time per step does not shrink, and
its wall time depends on the other core being free (print ``uptime`` beside the numbers). Each variant's steps
run at its own torch thread count (``torch.set_num_threads`` is process-wide: it is re-set before each step).

Two phases are timed separately (``--phases``): before ``loss.pred_branch_start`` ("idle": no loss uses PoseNet, so
``train.skip_idle_posenet`` applies) and after it ("active", ``loss.pred_branch_start=0``).

    python benchmarks/bench_train.py [--config configs/default_sim.yaml] [--steps 240] [--phases idle,active] [--quick]
                                     [--bf16] [--threads 2] [--net-threads 2] [--interop 1]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import torch

CACHE = Path(os.environ.get("ROBUSTCALIB_CACHE", Path.home() / ".cache" / "robustcalib")) / "bench_data"
PHASES = ("data", "pseudo-image", "posenet fwd", "dense nets fwd", "loss (sampling)", "backward + clip", "optimizer")


def ensure_data(frames: int, scale: float = 0.3, seed: int = 0) -> Path:
    """``CACHE/train_<frames>_s<scale>[_seed<seed>]/rig.yaml``, simulated once (4 frames per street), i.e.
    ``robustcalib simulate --seed SEED --frames N --render-scale 0.3 --frames-per-scene 4 --workers 2``."""
    from robustcalib.sim.parallel import simulate_to_rig
    from robustcalib.sim.source import SimulatedSource

    out = CACHE / (f"train_{frames}_s{scale}" + (f"_seed{seed}" if seed else ""))
    if not (out / "rig.yaml").is_file():
        simulate_to_rig(out, SimulatedSource(seed, frames, render_scale=scale, frames_per_scene=4), workers=2)
    return out / "rig.yaml"


class Timers:
    """Accumulates the process's CPU time (all its threads: torch's intra-op workers count) per phase of the
    current step (``begin``/``end`` pairs, not nested). CPU, not wall time: on a shared CPU the wall time also
    counts the time other processes held the core; with N torch threads the CPU time adds up all N."""

    def __init__(self):
        self.t, self._start = defaultdict(float), {}

    def begin(self, key):
        self._start[key] = time.process_time()

    def end(self, key):
        self.t[key] += time.process_time() - self._start.pop(key)

    @contextlib.contextmanager
    def span(self, key):
        self.begin(key)
        try:
            yield
        finally:
            self.end(key)


def instrument(trainer, timers: Timers) -> None:
    """Timers around the pieces of ``train_step`` (hooks: no change to what runs)."""
    import robustcalib.engine.train as train_mod

    model = trainer.model
    nets = (("posenet", "posenet fwd"), ("intensitynet", "dense nets fwd"), ("depthnet", "dense nets fwd"))
    if trainer.net_pool is not None:  # networks side by side (train.net_threads > 1): their spans overlap on
        nets = ()                     # threads, so they are timed together with the backward
    for name, key in nets:
        net = getattr(model, name, None)
        if net is not None:
            net.register_forward_pre_hook(lambda *_, k=key: timers.begin(k))
            net.register_forward_hook(lambda *_, k=key: timers.end(k))
    trainer.criterion.register_forward_pre_hook(lambda *_: timers.begin("loss (sampling)"))
    trainer.criterion.register_forward_hook(lambda *_: timers.end("loss (sampling)"))
    trainer.optimizer.register_step_pre_hook(lambda *_: timers.begin("optimizer"))
    trainer.optimizer.register_step_post_hook(lambda *_: timers.end("optimizer"))
    if not getattr(train_mod, "_bench_wrapped", False):
        inner = train_mod.make_pseudo_image

        def timed(*a, **k):
            with train_mod._bench_timers.span("pseudo-image"):
                return inner(*a, **k)
        train_mod.make_pseudo_image, train_mod._bench_wrapped = timed, True
    trainer._bench_timers = timers


def batches(trainer):
    """Endless batches of the trainer's own loader (epoch after epoch, as ``Trainer.run`` iterates)."""
    epoch = 0
    while True:
        yield from trainer._loader(epoch, 0)
        epoch += 1


PHASE_HELP = {"idle": "before loss.pred_branch_start (PoseNet in no loss: the config's pred_branch_start, above "
                      "the steps run here)", "active": "from loss.pred_branch_start on (loss.pred_branch_start=0)"}
LEGACY = ["data.fast_path=false", "train.channels_last=false", "train.skip_idle_posenet=false", "train.net_threads=1"]


def TORCH_LOOP(a, b) -> bool:  # noqa: N802 (a constant of the script, named as one)
    """``posenet_corr._kernel_applies`` of the legacy path: never the kernel."""
    return False


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/default_sim.yaml")
    ap.add_argument("--steps", type=int, default=240, help="timed steps per variant and phase")
    ap.add_argument("--chunk", type=int, default=20, help="steps per variant before switching")
    ap.add_argument("--frames", type=int, default=48, help="simulated training frames")
    ap.add_argument("--profile-steps", type=int, default=10)
    ap.add_argument("--phases", default="idle,active", help="training phases to time: idle (before "
                    "loss.pred_branch_start: PoseNet in no loss), active (after)")
    ap.add_argument("--quick", action="store_true", help="20 timed steps per variant and phase (checks the script)")
    ap.add_argument("--bf16", action="store_true", help="also time the opt-in bfloat16 autocast (train.cpu_bf16)")
    ap.add_argument("--threads", default="", help="also time the default path at these train.threads (comma "
                    "separated, e.g. 2 or auto); each variant's step runs at its own torch thread count")
    ap.add_argument("--net-threads", default="", help="also time the default path at these train.net_threads "
                    "(comma separated): the networks side by side on threads")
    ap.add_argument("--interop", type=int, default=None, help="torch.set_num_interop_threads first (all variants)")
    ap.add_argument("overrides", nargs="*", help="config overrides for both variants (key=value)")
    args = ap.parse_args(argv)
    steps = 20 if args.quick else args.steps
    phases = args.phases.split(",")
    if set(phases) - set(PHASE_HELP):
        raise SystemExit(f"--phases: unknown {sorted(set(phases) - set(PHASE_HELP))} (known: idle, active)")
    rig = ensure_data(args.frames)
    variants = {"legacy (" + " ".join(LEGACY) + ")": LEGACY,
                "default (data.fast_path, channels_last, skip_idle_posenet, the config's net_threads)": []}
    if args.bf16:
        variants["opt-in (default + train.cpu_bf16=true)"] = ["train.cpu_bf16=true"]
    for n in filter(None, args.net_threads.split(",")):
        variants[f"net-threads-{n} (default + train.net_threads={n})"] = [f"train.net_threads={n}"]
    for n in filter(None, args.threads.split(",")):
        variants[f"threads-{n} (default + train.threads={n} train.net_threads=1)"] = [f"train.threads={n}",
                                                                                "train.net_threads=1"]
    if args.interop:
        torch.set_num_interop_threads(args.interop)
    summary, table = [], None
    for i, phase in enumerate(phases):
        extra = ["loss.pred_branch_start=0"] if phase == "active" else []
        lines, table = measure_phase(args, rig, variants, steps, extra, f"phase {phase}: {PHASE_HELP[phase]}",
                                     profile=i == len(phases) - 1)
        summary += lines
    print("\nsummary (samples/s against legacy, per phase):\n" + "\n".join("  " + s for s in summary))
    print(table)


def measure_phase(args, rig, variants: dict, steps: int, phase_overrides: list, title: str, profile: bool) -> list:
    """Time every variant for one training phase (interleaved chunks); print the split; return ratio lines."""
    import robustcalib.engine.train as train_mod
    import robustcalib.models.posenet_corr as posenet_corr
    from robustcalib.config import load_config

    kernel_rule = posenet_corr._kernel_applies
    from robustcalib.engine.train import Trainer

    trainers, timers, times, walls, nthreads = {}, {}, defaultdict(list), defaultdict(list), {}
    split = defaultdict(lambda: defaultdict(list))
    tmp = tempfile.TemporaryDirectory()
    for label, extra in variants.items():
        cfg = load_config(args.config, ["train.val_every=0", "train.image_every=0", "train.progress=false",
                                        "train.ckpt_every=1000000", *args.overrides, *phase_overrides, *extra])
        # the same simulated frames for every config (a `mix` or simulator config reads them as a rig)
        cfg["data"]["source"], cfg["data"]["train"] = "rig", {"path": str(rig), "cache": True}
        cfg["data"]["val"] = {}
        trainers[label] = Trainer(cfg, Path(tmp.name) / label.split()[0], config_name=args.config)
        nthreads[label] = torch.get_num_threads()  # what this Trainer set (process-wide: re-set before each step)
        timers[label] = Timers()
        instrument(trainers[label], timers[label])
    cfg = next(iter(trainers.values())).cfg
    batch_size = cfg["train"]["batch_size"]
    iters = {k: batches(t) for k, t in trainers.items()}
    losses = defaultdict(list)

    def one_step(label, record: bool):
        tr, tm = trainers[label], timers[label]
        train_mod._bench_timers = tm
        torch.set_num_threads(nthreads[label])
        tm.t.clear()
        # the legacy path is the code before issue 13, so CorrelationPoseNet's cost volume runs the torch loop there
        # (not the numba kernel: benchmarks/bench_correlation.py); process-wide, so set per step and restored
        posenet_corr._kernel_applies = TORCH_LOOP if label.startswith("legacy") else kernel_rule
        try:
            t0, c0 = time.perf_counter(), time.process_time()
            with tm.span("data"):
                batch = next(iters[label])
            res = tr.train_step(batch)
            wall, total = time.perf_counter() - t0, time.process_time() - c0
        finally:
            posenet_corr._kernel_applies = kernel_rule
        tr.step += 1
        losses[label].append(float(res["stats"]["loss"]))
        if record:
            times[label].append(total)
            walls[label].append(wall)
            named = sum(v for k, v in tm.t.items())
            tm.t["backward + clip"] = total - named
            for k in PHASES:
                split[label][k].append(tm.t.get(k, 0.0))

    warm = len(trainers[next(iter(trainers))].train_set) // batch_size + 2  # one epoch: the caches fill
    for label in trainers:
        for _ in range(warm):
            one_step(label, False)
    t_start = time.time()
    done = 0
    while done < steps:
        n = min(args.chunk, steps - done)
        for label in trainers:
            for _ in range(n):
                one_step(label, True)
        done += n
    elapsed = time.time() - t_start
    start = cfg["loss"]["pred_branch_start"]
    if phase_overrides == [] and any(tr.step > start for tr in trainers.values()):
        raise SystemExit(f"the idle phase ran past loss.pred_branch_start = {start}: fewer --steps")

    d, t = cfg["data"], cfg["train"]
    print(f"\n=== {title}")
    print(f"config {args.config}: batch {batch_size}, {d['image_size'][0]}x{d['image_size'][1]}, max_points "
          f"{d['max_points']}, posenet {cfg['model']['posenet']['backbone']}, data.num_workers {d['num_workers']}, "
          f"train.threads {t['threads']} (torch threads per variant {sorted(set(nthreads.values()))}, interop "
          f"{torch.get_num_interop_threads()}); data: {args.frames} simulated frames at scale 0.3 ({rig})")
    print(f"{steps} timed steps per variant after {warm} warm-up steps, alternating chunks of {args.chunk}; "
          f"{elapsed:.0f} s; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; "
          f"{time.strftime('%Y-%m-%d %H:%M')}")
    rates, wall_rates = {}, {}
    for label in trainers:
        med, wmed = statistics.median(times[label]), statistics.median(walls[label])
        rates[label], wall_rates[label] = batch_size / med, batch_size / wmed
        print(f"\n{label} [{nthreads[label]} torch thread(s)]: median step {med * 1e3:.1f} ms CPU -> "
              f"{rates[label]:.2f} samples/s per CPU-second; "
              f"wall {wmed * 1e3:.1f} ms -> {wall_rates[label]:.2f} samples/s")
        for k in PHASES:
            m = statistics.mean(split[label][k])
            print(f"  {k:18s} {m * 1e3:8.1f} ms CPU ({100 * m / statistics.mean(times[label]):4.1f} % of the mean step)")
    old = list(trainers)[0]
    phase = title.split(":")[0]
    summary = []
    for label in list(trainers)[1:]:
        line = (f"ratio samples/s {label.split()[0]} / legacy, {phase}: {rates[label] / rates[old]:.2f} (CPU time), "
                f"{wall_rates[label] / wall_rates[old]:.2f} (wall time)")
        print("\n" + line)
        summary.append(line)
    ref = losses[old][:warm]
    for label in list(trainers)[1:]:
        diff = max(abs(a - b) / max(abs(a), 1e-12) for a, b in zip(ref, losses[label][:warm]))
        print(f"same seed, first {warm} steps (the warm-up, same initial weights and samples): max relative loss "
              f"difference {label.split()[0]} vs legacy {diff:.1e} (first step {abs(ref[0] - losses[label][0]):.1e} abs)")
    if profile:
        from torch.profiler import ProfilerActivity, profile as torch_profile

        label_new = list(trainers)[1]
        with torch_profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(args.profile_steps):
                one_step(label_new, False)
        table = prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15, max_name_column_width=40)
        table = (f"\ntorch.profiler, {args.profile_steps} steps of the default path ({phase}), top operators by "
                 f"self CPU time:\n{table}")
    tmp.cleanup()
    return summary, table if profile else None


if __name__ == "__main__":
    main()
