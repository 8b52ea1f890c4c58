"""Does ``robustcalib check`` answer right on drives known to be good and known to be bad?

Each simulated seed is one drive of a new randomized rig (``SimulatedSource(seed, rig="random")``, 12 frames
0.3 s apart at half resolution, as the verdict's tuning runs ``joint_verdict_calibration.py``), checked twice:

* ``good``: the rig's true extrinsic (the right answer is ``yes``);
* ``bad``: the truth decalibrated by exactly 5 cm and 0.5 deg, in a random direction per seed (translation
  direction and rotation axis uniform on the sphere; the right answer is ``off``).

``--kitti-raw N``: the same on the kitti_raw drive (39 frames of /work/shared/data/kitti_raw): once at its
calibration and N times decalibrated by 5 cm / 0.5 deg. The rule's constants (the gain thresholds, the
tolerance) were chosen on the tuning seeds 500-519 with 12 and 7 frames (``--seeds 500-519 --name
check_drives_tune5``, ``--seeds 500-519 --frames 7 --name check_drives_tune7``, then ``--gains --name
check_drives_tune5,check_drives_tune7``); the held-out seeds are 43000-43009 (``check_drives``, and with
``--frames 7`` ``check_drives_held7``); 41000-41009 and 42000-42009 were seen by earlier rules.
``benchmarks/check_rules.py`` compares candidate rules on the stored runs.

Each run is exactly ``robustcalib check``'s: :func:`~robustcalib.evaluation.calibrate.calibrate_camera` with
``learned+joint`` and :func:`~robustcalib.evaluation.check.judge`. Time-boxed (``--max-minutes``: no new run
starts after it); writes ``<out>/<name>.json`` after every run and ``<out>/<name>.md`` at the end.

    nice -n 5 python benchmarks/check_drives.py --seeds 43000-43009 --kitti-raw 5 --max-minutes 60
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from joint_refinement import SHARED, decalibrate  # noqa: E402
from joint_verdict_calibration import CACHE, REPO, seeds_of, signed_error  # noqa: E402

RIGHT = {"good": "yes", "bad": "off"}


def decalibration(rng, t_m: float = 0.05, r_deg: float = 0.5) -> np.ndarray:
    """``(4, 4)`` left perturbation ``dT`` (``T_init = dT @ T_gt``): ``t_m`` metres along a random direction and
    ``r_deg`` about a random axis."""
    from scipy.spatial.transform import Rotation

    u, w = rng.normal(size=3), rng.normal(size=3)
    D = np.eye(4)
    D[:3, :3] = Rotation.from_rotvec(np.radians(r_deg) * w / np.linalg.norm(w)).as_matrix()
    D[:3, 3] = t_m * u / np.linalg.norm(u)
    return D


def run_one(label, frames, cam, T_gt, kind, T_init, ctx) -> dict:
    from robustcalib.evaluation.calibrate import calibrate_camera
    from robustcalib.evaluation.check import judge

    t0 = time.perf_counter()
    e = calibrate_camera(decalibrate(frames, cam, T_init), cam, "learned+joint", ctx)
    j = judge(e)
    # what judge reads, so that --rescore can replay a changed rule on the stored runs
    kept = {k: e[k] for k in ("status", "reason", "frames_used", "candidate_correction", "folds", "cost") if k in e}
    kept["heldout"] = ({k: e["heldout"][k] for k in ("t", "fold_means", "improvement", "stderr", "per_frame")
                        if k in e["heldout"]} if "heldout" in e else {})
    kept["uncertainty"] = ({k: e["uncertainty"][k] for k in ("sigma_cm", "sigma_deg", "sigma_sandwich_cm",
                                                              "sigma_sandwich_deg", "sigma_jackknife_cm",
                                                              "sigma_jackknife_deg", "positive_definite")
                            if k in e["uncertainty"]} if "uncertainty" in e else {})
    row = {"set": label, "kind": kind, "answer": j["answer"], "right": j["answer"] == RIGHT[kind],
           "status": e["status"], "views": j["views"], "t": j["t"], "gain": j["gain"], "move": j["move"],
           "sigma": j["sigma"],
           "sentence": j["sentence"], "initial": signed_error(T_init, T_gt),
           "candidate": signed_error(e["T_cam_lidar_candidate"], T_gt), "time_s": time.perf_counter() - t0,
           "frames": len(frames), "entry": kept}
    print(f"{label} {kind}: {row['answer']:>11} ({'right' if row['right'] else 'WRONG'}) t {row['t']:.2f} "
          f"views {row['views']} move {j['move']['translation_cm']:.1f} cm / {j['move']['rotation_deg']:.2f} deg "
          f"[{row['time_s']:.0f} s]", flush=True)
    return row


def rescore(data: dict) -> dict:
    """Every stored run re-judged with the library's current rule (the candidates do not depend on it)."""
    from robustcalib.evaluation import check

    for r in data["rows"]:
        j = check.judge(r["entry"])
        r.update(answer=j["answer"], right=j["answer"] == RIGHT[r["kind"]], sentence=j["sentence"], gain=j["gain"])
    data["meta"].update(rule_of(check), rescored=True)
    return data


