"""Self-contained HTML report of a calibration: overlays, error histograms, the intensity distribution.

One file, no external resources (images are base64 ``data:`` URIs, charts are inline SVG), so it can be
mailed, archived by a fleet monitor or opened offline. Contents:

* a table per camera: status, correction, spread, frames used, the miscalibration verdict and, when the
  ground truth is known, the initial and corrected errors;
* per shown frame and camera the three overlays of the paper's Fig. 1 / 5 / 6 -- LiDAR points projected
  with the initial, the corrected (or, when the correction was not applied, the candidate) and (when known) the
  ground-truth extrinsic, coloured by depth;
* per camera, histograms of the single-frame estimates' errors (against the ground truth when known,
  otherwise against the aggregate: the spread);
* the LiDAR intensity distribution with the binary-label threshold (the paper's Fig. 4).

Overlay photos are embedded as JPEG (a 6-camera, 4-frame report stays a few MB); charts as SVG.
"""

from __future__ import annotations

import base64
import datetime
import html
import io
from pathlib import Path

import numpy as np
from PIL import Image

from robustcalib.constants import KITTI_INTENSITY_THRESHOLD
from robustcalib.evaluation.calibrate import FAILED
from robustcalib.geometry.transforms import check_rigid, pose_to_matrix_np

COLORS = {"initial": "#d62728", "corrected": "#2ca02c", "candidate (not applied)": "#ff7f0e", "ground truth": "#1f77b4"}


def image_data_uri(image: np.ndarray, width: int | None = None, quality: int = 85) -> str:
    """``(H, W, 3)`` uint8 -> ``data:image/jpeg;base64,...`` (resized to ``width`` when given)."""
    img = Image.fromarray(np.ascontiguousarray(image))
    if width and img.width > width:
        img = img.resize((width, max(1, round(img.height * width / img.width))), Image.LANCZOS)
    buf = io.BytesIO()
    img.save(buf, format="JPEG", quality=quality)
    return "data:image/jpeg;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def svg_histogram(series: dict, bins: int = 30, xlabel: str = "", threshold: float | None = None,
                  width: int = 420, height: int = 200, value_range=None, log_y: bool = False,
                  threshold_label: str = "threshold") -> str:
    """Inline SVG of overlaid histograms. ``series``: label -> 1-D values; ``threshold`` draws a dashed line.

    >>> svg = svg_histogram({"corrected": [0.1, 0.2, 0.2]}, bins=4, xlabel="cm", threshold=0.15)
    >>> svg.startswith("<svg") and "stroke-dasharray" in svg and "corrected" in svg
    True
    """
    data = {k: np.asarray(v, dtype=np.float64).ravel() for k, v in series.items()}
    data = {k: v[np.isfinite(v)] for k, v in data.items()}
    allv = np.concatenate([v for v in data.values() if len(v)] or [np.zeros(1)])
    lo, hi = value_range if value_range else (float(allv.min()), float(allv.max()))
    if threshold is not None and not value_range:
        lo, hi = min(lo, threshold), max(hi, threshold)
    if hi <= lo:
        lo, hi = lo - 0.5, hi + 0.5
    edges = np.linspace(lo, hi, bins + 1)
    counts = {k: np.histogram(np.clip(v, lo, hi), edges)[0].astype(np.float64) for k, v in data.items()}
    ymax = max([c.max() for c in counts.values()] + [1.0])
    ml, mr, mt, mb = 44, 10, 22, 34
    pw, ph = width - ml - mr, height - mt - mb

    def sx(x):
        return ml + (x - lo) / (hi - lo) * pw

    def sy(c):
        c = np.log10(1 + c) / np.log10(1 + ymax) if log_y else c / ymax
        return mt + ph * (1 - c)

    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
             f'font-family="sans-serif" font-size="11">',
             f'<rect x="{ml}" y="{mt}" width="{pw}" height="{ph}" fill="#fafafa" stroke="#999"/>']
    palette = ["#d62728", "#2ca02c", "#1f77b4", "#ff7f0e", "#9467bd"]
    for i, (label, c) in enumerate(counts.items()):
        color = COLORS.get(label, palette[i % len(palette)])
        for j, n in enumerate(c):
            if n > 0:
                x0, x1, y = sx(edges[j]), sx(edges[j + 1]), sy(n)
                parts.append(f'<rect x="{x0:.1f}" y="{y:.1f}" width="{max(x1 - x0 - 0.5, 0.5):.1f}" '
                             f'height="{mt + ph - y:.1f}" fill="{color}" fill-opacity="0.55"/>')
        parts.append(f'<rect x="{ml + 8 + 110 * i}" y="6" width="10" height="10" fill="{color}" fill-opacity="0.7"/>'
                     f'<text x="{ml + 22 + 110 * i}" y="15">{html.escape(label)} (n={len(data[label])})</text>')
    if threshold is not None:
        x = sx(threshold)
        left = x > ml + pw / 2  # keep the label inside the plot
        parts.append(f'<line x1="{x:.1f}" y1="{mt}" x2="{x:.1f}" y2="{mt + ph}" stroke="#000" stroke-width="1.5" '
                     f'stroke-dasharray="5,3"/><text x="{x - 3 if left else x + 3:.1f}" y="{mt + 12}" '
                     f'text-anchor="{"end" if left else "start"}">{html.escape(threshold_label)} {threshold:.3g}</text>')
    for t in np.linspace(lo, hi, 5):
        parts.append(f'<text x="{sx(t):.1f}" y="{mt + ph + 14}" text-anchor="middle">{t:.3g}</text>')
    parts.append(f'<text x="{ml + pw / 2}" y="{height - 4}" text-anchor="middle">{html.escape(xlabel)}</text>')
    parts.append(f'<text x="{ml - 4}" y="{mt + 8}" text-anchor="end">{int(ymax)}</text>'
                 f'<text x="{ml - 4}" y="{mt + ph}" text-anchor="end">0</text>')
    if log_y:
        parts.append(f'<text x="{ml + pw - 4}" y="{mt + 12}" text-anchor="end">log count</text>')
    parts.append("</svg>")
    return "".join(parts)


