"""Self-contained HTML report of a calibration, made to judge the alignment by eye.

One file, no server, no external resource (images are base64 ``data:`` URIs, charts inline SVG, a few lines of
plain JavaScript), so it can be mailed, archived by a fleet monitor or opened offline. Per camera:

* **the verdict in a sentence**: for a drive, what the held-back frames said (views, folds, ``t``), whether a
  second drive confirmed it, and, for a correction that was not applied, ``cannot tell`` with how far the candidate
  would move the extrinsic and what would settle it (:func:`verdict`; the rule is ``robustcalib check``'s,
  :mod:`robustcalib.evaluation.check`);
* **the per-axis correction** (applied, or the candidate) with its 1-sigma whisker and, when the truth is known,
  the correction that would be right;
* **zoomed crops at native resolution** where the LiDAR depth edges are strongest
  (:func:`~robustcalib.evaluation.report_views.crop_boxes`), each with the points projected with the initial, the
  corrected (or candidate) and, when known, the true extrinsic: buttons flip the same crop between them, and
  *blink* alternates initial and corrected;
* **the edge view** of the same crops: image edges in grey, the LiDAR depth discontinuities in colour;
* **the drive's path** (when the frames carry ego poses) with the frames the fit used.

A single-frame result (``learned``) also gets the histograms of its single-frame estimates; a drive result does
not (the joint fit decided there). Entries are read defensively: keys a newer pipeline adds are ignored, missing
ones show as missing.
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
from robustcalib.evaluation.calibrate import FAILED, correction_of
from robustcalib.evaluation.report_views import crop_boxes, draw_boxes, edge_view, svg_correction, svg_path
from robustcalib.geometry.transforms import check_rigid, pose_to_matrix_np

#: Colours of the extrinsics shown (labels of the flip buttons).
COLORS = {"initial": "#d62728", "corrected": "#2ca02c", "candidate (not applied)": "#ff7f0e", "truth": "#1f77b4"}
_EDGE_RGB = {"initial": (255, 60, 60), "corrected": (60, 220, 60), "candidate (not applied)": (255, 160, 40),
             "truth": (80, 160, 255)}
#: At most this many frames are read to draw the drive's path (a uniform stride over a longer drive).
PATH_FRAMES = 300


def image_data_uri(image: np.ndarray, width: int | None = None, quality: int = 85, fmt: str = "JPEG") -> str:
    """``(H, W, 3)`` uint8 -> ``data:image/...;base64,...`` (resized to ``width`` when given; PNG keeps pixels exact)."""
    img = Image.fromarray(np.ascontiguousarray(image))
    if width and img.width > width:
        img = img.resize((width, max(1, round(img.height * width / img.width))), Image.LANCZOS)
    buf = io.BytesIO()
    img.save(buf, format=fmt, **({"quality": quality} if fmt == "JPEG" else {}))
    return f"data:image/{fmt.lower()};base64," + base64.b64encode(buf.getvalue()).decode("ascii")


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


def overlay(frame, camera: str, T_cam_lidar, radius: int | None = None) -> np.ndarray:
    """The frame's image of ``camera`` with its LiDAR points drawn (:func:`robustcalib.visualize.draw_overlay`);
    ``radius`` of the square per point (default: 1, or 0 where the cloud is as dense as the image)."""
    from robustcalib.visualize import draw_overlay

    image = frame.image(camera)
    if radius is None:  # 3x3 squares, or single pixels where the cloud is as dense as the image (else it hides it)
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


def is_drive_result(entry: dict) -> bool:
    """The entry holds a joint (drive) verdict."""
    return "heldout" in entry or "frames_prepared" in entry


def _applied(entry) -> bool:
    """Whether (some of) the correction was applied; a per-axis mapping or list counts when any axis is."""
    a = entry.get("applied", True)  # result files of early versions always applied the correction
    if isinstance(a, dict):
        return any(bool(v) for v in a.values())
    if isinstance(a, (list, tuple)):
        return any(bool(v) for v in a)
    return bool(a)


def _move_text(corr) -> str:
    from robustcalib.evaluation.check import move_of

    t, r = move_of(corr)
    return f"{t:.1f} cm / {r:.2f} deg"


def verdict(entry: dict) -> tuple[str, str, str]:
    """``(word, css class, sentence)``: the camera's verdict for people. A correction that was not applied never
    reads as fine: it is ``cannot tell`` (with how far the candidate would move the extrinsic and what would settle
    it) unless ``robustcalib check`` finds no evidence against the kept extrinsic (``kept``)."""
    from robustcalib.evaluation.check import judge
    from robustcalib.methods.joint import VERDICT_Z

    status = entry.get("status", "ok")
    if status == FAILED:
        return "failed", "bad", f"The camera could not be calibrated: {entry.get('error')}."
    corr = entry.get("candidate_correction") or entry.get("correction")
    move = _move_text(corr) if corr else "an unknown amount"
    conf = entry.get("confirmation")
    conf_text = ""
    if isinstance(conf, dict):
        conf_text = (f" On the second drive ({conf.get('drive') or 'another drive'}): {conf.get('status')}, "
                     f"{conf.get('views', '?')} view(s): {conf.get('reason', '')}.")
    if is_drive_result(entry):
        j = judge(entry)
        held = entry.get("heldout") or {}
        folds = len(held.get("fold_means") or [])
        if _applied(entry):
            return "corrected", "ok", (
                f"Corrected: over {j['views']} independent views in {folds} folds, each fold's correction, fitted "
                f"without its views, improves them (t {j['t']:.1f} > {VERDICT_Z:g}); the correction moves the "
                f"extrinsic by {move}.{conf_text}")
        why = f"Not applied ({status}: {entry.get('reason', '')})."
        if j["answer"] == "yes":
            return "kept", "ok", (f"{why} Initial extrinsic kept; `robustcalib check`: {j['sentence']}.{conf_text}")
        if j["answer"] == "off":  # the views lean towards the candidate, short of what applying it needs
            return "cannot tell (check: off)", "warn", (
                f"{why} Cannot tell whether the candidate is right: it would move the extrinsic by {move} "
                f"({j['views']} independent views, held-back t {j['t']:.1f}; applying needs > {VERDICT_Z:g}). "
                f"`robustcalib check` answers {j['sentence']}.{conf_text} What would settle it: a second drive of the "
                "rig (`robustcalib calibrate RIG --confirm OTHER`) or a longer drive with more views.")
        return "cannot tell", "warn", (
            f"{why} Cannot tell whether the initial extrinsic is right: the candidate would move it by {move} "
            f"({j['views']} independent views, held-back t {j['t']:.1f}; applying needs > {VERDICT_Z:g}).{conf_text} "
            f"What would settle it: {j['settle'] or 'more views'}.")
    lim = (entry.get("check") or {}).get("limit") or {}
    lim_text = f" (limit {lim['translation_cm']:.2f} cm / {lim['rotation_deg']:.3f} deg)" if lim else ""
    n = entry.get("frames_used", "?")
    if _applied(entry):
        return "corrected", "ok", (f"Corrected (single shot): the median of {n} frame(s)' estimates moves the "
                                   f"extrinsic by {move}, beyond the miscalibration check's limit{lim_text}.")
    return "cannot tell", "warn", (
        f"Not applied ({status}). Cannot tell: the median of {n} single-frame estimate(s) would move the extrinsic by "
        f"{move}, within the check's limit{lim_text}, where nothing tells it from the model's own error. What would "
        "settle it: a drive (`robustcalib calibrate` on a sequence fits all frames jointly and tests the correction on "
        "held-back frames).")


def _from_zero(values, *more) -> tuple[float, float]:
    top = max([float(np.max(values)) if len(values) else 0.0, *more])
    return (0.0, top * 1.1 if top > 0 else 1.0)


def _error_section(cam: str, entry: dict, gt) -> str:
    """Histograms of a single-shot result's per-frame estimates (against the truth when known, else the median)."""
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
        note = (f"dashed line: error of the initial extrinsic; recommended: "
                f"{e_a['t_norm_cm'][0]:.2f} cm, {e_a['geodesic_deg'][0]:.3f} deg")
    else:
        agg = aggregate_transforms(T)
        rt, rr = agg["residual_translation_cm"], agg["residual_rotation_deg"]
        t = svg_histogram({"corrected": rt}, xlabel="distance of single-frame estimates to the median (cm)",
                          value_range=_from_zero(rt))
        r = svg_histogram({"corrected": rr}, xlabel="angle of single-frame estimates to the median (deg)",
                          value_range=_from_zero(rr))
        note = "no ground truth: the scatter of the single-frame estimates around their median (the spread)"
    return f'<h3>single-frame estimates</h3><div class="row">{t}{r}</div><p class="note">{note}</p>'


