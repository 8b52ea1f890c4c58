"""The pictures of the HTML report (:mod:`robustcalib.evaluation.report`): crops where the depth edges are
strongest, the edge view, the per-axis correction chart and the drive's path.

Conventions: images are ``(H, W, 3)`` uint8 RGB; a crop box is ``(u0, v0, u1, v1)`` in pixels (``u`` right,
``v`` down, end-exclusive); extrinsics are ``T_cam_lidar (4, 4)`` (LiDAR -> camera). Charts are inline SVG
strings (no plotting library, no external resource).
"""

from __future__ import annotations

import html

import numpy as np
import torch

from robustcalib.evaluation.alignment import depth_edge_mask, image_gradient
from robustcalib.geometry.projection import project_lidar

AXES = ("tx", "ty", "tz", "rx", "ry", "rz")


def project(frame, camera: str, T) -> tuple[np.ndarray, np.ndarray]:
    """``(uv (M, 2), depth (M,))`` of the frame's points inside the camera's image with the extrinsic ``T``."""
    cam = frame.camera(camera)
    dist = torch.as_tensor(cam.distortion)[None] if cam.distortion.size else None
    proj = project_lidar(torch.as_tensor(np.asarray(frame.points, np.float64)[None, :, :3]),
                         torch.as_tensor(np.asarray(T, np.float64))[None], torch.as_tensor(cam.K)[None], dist,
                         cam.image_size)
    ok = proj["valid"][0].numpy()
    return proj["uv"][0].numpy()[ok], proj["depth"][0].numpy()[ok]


def edge_points(frame, camera: str, T) -> np.ndarray:
    """``(E, 2)`` pixel positions of the LiDAR depth discontinuities (foreground silhouettes,
    :func:`~robustcalib.evaluation.alignment.depth_edge_mask`) projected with ``T``."""
    uv, depth = project(frame, camera, T)
    return uv[depth_edge_mask(uv, depth)] if len(uv) else np.zeros((0, 2))