def overlay(frame, camera: str, T_cam_lidar) -> np.ndarray:
    """The frame's image of ``camera`` with its LiDAR points drawn (:func:`robustcalib.visualize.draw_overlay`)."""
    from robustcalib.visualize import draw_overlay

    image = frame.image(camera)
    # 3x3 squares, or single pixels where the cloud is as dense as the image (else it hides the picture)
    radius = 1 if len(frame.points) < image.shape[0] * image.shape[1] else 0
    return np.asarray(draw_overlay(image, frame.points, frame.camera(camera), np.asarray(T_cam_lidar, dtype=np.float64),
                                   color_by="depth", point_radius=radius))


def frame_estimates(entry: dict) -> np.ndarray:
    """The per-frame estimates ``(n, 4, 4)`` of a result entry, rebuilt from its ``per_frame`` corrections."""
    T_init = np.asarray(entry["T_cam_lidar_initial"], dtype=np.float64)
    rows = entry.get("per_frame") or []
    if not rows:
        return np.zeros((0, 4, 4))
    poses = np.array([list(np.asarray(r["translation_cm"]) / 100.0) + list(np.radians(r["rotation_deg"])) for r in rows])
    return pose_to_matrix_np(poses) @ T_init


def _from_zero(values, *more) -> tuple[float, float]:
    """A histogram range from 0 that holds ``values`` and ``more`` (errors are non-negative)."""
    top = max([float(np.max(values)) if len(values) else 0.0, *more])
    return (0.0, top * 1.1 if top > 0 else 1.0)