def rule_of(check) -> dict:
    """The rule's constants, for the tables."""
    return {"gain_off": check.GAIN_OFF, "gain_yes": check.GAIN_YES, "t_min": check.T_MIN}


def choose_gains(rows: list, margin: float = 2.0) -> dict:
    """The rule's gain thresholds from tuning runs (stored entries, good and bad): ``GAIN_YES`` the largest held-back
    gain of a good run rounded up to 1e-4; ``GAIN_OFF`` ``margin`` times that (a false alarm needs twice the gain any
    right tuning rig showed), lowered to the smallest bad gain above ``GAIN_YES`` (rounded down to 1e-4) should that
    be smaller. Between the two: cannot tell."""
    from robustcalib.evaluation import check

    gains = {k: sorted(check.judge(r["entry"])["gain"] for r in rows if r["kind"] == k) for k in ("good", "bad")}
    g_yes = float(np.ceil(max(gains["good"]) * 1e4) / 1e4)
    above = [g for g in gains["bad"] if g > g_yes]
    g_off = min(margin * g_yes, float(np.floor(min(above) * 1e4) / 1e4) if above else np.inf)
    return {"gain_yes": g_yes, "gain_off": max(g_off, g_yes), "good_max": max(gains["good"]),
            "bad_below_yes": [g for g in gains["bad"] if g <= g_yes], "bad_min_above": min(above) if above else None,
            "gains": gains}


def replay_tuning(out: Path) -> str:
    """The rule on the joint verdict's tuning runs (seeds 500-519: ``null`` = good, ``pert`` = bad, up to 10 cm /
    1 deg): each run's candidate correction rebuilt from its stored errors (``D = E_cand inv(E_init)``)."""
    from robustcalib.evaluation import check
    from robustcalib.evaluation.calibrate import correction_of
    from robustcalib.geometry.transforms import pose_to_matrix_np

    def E(err):
        e = np.asarray(err, float)
        return pose_to_matrix_np(np.r_[e[:3] / 100, np.radians(e[3:])])

    data = json.loads((out / "joint_verdict_tune.json").read_text())
    rows = []
    for r in data["rows"]:
        entry = {"status": r["status"], "frames_used": r["frames_used"], "heldout": r["heldout"],
                 "candidate_correction": correction_of(E(r["candidate"]), E(r["initial"])),
                 "uncertainty": {"sigma_cm": r["sigma"][:3], "sigma_deg": r["sigma"][3:]}}
        j = check.judge(entry)
        kind = "good" if r["kind"] == "null" else "bad"
        rows.append({"set": f"sim seed {r['seed']}", "kind": kind, "answer": j["answer"], "right": j["answer"] == RIGHT[kind],
                     "status": r["status"], "views": j["views"], "t": j["t"], "gain": j["gain"], "move": j["move"],
                     "time_s": r["time_s"]})
    meta = {"command": "python benchmarks/check_drives.py --replay-tuning", "total_s": 0.0, "threads": 1,
            **rule_of(check),
            "bad": "a +-10 cm / +-1 deg draw", "note": ("The tuning runs (seeds 500-519, 12 frames; bad = +-10 cm / +-1 deg draws, not 5 cm / 0.5 deg) "
                     "replayed from joint_verdict_tune.json (an earlier run of the pipeline on the same seeds); the gain thresholds "
                     "were chosen on check_drives_tune5 (the same seeds at the truth and at 5 cm / 0.5 deg).")}
    text = table(rows, {**meta, "sim_label": "simulated (tuning seeds 500-519)"})
    (out / "check_drives_tuning.md").write_text(text)
    return text