def _camera_table(result: dict) -> str:
    head = ("<tr><th>camera</th><th>verdict</th><th>status</th><th>correction t (cm)</th><th>correction r (deg)</th>"
            "<th>1-sigma t (cm) / r (deg)</th><th>views / frames</th><th>error vs truth initial &rarr; recommended</th></tr>")
    rows = []
    for cam, e in result["cameras"].items():
        word, css, _ = verdict(e)
        if e.get("status") == FAILED:
            rows.append(f'<tr><td>{html.escape(cam)}</td><td class="bad">failed</td>'
                        f'<td colspan="6">{html.escape(str(e.get("error")))}</td></tr>')
            continue
        c = e.get("correction") if _applied(e) else (e.get("candidate_correction") or e.get("correction"))
        c = c or {"translation_cm": [np.nan] * 3, "rotation_deg": [np.nan] * 3}
        u = e.get("uncertainty") or {}
        sig = "-"
        if u.get("sigma_cm") and u.get("sigma_deg"):
            sig = ", ".join(f"{x:.2f}" for x in u["sigma_cm"]) + " / " + ", ".join(f"{x:.3f}" for x in u["sigma_deg"])
        elif e.get("spread"):
            sig = f"spread {e['spread']['translation_cm']:.2f} / {e['spread']['rotation_deg']:.3f}"
        err = ""
        if "error" in e:
            i, k = e["error"]["initial"], e["error"]["corrected"]
            err = (f"{i['translation_norm_cm']:.2f} &rarr; {k['translation_norm_cm']:.2f} cm, "
                   f"{i['rotation_angle_deg']:.3f} &rarr; {k['rotation_angle_deg']:.3f} deg")
        frames = f"{e.get('frames_used', '?')}" + (f" of {e['frames_prepared']}" if "frames_prepared" in e else "")
        label = "" if _applied(e) else " (candidate)"
        status = html.escape(str(e.get("status", "ok")))
        coarse = e.get("coarse") or {}
        if coarse.get("mode") not in (None, "none"):  # the coarse stage before the joint refinement, if it ran
            used = [r.get("stage", "?") for r in coarse.get("stages", []) if "skipped" not in r]
            status += f"; coarse stage {html.escape('+'.join(used) or '-')} ({html.escape(str(coarse['mode']))})"
        rows.append(f"<tr><td>{html.escape(cam)}</td><td class='{css}'>{word}</td>"
                    f"<td>{status}</td>"
                    f"<td>{', '.join(f'{x:+.2f}' for x in c['translation_cm'])}{label}</td>"
                    f"<td>{', '.join(f'{x:+.3f}' for x in c['rotation_deg'])}{label}</td>"
                    f"<td>{sig}</td><td>{frames}</td><td>{err}</td></tr>")
    return f"<table>{head}{''.join(rows)}</table>"


