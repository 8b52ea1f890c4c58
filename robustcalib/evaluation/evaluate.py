"""The paper's evaluation protocol (Sec. 4, Table 1), as LCCNet runs it.

Every (frame, camera) pair of the test split is decalibrated by one row of a **fixed perturbation file**
(``T_init = dT @ T_gt``; created from a seed when missing and reused afterwards, so that every model is
measured on exactly the same decalibrations), corrected single-shot by PoseNet, and scored with
:mod:`robustcalib.evaluation.metrics`: absolute translation error per camera axis (cm) and absolute Euler
error per axis (deg), for the initial and the corrected extrinsic, plus medians and success rates, overall
and per camera.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import torch

from robustcalib.errors import RobustCalibError, fail
from robustcalib.evaluation.metrics import calibration_errors, format_table, summarize_errors

_KEYS = ["t_mean_cm", "t_x_cm", "t_y_cm", "t_z_cm", "r_mean_deg", "r_roll_deg", "r_pitch_deg", "r_yaw_deg"]
#: Table 1 of the paper (KITTI, +-10 cm / +-1 deg): REPORTED IN THE PAPER, NOT MEASURED BY US.
#: (translation mean, X, Y, Z in cm | rotation mean, roll, pitch, yaw in deg); None = not reported.
PAPER_TABLE1 = {
    "RegNet": (6.00, 7.00, 7.00, 4.00, 0.28, 0.24, 0.25, 0.36),
    "CalibNet": (4.34, 4.20, 1.60, 7.22, 0.41, 0.18, 0.90, 0.15),
    "NetCalib": (1.69, 1.20, 2.77, 1.10, 0.09, 0.04, 0.16, 0.09),
    "LCCNet": (1.292, None, None, None, 0.173, None, None, None),
    "DXQ-Net": (1.425, 0.754, 0.476, 1.091, 0.084, 0.049, 0.046, 0.032),
    "RobustCalib": (0.806, 0.820, 0.740, 0.860, 0.046, 0.034, 0.037, 0.068),
}


def evaluate_model(posenet, source, image_size, perturbations, cameras=None, max_points=None, max_depth=80.0,
                   batch_size: int = 4, device: str = "cpu", iterations: int = 1, seed: int = 0) -> dict:
    """Run PoseNet on every (frame, camera) pair of ``source`` decalibrated by ``perturbations``.

    Pair ``i`` (frames in order, cameras in ``cameras`` order) uses ``perturbations[i]``. A camera without an
    image in a frame, or with no LiDAR point projecting into it, is skipped and listed in ``"skipped"``.

    Returns a dict: ``"frame"``, ``"camera"`` (lists of the ``n`` kept pairs), ``"perturbation" (n, 6)``,
    ``"T_gt"``, ``"T_init"``, ``"T_pred"`` ``(n, 4, 4)`` float64, ``"skipped"`` ``{"frame/camera": reason}``.
    """
    from robustcalib.data.samples import collate_samples, make_sample
    from robustcalib.models.inference import predict_batch
    from robustcalib.geometry.perturbation import apply_perturbation

    names = list(cameras) if cameras else list(source.camera_names)
    n_pairs = len(source) * len(names)
    perturbations = np.asarray(perturbations, dtype=np.float64)
    if len(perturbations) < n_pairs:
        raise fail("perturbations", f"{len(perturbations)} rows for {n_pairs} (frame, camera) pairs; "
                                    "delete the file to draw a new one or pass another")
    out = {"frame": [], "camera": [], "perturbation": [], "T_gt": [], "T_init": [], "T_pred": [], "skipped": {}}
    pending = []

    def flush():
        if pending:
            out["T_pred"].extend(predict_batch(posenet, collate_samples(pending), device, iterations, max_depth))
            pending.clear()

    for fi in range(len(source)):
        frame = source[fi]
        for ci, cam in enumerate(names):
            index = fi * len(names) + ci
            try:
                sample = make_sample(frame, cam, perturbations[index], image_size, max_points, max_depth=max_depth,
                                     rng=[seed, index])
            except RobustCalibError as exc:
                out["skipped"][f"{frame.name}/{cam}"] = str(exc)
                continue
            if len(sample["points"]) == 0:
                out["skipped"][f"{frame.name}/{cam}"] = "no LiDAR point projects into the image"
                continue
            out["frame"].append(frame.name)
            out["camera"].append(cam)
            out["perturbation"].append(perturbations[index])
            out["T_gt"].append(np.asarray(frame.cameras[cam].T_cam_lidar, dtype=np.float64))
            sample["T_init"] = torch.from_numpy(apply_perturbation(out["T_gt"][-1], perturbations[index]))
            out["T_init"].append(sample["T_init"].numpy())
            pending.append(sample)
            if len(pending) >= batch_size:
                flush()
    flush()
    if not out["frame"]:
        raise fail("evaluate", f"no usable (frame, camera) pair in the test split ({len(out['skipped'])} skipped)")
    for key in ("perturbation", "T_gt", "T_init", "T_pred"):
        out[key] = np.stack(out[key])
    return out


def summarize_evaluation(run: dict) -> dict:
    """Summaries of :func:`evaluate_model`'s run: ``{"overall": {"initial": s, "corrected": s}, "per_camera":
    {cam: {...}}, "n", "skipped"}`` with ``s`` from :func:`~robustcalib.evaluation.metrics.summarize_errors`."""
    cams = np.asarray(run["camera"])
    err_init = calibration_errors(run["T_init"], run["T_gt"])
    err_pred = calibration_errors(run["T_pred"], run["T_gt"])

    def subset(e, m):
        return {k: v[m] for k, v in e.items()}

    out = {"n": int(len(cams)), "skipped": dict(run["skipped"]),
           "overall": {"initial": summarize_errors(err_init), "corrected": summarize_errors(err_pred)},
           "per_camera": {}}
    for cam in dict.fromkeys(run["camera"]):
        m = cams == cam
        out["per_camera"][cam] = {"initial": summarize_errors(subset(err_init, m)),
                                  "corrected": summarize_errors(subset(err_pred, m))}
    return out


def paper_rows() -> dict:
    """:data:`PAPER_TABLE1` as :func:`format_table` rows, labelled as reported figures."""
    return {f"{name} (reported in the paper, not measured by us)": dict(zip(_KEYS, values))
            for name, values in PAPER_TABLE1.items()}


def format_evaluation(summary: dict, compare: bool = False, label: str = "ours") -> str:
    """The printed report: the paper-style table (initial / corrected), medians, success rates, per camera."""

    def block(s, title):
        rows = {f"initial ({title})": s["initial"], f"corrected ({title})": s["corrected"]}
        lines = [format_table(rows), ""]
        for name, x in (("initial", s["initial"]), ("corrected", s["corrected"])):
            lines.append(f"{name:9s}: median {x['t_median_cm']:.3f} cm / {x['r_median_deg']:.3f} deg, "
                         f"success (<1 cm & <0.1 deg) {100 * x['success_1cm_0.1deg']:.1f} %, "
                         f"(<2 cm & <0.2 deg) {100 * x['success_2cm_0.2deg']:.1f} %, n = {x['n']}")
        return "\n".join(lines)

    parts = [f"All cameras, {summary['n']} samples" + (f" ({len(summary['skipped'])} skipped)" if summary["skipped"] else ""),
             block(summary["overall"], label)]
    if len(summary["per_camera"]) > 1:
        for cam, s in summary["per_camera"].items():
            parts += ["", f"Camera {cam}", block(s, label)]
    if compare:
        rows = dict(paper_rows())
        rows[f"{label} (measured)"] = summary["overall"]["corrected"]
        parts += ["", "KITTI Table 1 of the paper (reported in the paper, not measured by us) beside our run; "
                      "our number is only comparable when measured on KITTI odometry 00 at +-10 cm / +-1 deg:",
                  format_table(rows)]
    return "\n".join(parts)


def write_csv(path, run: dict) -> Path:
    """Per-sample CSV: frame, camera, perturbation, initial and corrected per-axis errors (cm, deg)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ei = calibration_errors(run["T_init"], run["T_gt"])
    ep = calibration_errors(run["T_pred"], run["T_gt"])
    header = (["frame", "camera", "p_tx", "p_ty", "p_tz", "p_rx", "p_ry", "p_rz"]
              + [f"{w}_{k}" for w in ("init", "pred") for k in ("tx_cm", "ty_cm", "tz_cm", "roll_deg", "pitch_deg", "yaw_deg")])
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for i in range(len(run["frame"])):
            row = [run["frame"][i], run["camera"][i]] + [repr(float(x)) for x in run["perturbation"][i]]
            for e in (ei, ep):
                row += [f"{x:.6f}" for x in np.concatenate([e["t_cm"][i], e["r_deg"][i]])]
            w.writerow(row)
    return path


def write_json(path, summary: dict, extra: dict | None = None) -> Path:
    """JSON summary (plus ``extra`` metadata such as checkpoint and perturbation file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({**(extra or {}), **summary}, indent=2))
    return path