def crop_boxes(frame, camera: str, T, size=(320, 160), count: int = 2) -> list:
    """Up to ``count`` non-overlapping boxes of ``size = (w, h)`` (at most a third of the image's width and half its
    height, so that a crop zooms in) holding the most LiDAR
    depth-edge points at ``T``, weighted by the image gradient under them (edges the eye can judge).

    >>> from robustcalib.data.frame import Camera, Frame
    >>> cam = Camera("c", 64, 48, [[40.0, 0, 31.5], [0, 40.0, 23.5], [0, 0, 1]], np.eye(4))
    >>> f = Frame(np.zeros((0, 4), np.float32), {"c": np.zeros((48, 64, 3), np.uint8)}, {"c": cam})
    >>> crop_boxes(f, "c", np.eye(4), (32, 16))      # no points: the centre
    [(16, 16, 48, 32)]
    """
    H, W = frame.camera(camera).image_size
    w, h = max(1, min(size[0], W // 3 if W >= 96 else W)), max(1, min(size[1], H // 2 if H >= 64 else H))
    pts = edge_points(frame, camera, T)
    score = np.zeros((H, W))
    if len(pts):
        px = np.clip(np.rint(pts).astype(int), 0, [W - 1, H - 1])
        grad = image_gradient(frame.image(camera), 1.0)
        np.add.at(score, (px[:, 1], px[:, 0]), 0.2 + grad[px[:, 1], px[:, 0]] / max(float(grad.mean()), 1e-9))
    if not score.any():
        return [((W - w) // 2, (H - h) // 2, (W - w) // 2 + w, (H - h) // 2 + h)]
    ii = np.pad(score, ((1, 0), (1, 0))).cumsum(0).cumsum(1)     # integral image: window sums in O(1)
    win = ii[h:, w:] - ii[:-h, w:] - ii[h:, :-w] + ii[:-h, :-w]  # (H - h + 1, W - w + 1), top-left indexed
    boxes = []
    for _ in range(count):
        v0, u0 = np.unravel_index(int(np.argmax(win)), win.shape)
        if win[v0, u0] <= 0:
            break
        boxes.append((int(u0), int(v0), int(u0) + w, int(v0) + h))
        win[max(0, v0 - h + 1):v0 + h, max(0, u0 - w + 1):u0 + w] = -1.0  # no overlap with this box
    return boxes


def edge_view(frame, camera: str, T, color=(255, 60, 60)) -> np.ndarray:
    """The edge view ``(H, W, 3)`` uint8: the image's gradient magnitude in grey, the LiDAR depth discontinuities
    projected with ``T`` on top in ``color`` (2x2 pixels). Aligned when the coloured points sit on grey edges."""
    grad = image_gradient(frame.image(camera), 1.0)
    top = max(float(np.percentile(grad, 99)), 1e-9)
    grey = (np.clip(grad / top, 0, 1) * 200).astype(np.uint8)
    out = np.repeat(grey[..., None], 3, axis=2)
    H, W = grey.shape
    pts = edge_points(frame, camera, T)
    if len(pts):
        px = np.floor(pts).astype(int)
        for du in (0, 1):
            for dv in (0, 1):
                u, v = px[:, 0] + du, px[:, 1] + dv
                ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
                out[v[ok], u[ok]] = color
    return out


def draw_boxes(image: np.ndarray, boxes, color=(255, 255, 0), width: int = 2) -> np.ndarray:
    """A copy of ``image`` with the outlines of ``boxes``."""
    out = np.array(image, copy=True)
    for u0, v0, u1, v1 in boxes:
        out[v0:v0 + width, u0:u1] = color
        out[max(v1 - width, 0):v1, u0:u1] = color
        out[v0:v1, u0:u0 + width] = color
        out[v0:v1, max(u1 - width, 0):u1] = color
    return out


def svg_correction(values, sigma=None, truth=None, label: str = "correction", width: int = 560) -> str:
    """Per-axis chart: a bar per axis for ``values (6,)`` (cm, deg) with its 1-sigma whisker ``sigma (6,)`` and,
    when known, a blue tick at the correction that would be right (``truth (6,)``). Translation and rotation get
    their own scale.

    >>> s = svg_correction([1, -2, 0, 0.1, 0, 0], [0.5] * 3 + [0.05] * 3, [1, -2, 0.2, 0.1, 0, 0])
    >>> s.startswith("<svg") and s.count("<rect") == 1 + 6 and "tz" in s
    True
    """
    vals = np.asarray(values, float)
    sig = np.full(6, np.nan) if sigma is None else np.asarray(sigma, float)
    tru = None if truth is None else np.asarray(truth, float)
    row, top, lab, right = 22, 20, 40, 130
    half = (width - lab - right) / 2
    height = top + 6 * row + 16
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" font-family="sans-serif" '
             f'font-size="11"><rect x="0" y="0" width="{width}" height="{height}" fill="#fafafa"/>'
             f'<text x="{lab}" y="13">{html.escape(label)} (bar), 1-sigma (whisker)'
             + (", right correction (blue tick)" if tru is not None else "") + "</text>"]
    for block, unit in ((slice(0, 3), "cm"), (slice(3, 6), "deg")):
        spans = [np.abs(vals[block])]
        if np.isfinite(sig[block]).any():
            spans.append(np.abs(vals[block]) + np.where(np.isfinite(sig[block]), sig[block], 0))
        if tru is not None:
            spans.append(np.abs(tru[block]))
        scale = max(float(np.max(np.concatenate(spans))), 1e-6) * 1.1
        x0 = lab + half
        for k in range(block.start, block.stop):
            y = top + k * row + 4
            def sx(x):
                return x0 + x / scale * (half - 6)
            parts.append(f'<text x="4" y="{y + 11}">{AXES[k]}</text>')
            a, b = sorted((sx(0), sx(vals[k])))
            parts.append(f'<rect x="{a:.1f}" y="{y + 2}" width="{max(b - a, 1):.1f}" height="10" fill="#2ca02c" '
                         f'fill-opacity="0.7"/>')
            if np.isfinite(sig[k]):
                lo, hi = sx(vals[k] - sig[k]), sx(vals[k] + sig[k])
                lo, hi = max(lo, lab), min(hi, width - right)
                parts.append(f'<line x1="{lo:.1f}" y1="{y + 7}" x2="{hi:.1f}" y2="{y + 7}" stroke="#000"/>'
                             f'<line x1="{lo:.1f}" y1="{y + 3}" x2="{lo:.1f}" y2="{y + 11}" stroke="#000"/>'
                             f'<line x1="{hi:.1f}" y1="{y + 3}" x2="{hi:.1f}" y2="{y + 11}" stroke="#000"/>')
            if tru is not None:
                parts.append(f'<line x1="{sx(tru[k]):.1f}" y1="{y}" x2="{sx(tru[k]):.1f}" y2="{y + 14}" '
                             f'stroke="#1f77b4" stroke-width="3"/>')
            s = f" +- {sig[k]:.2f}" if np.isfinite(sig[k]) else ""
            parts.append(f'<text x="{width - 4}" y="{y + 11}" text-anchor="end">{vals[k]:+.2f}{s} {unit}</text>')
        parts.append(f'<line x1="{x0}" y1="{top + block.start * row}" x2="{x0}" y2="{top + block.stop * row}" '
                     f'stroke="#999"/>')
    parts.append("</svg>")
    return "".join(parts)


def svg_path(positions, used=(), shown=(), width: int = 420, height: int = 300) -> str:
    """The drive seen from above: ``positions (F, 2)`` (x, y in metres, world frame) as a grey line with a dot per
    frame; frames in ``used`` (indices) green, frames in ``shown`` circled. Equal scale on both axes.

    >>> svg_path([[0, 0], [1, 0], [2, 1]], used=[0, 2], shown=[2]).count("<circle")   # a dot per frame, a ring per shown frame
    4
    """
    P = np.asarray(positions, float).reshape(-1, 2)
    lo, hi = P.min(0), P.max(0)
    span = max(float((hi - lo).max()), 1.0)
    m = 20
    s = min(width, height) - 2 * m
    height = int(min(height, max(70, (hi - lo)[1] / span * s + 2 * m + 14)))  # a straight drive needs no square

    def xy(p):
        return m + (p[0] - lo[0]) / span * s, height - m - (p[1] - lo[1]) / span * s

    pts = " ".join(f"{x:.1f},{y:.1f}" for x, y in map(xy, P))
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" font-family="sans-serif" '
             f'font-size="11"><rect x="0" y="0" width="{width}" height="{height}" fill="#fafafa"/>',
             f'<polyline points="{pts}" fill="none" stroke="#999" stroke-width="1.5"/>']
    used, shown = set(int(i) for i in used), set(int(i) for i in shown)
    for i, p in enumerate(P):
        x, y = xy(p)
        parts.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="{4 if i in used else 2}" '
                     f'fill="{"#2ca02c" if i in used else "#999"}"/>')
        if i in shown:
            parts.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="8" fill="none" stroke="#d62728" stroke-width="2"/>')
    parts.append(f'<text x="{m}" y="14">{span:.1f} m across; green: frames the fit used; red ring: frames shown '
                 f'below</text></svg>')
    return "".join(parts)
