"""Calibration error metrics: the paper's Table 1 protocol, computed as LCCNet's evaluation does.

For LiDAR -> camera extrinsics ``T_pred`` and ``T_gt``: ``E = T_pred @ inv(T_gt)`` (the residual error,
expressed in the camera frame). Translation error per camera axis ``|E[:3, 3]|`` in cm; rotation error per
axis ``|Euler(E[:3, :3])|`` in degrees with the project's intrinsic-XYZ convention (``R = Rx Ry Rz``),
reported as roll = x, pitch = y, yaw = z about the **camera** axes (x right, y down, z forward). The table's
"mean" is the average of the three per-axis mean absolute errors, which is how the paper forms its means.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from robustcalib.geometry.transforms import invert_np, matrix_to_euler_np

#: Success thresholds (cm, degrees) reported beside the table.
SUCCESS_THRESHOLDS = ((1.0, 0.1), (2.0, 0.2))


def calibration_errors(T_pred, T_gt) -> dict:
    """Per-frame errors of ``(n, 4, 4)`` (or ``(4, 4)``) predictions against ground truth.

    Returns a dict of arrays: ``"t_cm" (n, 3)`` absolute translation error per axis (cm), ``"r_deg" (n, 3)``
    absolute Euler error per axis (deg), ``"t_norm_cm" (n,)`` = ``||E[:3, 3]||``, ``"geodesic_deg" (n,)`` the
    rotation angle of ``E``.

    >>> from robustcalib.geometry.transforms import pose_to_matrix_np
    >>> e = calibration_errors(pose_to_matrix_np([0.01, -0.02, 0.0, 0.0, np.radians(0.5), 0.0]), np.eye(4))
    >>> np.round(e["t_cm"], 6).tolist(), np.round(e["r_deg"], 6).tolist(), round(float(e["t_norm_cm"][0]), 4)
    ([[1.0, 2.0, 0.0]], [[0.0, 0.5, 0.0]], 2.2361)
    """
    T_pred = np.asarray(T_pred, dtype=np.float64).reshape(-1, 4, 4)
    T_gt = np.asarray(T_gt, dtype=np.float64).reshape(-1, 4, 4)
    E = T_pred @ invert_np(T_gt)
    t = E[:, :3, 3] * 100.0
    r = np.degrees(matrix_to_euler_np(E[:, :3, :3]))
    # The rotation angle via scipy (quaternion-based): arccos((trace - 1) / 2) loses precision near 0
    # (a 1e-8 orthonormality error of a float32-stored extrinsic read as ~0.01 deg).
    angle = Rotation.from_matrix(E[:, :3, :3]).magnitude()
    return {
        "t_cm": np.abs(t),
        "r_deg": np.abs(r),
        "t_norm_cm": np.linalg.norm(t, axis=1),
        "geodesic_deg": np.degrees(angle),
    }


def summarize_errors(errors: dict) -> dict:
    """Aggregate per-frame errors into the paper's table plus medians and success rates.

    Returns a flat dict: ``t_mean_cm`` (mean of the per-axis MAEs), ``t_x_cm``, ``t_y_cm``, ``t_z_cm``,
    ``r_mean_deg``, ``r_roll_deg``, ``r_pitch_deg``, ``r_yaw_deg``, ``t_median_cm`` / ``r_median_deg``
    (median over frames of the per-frame mean of the three axes), ``t_norm_mean_cm``, ``t_norm_median_cm``,
    ``geodesic_mean_deg``, ``geodesic_median_deg``, ``success_1cm_0.1deg`` and ``success_2cm_0.2deg``
    (fraction of frames with every axis under both thresholds), ``n``.

    >>> s = summarize_errors({"t_cm": np.array([[1.0, 2, 3], [3, 2, 1]]), "r_deg": np.array([[0.0, 0, 0.3]] * 2),
    ...                       "t_norm_cm": np.ones(2), "geodesic_deg": np.ones(2)})
    >>> s["t_mean_cm"], s["t_x_cm"], round(s["r_mean_deg"], 6), s["success_2cm_0.2deg"]
    (2.0, 2.0, 0.1, 0.0)
    """
    t, r = errors["t_cm"], errors["r_deg"]
    t_axis, r_axis = t.mean(axis=0), r.mean(axis=0)
    out = {
        "n": int(len(t)),
        "t_mean_cm": float(t_axis.mean()), "t_x_cm": float(t_axis[0]), "t_y_cm": float(t_axis[1]),
        "t_z_cm": float(t_axis[2]),
        "r_mean_deg": float(r_axis.mean()), "r_roll_deg": float(r_axis[0]), "r_pitch_deg": float(r_axis[1]),
        "r_yaw_deg": float(r_axis[2]),
        "t_median_cm": float(np.median(t.mean(axis=1))), "r_median_deg": float(np.median(r.mean(axis=1))),
        "t_norm_mean_cm": float(errors["t_norm_cm"].mean()),
        "t_norm_median_cm": float(np.median(errors["t_norm_cm"])),
        "geodesic_mean_deg": float(errors["geodesic_deg"].mean()),
        "geodesic_median_deg": float(np.median(errors["geodesic_deg"])),
    }
    for t_thr, r_thr in SUCCESS_THRESHOLDS:
        ok = (t.max(axis=1) < t_thr) & (r.max(axis=1) < r_thr)
        out[f"success_{t_thr:g}cm_{r_thr:g}deg"] = float(ok.mean())
    return out


def format_table(rows: dict) -> str:
    """Paper-style table. ``rows`` maps a row label to a :func:`summarize_errors` dict.

    >>> print(format_table({"initial": {"t_mean_cm": 5.0, "t_x_cm": 5.0, "t_y_cm": 5.0, "t_z_cm": 5.0,
    ...   "r_mean_deg": 0.5, "r_roll_deg": 0.5, "r_pitch_deg": 0.5, "r_yaw_deg": 0.5}}))  # doctest: +NORMALIZE_WHITESPACE
    | | Translation abs. error (cm) | | | | Rotation abs. error (deg) | | | |
    |---|---|---|---|---|---|---|---|---|
    | method | mean | X | Y | Z | mean | Roll | Pitch | Yaw |
    | initial | 5.000 | 5.000 | 5.000 | 5.000 | 0.500 | 0.500 | 0.500 | 0.500 |
    """
    keys = ["t_mean_cm", "t_x_cm", "t_y_cm", "t_z_cm", "r_mean_deg", "r_roll_deg", "r_pitch_deg", "r_yaw_deg"]
    lines = ["| | Translation abs. error (cm) | | | | Rotation abs. error (deg) | | | |",
             "|---|---|---|---|---|---|---|---|---|",
             "| method | mean | X | Y | Z | mean | Roll | Pitch | Yaw |"]
    for label, s in rows.items():
        cells = [("-" if s.get(k) is None else f"{s[k]:.3f}") for k in keys]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
