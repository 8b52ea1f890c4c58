"""Bias of the joint cost where the truth is exact: simulated randomized-rig drives started at the true extrinsic.

For each seed (one drive: ``SimulatedSource(seed, rig="random")``, ``--frames`` frames ``--dt`` s apart) and each
configuration of the cost (:data:`CONFIGS`: the default, NID alone, the edge term alone, point count, histogram
bins, final blur, image resolution, equalisation, the image margin, occlusion), the frames are prepared at the
TRUE extrinsic and two things are measured, per axis (tx, ty, tz in cm; rx, ry, rz in deg):

* ``profile``: the cost along each axis through the truth (``--profile-half`` units either side, 1 unit =
  1 cm / 0.1 deg, at the finest blur level of the schedule), and the minimum of a parabola through the lowest
  grid point and its neighbours. It shows where the cost's minimum lies, without optimiser noise (but one axis at
  a time: a valley across axes is not followed);
* ``minimise``: ``robustcalib.methods.joint.minimise`` from the truth (one start, the library's schedule ending at
  the configuration's blur): where the optimiser ends. An unbiased cost leaves it at the truth up to noise.

Tables: the mean |displacement| per axis over the seeds (and the mean signed one: a shared sign is a systematic
bias, a mean near 0 with a large |mean| is noise). The tuning seeds (default 500-509, as the library's constants)
may be used to choose a change; the held-out seeds (600-609) report it.

    python benchmarks/joint_bias.py --seeds 500-509 --name joint_bias_tune --max-minutes 20
    python benchmarks/joint_bias.py --seeds 600-609 --configs default,nid_only --name joint_bias_heldout
    python benchmarks/joint_bias.py --tables-only --name joint_bias_tune

Resumable (``--resume`` keeps the (seed, config) rows already stored). Writes ``<out>/<name>.json`` and
``<out>/<name>.md`` (and, with ``--docs``, a copy of the tables as ``docs/results/<name>.md``).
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

REPO = Path(__file__).resolve().parents[1]
AXES = ("tx", "ty", "tz", "rx", "ry", "rz")
CACHE = Path.home() / ".cache" / "robustcalib" / "joint_bias_sim"
#: Per axis, one unit in cm / deg (the optimiser's units: 1 cm, 0.1 deg).
PHYS = np.array([1.0, 1.0, 1.0, 0.1, 0.1, 0.1])
#: The seed that stands for the kitti_raw drive (``--set kitti_raw``).
KITTI = -1

#: name -> dict(prepare=prepare_frame kwargs, cost=JointCost kwargs, source=SimulatedSource kwargs, blur=final
#: blur px, what=one line). The default is the library's (10k points, 32 bins, blur 1 px, render_scale 0.5,
#: equalised, margin -0.03, occlusion cell 4, edge weight 0.005).
CONFIGS = {
    "default": dict(what="the library's cost (NID + 0.005 x edge)"),
    "nid_only": dict(cost=dict(edge_weight=0.0), what="NID alone (edge weight 0)"),
    "edge_only": dict(cost=dict(edge_weight=1.0, nid_weight=0.0), what="the depth-edge term alone"),
    "points_2k": dict(prepare=dict(max_points=2000), what="at most 2000 points per frame"),
    "points_5k": dict(prepare=dict(max_points=5000), what="at most 5000 points per frame"),
    "points_all": dict(prepare=dict(max_points=None), what="every point that reaches the image"),
    "bins_16": dict(cost=dict(bins=16), what="16 histogram bins"),
    "bins_64": dict(cost=dict(bins=64), what="64 histogram bins"),
    "blur_0.5": dict(blur=0.5, what="final blur 0.5 px"),
    "blur_2": dict(blur=2.0, what="final blur 2 px"),
    "res_0.25": dict(source=dict(render_scale=0.25), what="image resolution x0.25 (160 px wide)"),
    "res_1.0": dict(source=dict(render_scale=1.0), what="image resolution x1.0 (1280 px wide)"),
    "no_equalise": dict(prepare=dict(equalise=False), what="grey and intensity scaled, not rank-equalised"),
    "margin_0": dict(prepare=dict(margin=0.0), what="image margin 0 (points inside the image at the truth)"),
    "margin_-0.1": dict(prepare=dict(margin=-0.1), what="image margin -0.1 (image shrunk by 10 %)"),
    "margin_+0.1": dict(prepare=dict(margin=0.1), what="image margin +0.1 (points up to 10 % outside)"),
    "no_occlusion": dict(prepare=dict(occlusion_cell=0), what="no occlusion mask"),
    "midpoint": dict(cost=dict(edge_mode="midpoint"), what="edge term at the midpoint of silhouette and background"),
    "midpoint_only": dict(cost=dict(edge_mode="midpoint", edge_weight=1.0, nid_weight=0.0),
                          what="the midpoint edge term alone"),
    "miller_madow": dict(cost=dict(estimator="miller_madow"), what="NID entropies Miller-Madow bias-corrected"),
    "miller_madow_margin_+0.1": dict(cost=dict(estimator="miller_madow"), prepare=dict(margin=0.1),
                                     what="Miller-Madow with points up to 10 % outside the image"),
    "edge_0.0025": dict(cost=dict(edge_weight=0.0025), what="edge weight 0.0025 (half the library's)"),
    "edge_0.01": dict(cost=dict(edge_weight=0.01), what="edge weight 0.01 (twice the library's)"),
    "edge_0.02": dict(cost=dict(edge_weight=0.02), what="edge weight 0.02 (4x the library's)"),
    "frames_4": dict(frames=4, what="the first 4 frames of the drive (noise falls with frames, a bias does not)"),
    "frames_24": dict(frames=24, what="24 frames (the drive continued)"),
    "oracle_intensity": dict(oracle=True, what="diagnostic: each point's intensity replaced by the raw image's grey "
                             "at its true pixel (a perfectly matched modality: what is left is geometry, estimator "
                             "and optimiser)"),
    "oracle_local_4x4_b8": dict(oracle=True, cost=dict(tiles=(4, 4), bins=8),
                                what="diagnostic: local_4x4_b8 on the oracle intensity"),
    "inorm_range": dict(inorm="range", what="intensity rank-equalised within each of 8 range bands (not over the frame)"),
    "inorm_beam_range": dict(inorm="beam_range", what="intensity divided by the median of its beam (0.4 deg elevation "
                             "band) and range band, then equalised"),
    "local_8x4_b8_fine": dict(cost=dict(tiles=(8, 4), bins=8, tile_sigma=1.0),
                              what="local_8x4_b8 at the finest blur level only (the coarser levels: one 8-bin "
                              "histogram per frame)"),
    "local_2x2": dict(cost=dict(tiles=(2, 2), bins=16), what="local NID: one 16-bin histogram per tile of a 2 x 2 grid"),
    "local_4x4": dict(cost=dict(tiles=(4, 4), bins=16), what="local NID: one 16-bin histogram per tile of a 4 x 4 grid"),
    "local_4x4_b8": dict(cost=dict(tiles=(4, 4), bins=8), what="local NID: one 8-bin histogram per tile of a 4 x 4 grid"),
    "local_4x4_b32": dict(cost=dict(tiles=(4, 4)), what="local NID: one 32-bin histogram per tile of a 4 x 4 grid"),
    "local_8x4_b8": dict(cost=dict(tiles=(8, 4), bins=8), what="local NID: one 8-bin histogram per tile of an 8 x 4 grid"),
}


def seeds_of(text: str) -> list:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def schedule_for(blur: float):
    """The library's schedule with its last level's blur replaced by ``blur``."""
    from robustcalib.methods.joint import SCHEDULE

    return SCHEDULE[:-1] + ((float(blur),) + tuple(SCHEDULE[-1][1:]),)


def profile_minimum(cost, T, sigma: float, half: float, step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per axis, the parabolic minimum (units) of the cost along that axis through ``T``; also the grid and the
    ``(6, n)`` profiles (cost minus its value at ``T``). One batched call."""
    from robustcalib.methods.joint import _poses

    grid = np.arange(-half, half + step / 2, step)
    X = np.concatenate([np.outer(grid, np.eye(6)[a]) for a in range(6)])
    C = cost.per_frame(_poses(T, X), sigma).mean(1).reshape(6, len(grid))
    C = C - C[:, [len(grid) // 2]]
    out = np.zeros(6)
    for a in range(6):
        k = int(np.clip(np.argmin(C[a]), 1, len(grid) - 2))
        y0, y1, y2 = C[a, k - 1:k + 2]
        den = y0 - 2 * y1 + y2
        off = 0.5 * (y0 - y2) / den if den > 0 else 0.0
        out[a] = grid[k] + step * float(np.clip(off, -1, 1))
    return out, grid, C


def oracle_intensity(p, frame, camera: str):
    """``p`` (a prepared frame) with each point's intensity replaced by the grey value of ``frame``'s raw image
    (channel mean, bilinear) at the point's pixel at ``T_ref`` (the truth here), rank-equalised as the library does:
    a LiDAR whose intensity IS the camera's grey. The cost's minimum then shows what geometry, estimator and
    optimiser alone give, without the cross-modal relation."""
    import dataclasses

    from scipy import ndimage

    from robustcalib.methods.classical import equalize

    grey = np.asarray(frame.image(camera), np.float64).mean(axis=2)
    v = ndimage.map_coordinates(grey, [p.uv[:, 1], p.uv[:, 0]], order=1, mode="nearest")
    return dataclasses.replace(p, intensity=equalize(v).astype(np.float32))


def normalised_intensity(p, frame, mode: str, bands: int = 8, beam_deg: float = 0.4):
    """``p`` with its intensity normalised for range and beam (LiDAR remission falls with range and incidence, and
    beams differ in gain): ``"range"``, rank-equalised within each of ``bands`` range quantile bands;
    ``"beam_range"``, divided by the median of its (beam, range band) group (the beam: the point's elevation in
    the LiDAR frame, in ``beam_deg`` bands; groups under 20 points use their range band's median), then equalised
    over the frame. The raw intensities are looked up in ``frame`` (the prepared points are its points, float32)."""
    import dataclasses

    from scipy.spatial import cKDTree

    from robustcalib.methods.classical import equalize

    x = p.points.astype(np.float64)
    raw = np.asarray(frame.points, np.float64)
    dist, j = cKDTree(raw[:, :3]).query(x, k=1)
    if dist.max() > 1e-4:
        raise SystemExit(f"{frame.name}: prepared points not found among the frame's points")
    v = raw[j, 3]
    r = np.linalg.norm(x, axis=1)
    band = np.searchsorted(np.quantile(r, np.linspace(0, 1, bands + 1)[1:-1]), r)
    out = np.empty_like(v)
    if mode == "range":
        for b in np.unique(band):
            m = band == b
            out[m] = equalize(v[m]) if m.sum() > 1 else 0.5
    else:
        v = np.maximum(v, 1e-3)  # a zero return would divide to 0 whatever its group
        beam = np.floor(np.degrees(np.arctan2(x[:, 2], np.hypot(x[:, 0], x[:, 1]))) / beam_deg).astype(np.int64)
        key = beam * (bands + 1) + band
        med_band = {b: np.median(v[band == b]) for b in np.unique(band)}
        for k in np.unique(key):
            m = key == k
            out[m] = v[m] / (np.median(v[m]) if m.sum() >= 20 else med_band[band[m][0]])
        out = equalize(out)
    return dataclasses.replace(p, intensity=out.astype(np.float32))


def measure(seed: int, name: str, args, frames_cache: dict) -> dict:
    from robustcalib.methods.joint import minimise
    from robustcalib.methods.joint_cost import SIGMAS, JointCost, prepare_frame
    from robustcalib.sim.source import SimulatedSource

    cfg = CONFIGS[name]
    src_kw = {"render_scale": 0.5, **cfg.get("source", {})}
    n = int(cfg.get("frames", args.frames))
    key = (seed, src_kw["render_scale"])
    if seed == KITTI:  # the real drive: 12 frames spread over it, its own extrinsic as the reference (not exact)
        if "source" in cfg or "frames" in cfg:
            raise SystemExit(f"--set kitti_raw: configuration {name} changes the simulated source")
        if key not in frames_cache:
            from robustcalib.data.sources import open_source

            shared = Path(os.environ.get("ROBUSTCALIB_SHARED_DATA", REPO.parent / "shared" / "data"))
            src = open_source(f"kitti-raw:{shared / 'kitti_raw' / '2011_09_26'}")
            pick = np.linspace(0, len(src) - 1, args.frames).round().astype(int)
            frames_cache.clear()
            frames_cache[key] = [src[int(i)] for i in pick]
    if key not in frames_cache or len(frames_cache[key]) < n:
        src = SimulatedSource(seed=seed, n_frames=max(n, args.frames), rig="random", dt=args.dt, cache_dir=CACHE,
                              **src_kw)
        frames_cache.clear()
        frames_cache[key] = [src[i] for i in range(len(src))]
    frames = frames_cache[key][:n]
    cam = next(iter(frames[0].images))
    T_gt = np.asarray(frames[0].cameras[cam].T_cam_lidar)
    blur = float(cfg.get("blur", SIGMAS[-1]))
    sigmas = tuple(dict.fromkeys(SIGMAS[:-1] + (blur,)))
    t0 = time.perf_counter()
    prepared, keep = [], []
    for i, f in enumerate(frames):
        try:
            prepared.append(prepare_frame(f, cam, T_gt, sigmas=sigmas, seed=i, **cfg.get("prepare", {})))
            keep.append(i)
        except Exception as e:  # a frame with too few points: skipped, as calibrate does
            print(f"  seed {seed} {f.name}: skipped ({e})", flush=True)
    if cfg.get("inorm"):
        prepared = [normalised_intensity(p, frames[i], cfg["inorm"]) for i, p in zip(keep, prepared)]
    if cfg.get("oracle"):
        prepared = [oracle_intensity(p, frames[i], cam) for i, p in zip(keep, prepared)]
    cost = JointCost(prepared, **cfg.get("cost", {}))
    t_prep = time.perf_counter() - t0
    prof, grid, C = profile_minimum(cost, T_gt, blur, args.profile_half, args.profile_step)
    t1 = time.perf_counter()
    run = minimise(cost, T_gt, (np.zeros(6),), schedule_for(blur)) if not args.profile_only else None
    t_min = time.perf_counter() - t1
    row = {"seed": seed, "config": name, "frames": len(prepared),
           "points": int(np.mean([len(p.points) for p in prepared])),
           "image": list(prepared[0].image_size), "profile": (prof * PHYS).tolist(),
           "profile_curvature": [float(np.polyfit(grid, C[a], 2)[0]) for a in range(6)],
           "time_prepare_s": t_prep, "time_minimise_s": t_min}
    if run is not None:
        row.update(minimise=(run["x"] * PHYS).tolist(), calls=run["iterations"])
    return row


def run(args):
    import numba
    import torch

    torch.set_num_threads(args.threads)
    numba.set_num_threads(args.threads)
    path = Path(args.out) / f"{args.name}.json"
    stored = json.loads(path.read_text()) if path.is_file() and args.resume else {"rows": [], "meta": {}}
    rows, args.base_total_s = stored["rows"], stored["meta"].get("total_s", 0.0)  # a resumed run adds its time
    done = {(r["seed"], r["config"]) for r in rows}
    configs = list(CONFIGS) if args.configs == "all" else args.configs.split(",")
    for c in configs:
        if c not in CONFIGS:
            raise SystemExit(f"--configs: unknown configuration {c!r} (known: {', '.join(CONFIGS)})")
    started, cache = time.perf_counter(), {}
    stopped = False
    # seeds outer (each drive rendered once), configs inner; the render_scale configs re-render
    order = sorted(configs, key=lambda c: (CONFIGS[c].get("source", {}).get("render_scale", 0.5) != 0.5,
                                           CONFIGS[c].get("frames", 0)))
    for seed in ([KITTI] if args.set == "kitti_raw" else seeds_of(args.seeds)):
        for name in order:
            if (seed, name) in done:
                continue
            if args.max_minutes and time.perf_counter() - started > 60 * args.max_minutes:
                stopped = True
                break
            row = measure(seed, name, args, cache)
            rows.append(row)
            print(f"seed {seed} {name:>12}: profile " + " ".join(f"{x:+.2f}" for x in row["profile"])
                  + ("" if "minimise" not in row else " | minimise " + " ".join(f"{x:+.2f}" for x in row["minimise"]))
                  + f" | {row['time_prepare_s'] + row['time_minimise_s']:.1f} s", flush=True)
            write(rows, args, started, stopped=False)
        if stopped:
            break
    return write(rows, args, started, stopped)


def write(rows, args, started, stopped: bool) -> str:
    path = Path(args.out) / f"{args.name}.json"
    meta = {"command": " ".join(["python", os.path.relpath(__file__, REPO), *sys.argv[1:]]),
            "machine": platform.processor() or platform.machine(), "threads": args.threads,
            "total_s": args.base_total_s + time.perf_counter() - started,
            "frames": args.frames, "dt": args.dt, "profile_half": args.profile_half,
            "profile_step": args.profile_step, "stopped_by_time": stopped}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    md = format_tables(rows, meta)
    (Path(args.out) / f"{args.name}.md").write_text(md)
    if args.docs:
        write_docs(args.name, md)
    return md


def write_docs(name: str, md: str) -> None:
    """``docs/results/<name>.md``: the tables under a title (the appendix docs/methods.md links)."""
    d = REPO / "docs" / "results"
    d.mkdir(parents=True, exist_ok=True)
    (d / f"{name}.md").write_text(f"# Joint cost bias: `{name}`\n\nGenerated by `benchmarks/joint_bias.py` "
                                  "(do not edit by hand).\n\n" + md)


def format_tables(rows: list, meta: dict) -> str:
    seeds = sorted({r["seed"] for r in rows})
    drives = (f"kitti_raw: {meta['frames']} frames spread over the drive, prepared at the dataset's extrinsic (a "
              "reference, not an exact truth)" if seeds == [KITTI] else
              f"{meta['frames']} frames {meta['dt']:g} s apart per drive, seeds {seeds[0] if seeds else ''}-"
              f"{seeds[-1] if seeds else ''}, {len(seeds)} drive(s): each a new randomized rig and street, the frames "
              "prepared at the TRUE extrinsic")
    lines = [f"Command: `{meta['command']}` ({meta['threads']} thread(s), total {meta['total_s']:.0f} s"
             + ("; stopped by --max-minutes" if meta.get("stopped_by_time") else "") + f"). {drives}. "
             "`profile`: the minimum of the cost along each axis through the truth (parabola through the lowest of a "
             f"{meta['profile_step']:g}-unit grid over +-{meta['profile_half']:g} units; 1 unit = 1 cm / 0.1 deg). "
             "`minimise`: where `methods.joint.minimise` ends when started at the truth. Mean |displacement| per "
             "axis over the drives (cm, deg; +- its standard error over the drives; `median drive`: the median over the drives "
             "of each drive's mean over the three axes); `signed` is the mean signed "
             "displacement (a systematic bias keeps its sign across drives).", ""]
    for kind in ("minimise", "profile"):
        rs_all = [r for r in rows if kind in r]
        if not rs_all:
            continue
        lines += [f"**{kind}** (mean |displacement| from the truth; `default, same drives`: the default's t / r mean "
                  "on the drives of that row, the paired comparison)", "",
                  "| config | n | t mean cm | r mean deg | median drive t / r | default, same drives | "
                  + " | ".join(AXES) + " | signed " + " | signed ".join(AXES) + " | what |",
                  "|---|---|---|---|---|---|" + "---|" * 13]
        ref = {r["seed"]: np.abs(r[kind]) for r in rs_all if r["config"] == "default"}
        for name in dict.fromkeys(r["config"] for r in rs_all):
            rs = [r for r in rs_all if r["config"] == name]
            v = np.array([r[kind] for r in rs])
            m, s = np.abs(v).mean(0), v.mean(0)
            d = [ref[r["seed"]] for r in rs if r["seed"] in ref]
            paired = (f"{np.mean(d, 0)[:3].mean():.2f} / {np.mean(d, 0)[3:].mean():.3f}"
                      + ("" if len(d) == len(rs) else f" ({len(d)} of {len(rs)})")) if d else ""
            f = lambda x, i: f"{x:.2f}" if i < 3 else f"{x:.3f}"  # noqa: E731
            per = np.abs(v)
            se_t, se_r = ((per[:, a:b].mean(1).std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else np.nan
                          for a, b in ((0, 3), (3, 6)))
            pm = (lambda x, k: "" if not np.isfinite(x) else f" +- {x:.{k}f}")  # noqa: E731
            med = f"{np.median(per[:, :3].mean(1)):.2f} / {np.median(per[:, 3:].mean(1)):.3f}"
            lines.append(f"| {name} | {len(rs)} | {m[:3].mean():.2f}{pm(se_t, 2)} | {m[3:].mean():.3f}{pm(se_r, 3)} | "
                         f"{med} | {paired} | "
                         + " | ".join(f(x, i) for i, x in enumerate(m)) + " | "
                         + " | ".join(f(x, i) for i, x in enumerate(s)) + f" | {CONFIGS.get(name, {}).get('what', '')} |")
        lines.append("")
    t = [r["time_prepare_s"] + r["time_minimise_s"] for r in rows]
    if t:
        lines.append(f"Median time per drive and configuration (prepare + minimise): {np.median(t):.1f} s.")
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="500-509", help="first-last simulated seeds (500-519 tuning, 600+ held out)")
    p.add_argument("--configs", default="all", help=f"comma list of {', '.join(CONFIGS)} (default all)")
    p.add_argument("--set", default="sim", choices=("sim", "kitti_raw"), help="sim: the seeds' simulated drives "
                   "(exact truth); kitti_raw: 12 frames of the real drive at its dataset extrinsic (a reference that "
                   "is itself off by its own calibration error, reported as seed -1)")
    p.add_argument("--frames", type=int, default=12, help="frames per drive (the verdict benchmark's 12)")
    p.add_argument("--dt", type=float, default=0.3)
    p.add_argument("--profile-half", type=float, default=4.0, help="profile half-width (units)")
    p.add_argument("--profile-step", type=float, default=0.5, help="profile grid step (units)")
    p.add_argument("--profile-only", action="store_true", help="skip the minimisation (profiles only, faster)")
    p.add_argument("--max-minutes", type=float, default=0.0, help="stop after this many minutes (0: no limit); "
                   "--resume goes on")
    p.add_argument("--resume", action="store_true")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--name", default="joint_bias")
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    p.add_argument("--docs", action="store_true", help="also write docs/results/<name>.md")
    p.add_argument("--tables-only", action="store_true", help="rewrite the tables from the stored json")
    args = p.parse_args(argv)
    if args.tables_only:
        data = json.loads((Path(args.out) / f"{args.name}.json").read_text())
        md = format_tables(data["rows"], data["meta"])
        (Path(args.out) / f"{args.name}.md").write_text(md)
        if args.docs:
            write_docs(args.name, md)
        print(md)
        return
    print(run(args))


if __name__ == "__main__":
    main()