def _error_section(cam: str, entry: dict, gt) -> str:
    from robustcalib.evaluation.aggregate import aggregate_transforms
    from robustcalib.evaluation.metrics import calibration_errors

    T = frame_estimates(entry)
    if len(T) == 0:
        return ""
    if gt is not None:
        e_f = calibration_errors(T, gt)
        e_i = calibration_errors(entry["T_cam_lidar_initial"], gt)
        e_a = calibration_errors(entry["T_cam_lidar"], gt)
        t0, r0 = float(e_i["t_norm_cm"][0]), float(e_i["geodesic_deg"][0])
        t = svg_histogram({"corrected": e_f["t_norm_cm"]}, xlabel="single-frame translation error vs truth (cm)",
                          threshold=t0, threshold_label="initial", value_range=_from_zero(e_f["t_norm_cm"], t0))
        r = svg_histogram({"corrected": e_f["geodesic_deg"]}, xlabel="single-frame rotation error vs truth (deg)",
                          threshold=r0, threshold_label="initial", value_range=_from_zero(e_f["geodesic_deg"], r0))
        note = (f"dashed line: error of the initial extrinsic; multi-frame median: "
                f"{e_a['t_norm_cm'][0]:.2f} cm, {e_a['geodesic_deg'][0]:.3f} deg")
    else:
        agg = aggregate_transforms(T)
        rt, rr = agg["residual_translation_cm"], agg["residual_rotation_deg"]
        t = svg_histogram({"corrected": rt}, xlabel="distance of single-frame estimates to the median (cm)",
                          value_range=_from_zero(rt))
        r = svg_histogram({"corrected": rr}, xlabel="angle of single-frame estimates to the median (deg)",
                          value_range=_from_zero(rr))
        note = "no ground truth: the scatter of the single-frame estimates around their median (the spread)"
    return f'<h3>{html.escape(cam)}: single-frame errors</h3><div class="row">{t}{r}</div><p class="note">{note}</p>'


def _camera_table(result: dict) -> str:
    head = ("<tr><th>camera</th><th>status</th><th>correction t (cm)</th><th>correction r (deg)</th>"
            "<th>spread</th><th>frames</th><th>verdict</th><th>error initial &rarr; corrected</th></tr>")
    rows = []
    for cam, e in result["cameras"].items():
        if e.get("status") == FAILED:
            rows.append(f'<tr><td>{html.escape(cam)}</td><td class="bad">failed</td>'
                        f'<td colspan="6">{html.escape(str(e.get("error")))}</td></tr>')
            continue
        applied = e.get("applied", True)  # result files of earlier versions always applied the correction
        c = e["correction"] if applied else e.get("candidate_correction", e["correction"])
        s = e.get("spread")  # the joint pipeline alone has no per-frame spread
        err = ""
        if "error" in e:
            i, k = e["error"]["initial"], e["error"]["corrected"]
            err = (f"{i['translation_norm_cm']:.2f} &rarr; {k['translation_norm_cm']:.2f} cm, "
                   f"{i['rotation_angle_deg']:.3f} &rarr; {k['rotation_angle_deg']:.3f} deg")
        verdict = '<span class="bad">miscalibrated</span>' if e.get("miscalibrated") else '<span class="ok">looks fine</span>'
        verdict += ", applied" if applied else ", not applied (initial kept)"
        coarse = e.get("coarse") or {}
        if coarse.get("mode") not in (None, "none"):  # the coarse stage before the joint refinement, if it ran
            used = [r.get("stage", "?") for r in coarse.get("stages", []) if "skipped" not in r]
            verdict += f"; coarse stage {html.escape('+'.join(used) or '-')} ({html.escape(str(coarse['mode']))})"
        spread = f"{s['translation_cm']:.2f} cm / {s['rotation_deg']:.3f} deg" if s else "-"
        rows.append(f"<tr><td>{html.escape(cam)}</td><td>{html.escape(str(e.get('status', 'ok')))}</td>"
                    f"<td>{', '.join(f'{x:+.2f}' for x in c['translation_cm'])}</td>"
                    f"<td>{', '.join(f'{x:+.3f}' for x in c['rotation_deg'])}</td>"
                    f"<td>{spread}</td>"
                    f"<td>{e['frames_used']}{' (+%d skipped)' % e['frames_skipped'] if e.get('frames_skipped') else ''}</td>"
                    f"<td>{verdict}</td><td>{err}</td></tr>")
    return f"<table>{head}{''.join(rows)}</table>"