def _scan(source) -> tuple[list, list]:
    """``(names, positions or None)`` of the frames (every ``stride``-th of a long drive)."""
    n = len(source)
    stride = max(1, int(np.ceil(n / PATH_FRAMES)))
    names, pos = [], []
    for i in range(0, n, stride):
        try:
            f = source[i]
        except Exception:  # noqa: BLE001 - a frame that fails to load is simply not drawn
            continue
        names.append((i, f.name))
        pos.append(None if f.ego_pose is None else np.asarray(f.ego_pose, float)[:2, 3])
    return names, pos


def _variants(entry: dict, gt) -> list:
    """``[(label, T)]`` of the extrinsics to flip between: initial, corrected (or candidate), truth."""
    out = [("initial", entry["T_cam_lidar_initial"])]
    if _applied(entry):
        out.append(("corrected", entry["T_cam_lidar"]))
    elif entry.get("T_cam_lidar_candidate") is not None:
        out.append(("candidate (not applied)", entry["T_cam_lidar_candidate"]))
    if gt is not None:
        out.append(("truth", gt))
    return out


def _crops_html(frame, cam: str, variants: list, crop_size, crops: int, image_width: int) -> str:
    """One frame of one camera: the whole image (crop boxes drawn) and the crops, each in two flip images
    (overlay, edge view) with one ``data-<k>`` URI per extrinsic."""
    T_show = variants[1][1] if len(variants) > 1 else variants[0][1]
    boxes = crop_boxes(frame, cam, T_show, crop_size, crops)
    full = {k: overlay(frame, cam, T, radius=0) for k, T in variants}  # single pixels: the image shows between
    edges = {k: edge_view(frame, cam, T, _EDGE_RGB[k]) for k, T in variants}
    default = variants[1][0] if len(variants) > 1 else variants[0][0]
    thumb = image_data_uri(draw_boxes(full[default], boxes), image_width)
    parts = [f'<p class="note">frame {html.escape(frame.name)} (yellow boxes: the crops below, where the LiDAR depth '
             f'edges are strongest)</p><img class="thumb" src="{thumb}" alt="frame {html.escape(frame.name)}"/>',
             '<div class="crops">']
    for u0, v0, u1, v1 in boxes:
        parts.append('<div class="pair">')
        for kind, views in (("overlay", full), ("edges", edges)):
            attrs = " ".join(f'data-v{i}="{image_data_uri(views[k][v0:v1, u0:u1], fmt="PNG")}"'
                             for i, (k, _) in enumerate(variants))
            i_def = [k for k, _ in variants].index(default)
            parts.append(f'<figure class="crop"><figcaption>{kind} at u {u0}-{u1}, v {v0}-{v1} px (native pixels, '
                         f'zoomed 2x)</figcaption><img class="flip" data-kind="{kind}" {attrs} '
                         f'src="{image_data_uri(views[default][v0:v1, u0:u1], fmt="PNG")}" data-shown="{i_def}" '
                         f'style="width:{2 * (u1 - u0)}px" alt="{kind} crop"/></figure>')
        parts.append("</div>")
    parts.append("</div>")
    return "".join(parts)