def kitti_group(row: dict, meta: dict) -> str | None:
    """The table group of a kitti_raw run (None for a simulated one): ``meta["kitti_new_from"]`` (a draw number), when
    set, splits the draws seen before the rule from the draws run after it."""
    if not row["set"].startswith("kitti_raw"):
        return None
    new = meta.get("kitti_new_from")
    draw = int(row["set"].split()[-1]) if " draw " in row["set"] else 0
    if new is None:
        return "kitti_raw"
    return f"kitti_raw (draws {new}+, run after the rule)" if draw >= new else f"kitti_raw (seen: truth, draws 1-{new - 1})"


def table(rows: list, meta: dict) -> str:
    note = f" {meta['note']}" if meta.get("note") else ""
    timing = (f"{meta['total_s']:.0f} s, {meta['threads']} thread(s); the machine was shared" if meta["total_s"]
              else "no new runs")
    rule = (f"GAIN_OFF {meta['gain_off']:.1e}, GAIN_YES {meta['gain_yes']:.1e}, T_MIN {meta['t_min']:g}" if "gain_off" in meta
            else f"T_OFF {meta['t_off']:g}, T_LEAN {meta.get('t_lean', 'none')}, tolerance {meta['tolerance_cm']:g} cm / "
                 f"{meta['tolerance_deg']:g} deg")
    bad = meta.get("bad", "the truth decalibrated by 5 cm / 0.5 deg in a random direction")
    out = [f"Command: `{meta['command']}` ({timing}). Each run is `robustcalib check`'s rule "
           f"(`robustcalib.evaluation.check`, {rule}, chosen on tuning seeds 500-519); good = the true extrinsic "
           f"(right answer: yes), bad = {bad} (right answer: off).{note}", "",
           "| data | kind | runs | right | yes | off | cannot tell |", "|---|---|---|---|---|---|---|"]
    groups = {}
    for r in rows:
        groups.setdefault((kitti_group(r, meta) or meta.get("sim_label", "simulated (held-out seeds)"), r["kind"]),
                          []).append(r)
    for (data, kind), rs in groups.items():
        n = {a: sum(r["answer"] == a for r in rs) for a in ("yes", "off", "cannot_tell")}
        out.append(f"| {data} | {kind} | {len(rs)} | {sum(r['right'] for r in rs)} | {n['yes']} | {n['off']} | "
                   f"{n['cannot_tell']} |")
    out += ["", "| drive | kind | answer | joint status | views | t | held-back gain (1e-4) | best fit moves cm / deg | s |",
            "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        gain = f"{r['gain'] * 1e4:.1f}" if r.get("gain") is not None else "-"
        out.append(f"| {r['set']} | {r['kind']} | {r['answer']} | {r['status']} | {r['views']} | {r['t']:.2f} | {gain} | "
                   f"{r['move']['translation_cm']:.1f} / {r['move']['rotation_deg']:.2f} | {r['time_s']:.0f} |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", default="43000-43009", help="simulated drives (held-out: 43000-43009; tuning: 500-519)")
    p.add_argument("--frames", type=int, default=12)
    p.add_argument("--kitti-raw", type=int, default=0, help="also kitti_raw: at the truth and N decalibrations")
    p.add_argument("--kitti-draws", default="", help="with --kitti-raw: run only these draws (a list: 2,5 or a "
                   "range; 0 is the truth), to rerun them")
    p.add_argument("--kinds", default="good,bad", help="which checks per simulated drive (good, bad or both)")
    p.add_argument("--max-minutes", type=float, default=60.0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--name", default="check_drives")
    p.add_argument("--resume", action="store_true", help="keep the runs of <out>/<name>.json and add the missing ones "
                                                         "(a time-boxed run continued)")
    p.add_argument("--tables-only", action="store_true", help="rewrite <out>/<name>.md from the stored .json")
    p.add_argument("--rescore", action="store_true", help="with --tables-only: re-judge the stored runs with the "
                                                          "library's current rule")
    p.add_argument("--gains", action="store_true", help="print the gain thresholds that <out>/<name>.json's runs "
                   "choose (run it on the tuning runs: --name check_drives_tune5,check_drives_tune7)")
    p.add_argument("--replay-tuning", action="store_true", help="replay the rule on the verdict's tuning runs "
                   "(seeds 500-519, joint_verdict_tune.json) -> <out>/check_drives_tuning.md")
    args = p.parse_args(argv)
    path, md = Path(args.out) / f"{args.name}.json", Path(args.out) / f"{args.name}.md"
    if args.replay_tuning:
        print(replay_tuning(Path(args.out)))
        return 0
    if args.gains:  # --name may list several stored sets (the tuning sets: check_drives_tune5,check_drives_tune7)
        c = choose_gains([r for n in args.name.split(",") for r in
                          json.loads((Path(args.out) / f"{n}.json").read_text())["rows"]])
        print(f"GAIN_YES {c['gain_yes']:.1e} (largest good gain {c['good_max']:.2e}); GAIN_OFF {c['gain_off']:.1e} "
              f"(smallest bad gain above it {c['bad_min_above']}); {len(c['bad_below_yes'])} bad run(s) at or below "
              f"GAIN_YES: {['%.2e' % g for g in c['bad_below_yes']]}")
        print("good gains:", ["%.1e" % g for g in c["gains"]["good"]])
        print("bad gains:", ["%.1e" % g for g in c["gains"]["bad"]])
        return 0
    if args.tables_only:
        data = json.loads(path.read_text())
        if args.rescore:
            data = rescore(data)
            path.write_text(json.dumps(data, indent=1))
        md.write_text(table(data["rows"], data["meta"]))
        return 0
    import numba
    import torch

    from robustcalib.evaluation import check
    from robustcalib.evaluation.calibrate import load_context

    torch.set_num_threads(args.threads)
    numba.set_num_threads(args.threads)
    ctx, started, rows = load_context(None), time.perf_counter(), []
    command = " ".join(["python", os.path.relpath(__file__, REPO), *(argv if argv is not None else sys.argv[1:])])
    earlier = json.loads(path.read_text()) if args.resume and path.is_file() else None
    if earlier:
        rows = earlier["rows"]
        command = f"{earlier['meta']['command']}` + `{command}"
        started -= earlier["meta"]["total_s"]
    done = {(r["set"], r["kind"]) for r in rows}
    meta = {"command": command,
            "machine": platform.machine(), "threads": args.threads, **rule_of(check),
            "checkpoint": os.path.relpath(Path(ctx.checkpoint).resolve(), REPO), "stopped_early": False}
    if earlier:  # what the earlier run's tables said about its sets (which served which purpose)
        meta.update({k: earlier["meta"][k] for k in ("note", "sim_label") if k in earlier["meta"]})

    def save():
        meta["total_s"] = time.perf_counter() - started
        Path(args.out).mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))

    def time_left() -> bool:
        if (time.perf_counter() - started) / 60 < args.max_minutes:
            return True
        meta["stopped_early"] = True
        return False

    jobs = []
    if args.kitti_raw:
        jobs.append(("kitti_raw", None))
    jobs += [("sim", s) for s in seeds_of(args.seeds)]
    for kind_of_set, seed in jobs:
        if not time_left():
            break
        label0 = "kitti_raw" if kind_of_set == "kitti_raw" else f"sim seed {seed}"
        runs = 1 + args.kitti_raw if seed is None else len(args.kinds.split(","))
        if earlier and sum(r["set"] == label0 or r["set"].startswith(label0 + " draw") for r in rows) == runs:
            continue  # --resume: every run of this drive is stored
        if kind_of_set == "kitti_raw":
            from robustcalib.data.sources import open_source

            src = open_source(f"kitti-raw:{SHARED / 'kitti_raw' / '2011_09_26'}")
            label, rng, n_bad = "kitti_raw", np.random.default_rng(2028), args.kitti_raw
        else:
            from robustcalib.sim.source import SimulatedSource

            src = SimulatedSource(seed=seed, n_frames=args.frames, rig="random", render_scale=0.5, dt=0.3,
                                  cache_dir=CACHE)
            label, rng, n_bad = f"sim seed {seed}", np.random.default_rng([seed, 0xC4EC]), 1
        frames = [src[i] for i in range(len(src))]
        cam = next(iter(frames[0].images))
        T_gt = np.asarray(frames[0].cameras[cam].T_cam_lidar)
        plan = [("good", T_gt)] + [("bad", decalibration(rng) @ T_gt) for _ in range(n_bad)]
        for k, (kind, T_init) in enumerate(plan):
            tag = label if n_bad == 1 or kind == "good" else f"{label} draw {k}"
            if (tag, kind) in done or (seed is not None and kind not in args.kinds.split(",")):
                continue
            if seed is None and args.kitti_draws and k not in {d for part in args.kitti_draws.split(',') for d in seeds_of(part)}:
                continue  # --kitti-draws: only these (0: the truth); the generator still draws every one in order
            if not time_left():
                break
            rows.append(run_one(tag, frames, cam, T_gt, kind, T_init, ctx))
            save()
    save()
    md.write_text(table(rows, meta))
    print(md.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