def write_report(out, source, result: dict, ground_truth: dict | None = None, frames: int = 3,
                 intensity_threshold: float | None = KITTI_INTENSITY_THRESHOLD, title: str | None = None, image_width: int = 560) -> Path:
    """Write the HTML report of ``result`` (from :func:`~robustcalib.evaluation.calibrate.calibrate_rig` or
    :func:`~robustcalib.evaluation.calibrate.read_result`) for the frames of ``source``.

    Args:
        out: the ``.html`` path to write.
        source: the rig's frame source (the frames that were calibrated).
        result: the calibration result (``cameras.<name>.T_cam_lidar`` / ``T_cam_lidar_initial`` ...).
        ground_truth: optional ``{camera: (4, 4)}`` true extrinsics (adds the third overlay and the errors).
        frames: how many frames (evenly spread over the source) get overlays.
        intensity_threshold: the binary intensity label's threshold on the [0, 1] scale (KITTI: 30/255).
        image_width: overlay width in pixels in the page.
    """
    out = Path(out)
    gt = {k: check_rigid(v, f"ground truth {k}") for k, v in (ground_truth or {}).items()}
    n = len(source)
    shown = sorted(set(np.linspace(0, n - 1, min(frames, n)).round().astype(int).tolist())) if n else []
    body = [f"<h1>{html.escape(title or 'robustcalib calibration report')}</h1>",
            f"<p class='note'>{html.escape(str(result.get('rig', '')))} &middot; method {html.escape(str(result.get('method')))}"
            f" &middot; {html.escape(str(result.get('checkpoint', '')))} &middot; "
            f"{datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}</p>",
            _camera_table(result)]
    intensities = []
    legend = " / ".join(f'<span style="color:{c}">{k}</span>' for k, c in COLORS.items())
    body.append(f"<h2>Overlays</h2><p class='note'>LiDAR points coloured by depth, projected with the extrinsic "
                f"named above each image ({legend}).</p>")
    for i in shown:
        frame = source[i]
        intensities.append(np.asarray(frame.points)[:, 3])
        body.append(f"<h3>frame {html.escape(frame.name)}</h3>")
        for cam, entry in result["cameras"].items():
            if cam not in frame.images or entry.get("T_cam_lidar_initial") is None:
                continue
            panels = [("initial", entry["T_cam_lidar_initial"])]
            if entry.get("status") == FAILED:
                pass  # its T_cam_lidar_initial only
            elif entry.get("applied", True):  # result files of earlier versions always applied
                panels.append(("corrected", entry["T_cam_lidar"]))
            elif entry.get("T_cam_lidar_candidate") is not None:
                panels.append(("candidate (not applied)", entry["T_cam_lidar_candidate"]))
            if cam in gt:
                panels.append(("ground truth", gt[cam]))
            cells = "".join(f'<figure><figcaption style="color:{COLORS[k]}">{html.escape(cam)}: {k}</figcaption>'
                            f'<img src="{image_data_uri(overlay(frame, cam, T), image_width)}"/></figure>'
                            for k, T in panels)
            body.append(f'<div class="overlays">{cells}</div>')
    body.append("<h2>Single-frame estimates</h2>")
    for cam, entry in result["cameras"].items():
        if entry.get("status") != FAILED:
            body.append(_error_section(cam, entry, gt.get(cam)))
    if intensities:
        body.append("<h2>LiDAR intensity distribution</h2><p class='note'>Points of the shown frames, intensity on the "
                    "[0, 1] scale; the dashed line is the threshold of IntensityNet's binary label (paper Fig. 4).</p>")
        body.append(svg_histogram({"intensity": np.concatenate(intensities)}, bins=50, xlabel="intensity [0, 1]",
                                  threshold=intensity_threshold, width=640, height=240, value_range=(0.0, 1.0), log_y=True))
    style = ("body{font-family:sans-serif;margin:20px;color:#222}table{border-collapse:collapse;font-size:13px}"
             "td,th{border:1px solid #ccc;padding:4px 8px}th{background:#eee}.row{display:flex;flex-wrap:wrap;gap:8px}"
             "figure{margin:0}figcaption{font-size:12px;font-weight:bold}.note{color:#666;font-size:12px}"
             ".bad{color:#c00;font-weight:bold}.ok{color:#080}img{display:block;width:100%}"
             ".overlays{display:grid;grid-template-columns:repeat(3,1fr);gap:6px;max-width:1800px;margin-bottom:6px}")
    page = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title or 'robustcalib report')}</title>"
            f"<style>{style}</style></head><body>{''.join(body)}</body></html>")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(page)
    return out