_SCRIPT = """
function show(cam, i) {
  var sec = document.getElementById(cam);
  sec.querySelectorAll('img.flip').forEach(function (img) {
    var uri = img.getAttribute('data-v' + i);
    if (uri) { img.src = uri; img.setAttribute('data-shown', String(i)); }
  });
  sec.querySelectorAll('button.flipbtn').forEach(function (b) {
    b.classList.toggle('on', b.getAttribute('data-i') === String(i));
  });
}
var timers = {};
function blink(cam, on) {
  if (timers[cam]) { clearInterval(timers[cam]); delete timers[cam]; }
  if (on) { var k = 0; timers[cam] = setInterval(function () { k = 1 - k; show(cam, k); }, 700); }
}
"""


def write_report(out, source, result: dict, ground_truth: dict | None = None, frames: int = 2,
                 intensity_threshold: float | None = KITTI_INTENSITY_THRESHOLD, title: str | None = None,
                 image_width: int = 900, crop_size=(300, 150), crops: int = 2) -> Path:
    """Write the HTML report of ``result`` (from :func:`~robustcalib.evaluation.calibrate.calibrate_rig` or
    :func:`~robustcalib.evaluation.calibrate.read_result`) for the frames of ``source``.

    Args:
        out: the ``.html`` path to write.
        source: the rig's frame source (the frames that were calibrated).
        result: the calibration result (``cameras.<name>.T_cam_lidar`` / ``T_cam_lidar_initial`` ...).
        ground_truth: optional ``{camera: (4, 4)}`` true extrinsics (a third extrinsic to flip to, the errors).
        frames: how many frames per camera get crops (of the frames the joint fit used, else spread over the source).
        intensity_threshold: the binary intensity label's threshold on the [0, 1] scale (KITTI: 30/255).
        image_width: width of the whole-image thumbnails (px); crop_size: ``(w, h)`` of a crop (native px);
        crops: crops per frame.
    """
    out = Path(out)
    gt = {k: check_rigid(v, f"ground truth {k}") for k, v in (ground_truth or {}).items()}
    names, positions = _scan(source)
    index_of = {name: i for i, name in names}
    has_path = len(positions) > 1 and all(p is not None for p in positions)
    drive = any(is_drive_result(e) for e in result["cameras"].values())
    body = [f"<h1>{html.escape(title or 'robustcalib calibration report')}</h1>",
            f"<p class='note'>{html.escape(str(result.get('rig', '')))} &middot; method {html.escape(str(result.get('method')))}"
            f" &middot; {result.get('frames_total', len(source))} frame(s) &middot; {html.escape(str(result.get('checkpoint', '')))}"
            f" &middot; {datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}</p>", _camera_table(result)]
    intensities = []
    for cam, entry in result["cameras"].items():
        sid = "cam-" + "".join(ch if ch.isalnum() else "_" for ch in cam)
        word, css, sentence = verdict(entry)
        body.append(f'<section id="{sid}"><h2>{html.escape(cam)}: <span class="{css}">{word}</span></h2>'
                    f'<p class="verdict">{html.escape(sentence)}</p>')
        if entry.get("status") == FAILED or entry.get("T_cam_lidar_initial") is None:
            body.append("</section>")
            continue
        T_init = np.asarray(entry["T_cam_lidar_initial"], float)
        corr = entry.get("correction") if _applied(entry) else (entry.get("candidate_correction") or entry.get("correction"))
        if corr:
            u = entry.get("uncertainty") or {}
            sigma = (list(u["sigma_cm"]) + list(u["sigma_deg"])) if u.get("sigma_cm") and u.get("sigma_deg") else None
            truth = None
            if cam in gt:
                tc = correction_of(gt[cam], T_init)
                truth = list(tc["translation_cm"]) + list(tc["rotation_deg"])
            label = "correction applied" if _applied(entry) else "candidate correction (not applied)"
            body.append(svg_correction(list(corr["translation_cm"]) + list(corr["rotation_deg"]), sigma, truth, label))
        selected = [index_of[n] for n in entry.get("frames_selected") or [] if n in index_of]
        pool = sorted(selected) if selected else [i for i, _ in names]
        shown = [pool[int(k)] for k in np.unique(np.linspace(0, len(pool) - 1, min(frames, len(pool))).round())] if pool else []
        if has_path:
            pos = np.stack(positions)
            row = {i: r for r, (i, _) in enumerate(names)}
            body.append("<h3>drive</h3>" + svg_path(pos, [row[i] for i in selected if i in row],
                                                    [row[i] for i in shown if i in row]))
        variants = _variants(entry, gt.get(cam))
        buttons = "".join(f'<button class="flipbtn{" on" if i == min(1, len(variants) - 1) else ""}" data-i="{i}" '
                          f'style="border-color:{COLORS[k]}" onclick="show(\'{sid}\', {i})">{html.escape(k)}</button>'
                          for i, (k, _) in enumerate(variants))
        body.append(f'<h3>alignment</h3><div class="controls">show the points projected with: {buttons} '
                    f'<label><input type="checkbox" class="blink" onchange="blink(\'{sid}\', this.checked)"/> blink '
                    f'{html.escape(variants[0][0])} / {html.escape(variants[min(1, len(variants) - 1)][0])}</label></div>'
                    '<p class="note">overlay: points coloured by depth (near = red); edges: image edges in grey, LiDAR '
                    'depth discontinuities in the colour of the button. Aligned when the coloured silhouettes sit on '
                    'the grey edges.</p>')
        for i in shown:
            frame = source[i]
            if cam not in frame.images:
                continue
            intensities.append(np.asarray(frame.points)[:, 3])
            body.append(_crops_html(frame, cam, variants, crop_size, crops, image_width))
        if not is_drive_result(entry):
            body.append(_error_section(cam, entry, gt.get(cam)))
        body.append("</section>")
    if intensities:
        body.append("<h2>LiDAR intensity distribution</h2><p class='note'>Points of the shown frames, intensity on the "
                    "[0, 1] scale; the dashed line is the threshold of IntensityNet's binary label (paper Fig. 4).</p>")
        body.append(svg_histogram({"intensity": np.concatenate(intensities)}, bins=50, xlabel="intensity [0, 1]",
                                  threshold=intensity_threshold, width=640, height=240, value_range=(0.0, 1.0), log_y=True))
    if drive:
        body.append("<p class='note'>A drive result: the joint fit over the drive's independent views decided; the "
                    "single-frame estimates are not shown.</p>")
    style = ("body{font-family:sans-serif;margin:16px;color:#222;max-width:100%;overflow-wrap:anywhere}"
             "table{border-collapse:collapse;font-size:13px;max-width:100%}td,th{border:1px solid #ccc;padding:4px 8px}"
             "th{background:#eee}.row{display:flex;flex-wrap:wrap;gap:8px}figure{margin:0}"
             "figcaption{font-size:12px}.note{color:#666;font-size:12px}.verdict{font-size:15px;max-width:70em}"
             ".bad{color:#c00;font-weight:bold}.ok{color:#080;font-weight:bold}.warn{color:#b60;font-weight:bold}"
             "img{max-width:100%}img.thumb{display:block;width:900px;max-width:100%}"
             ".crops{display:flex;flex-wrap:wrap;gap:14px;margin:6px 0 14px}.pair{display:flex;flex-wrap:wrap;gap:4px}"
             "img.flip{display:block;image-rendering:pixelated;max-width:100%;height:auto}"
             "button.flipbtn{border:2px solid;background:#fff;margin:0 3px;padding:2px 8px;cursor:pointer}"
             "button.flipbtn.on{background:#ddd;font-weight:bold}svg{max-width:100%;height:auto}"
             "section{border-top:2px solid #ccc;margin-top:16px}")
    page = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><meta name='viewport' content='width=device-width'>"
            f"<title>{html.escape(title or 'robustcalib report')}</title><style>{style}</style>"
            f"<script>{_SCRIPT}</script></head><body>{''.join(body)}</body></html>")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(page)
    return out
