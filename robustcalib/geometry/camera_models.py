"""Camera models: camera-frame point -> distorted normalised coordinates, the one home of every lens model.

:mod:`robustcalib.geometry.projection` multiplies the result by ``K`` (``u = fx x + s y + cx``, ``v = fy y + cy``).
Three models, with their parameter vector (``params``, what the projection functions take as ``distortion``):

* ``"pinhole"`` (code 0): OpenCV ``(k1, k2, p1, p2[, k3])`` on ``(x/z, y/z)``, exactly ``cv2.projectPoints``;
  ``D`` in {0, 4, 5}.
* ``"fisheye"`` (code 1): OpenCV fisheye / Kalibr ``pinhole-equi``: ``theta = atan(r)``, ``r = |(x/z, y/z)|``,
  ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``, coordinates scaled by
  ``theta_d / r``; exactly ``cv2.fisheye.projectPoints`` (whose skew ``alpha`` is ``K[0, 1] / fx``).
  ``params = (k1, k2, k3, k4)``.
* ``"mei"`` (code 2): the unified / omnidirectional model (Mei 2007, Kalibr ``omni-radtan``): the point on the unit
  sphere shifted by ``xi`` along z, ``(x, y) / (z + xi |p|)``, then OpenCV radtan ``(k1, k2, p1, p2)``; exactly
  ``cv2.omnidir.projectPoints``. ``params = (xi, k1, k2, p1, p2)``.

Every model marks a point valid only when ``z > min_depth`` (in front of the camera: the pseudo-image and the
z-buffer work with the depth ``z``, so a lens seeing more than 180 degrees is cut at 180) and where its radial map
is monotonic (past the fold a point would land in a wrong place). Batches may mix models: ``model`` is a name,
an int code or a ``(B,)`` int64 tensor of codes (then ``params`` is ``(B, 5)``, each row padded with zeros).

>>> x, y, z = torch.tensor([0.5]), torch.tensor([0.0]), torch.tensor([1.0])
>>> xn, yn, ok = normalized(x, y, z, torch.zeros(4), "fisheye")
>>> round(float(xn), 6), bool(ok)        # atan(0.5): the equidistant map
(0.463648, True)
"""

from __future__ import annotations

import torch

from robustcalib.errors import fail

MODELS = ("pinhole", "fisheye", "mei")
#: number of entries of each model's parameter vector
PARAM_SIZES = {"pinhole": (0, 4, 5), "fisheye": (4,), "mei": (5,)}


def model_code(model, where: str = "camera") -> int:
    """A model name (or code) -> its int code; a one-line error for an unknown one."""
    if isinstance(model, int) and not isinstance(model, bool) and 0 <= model < len(MODELS):
        return model
    if model not in MODELS:
        raise fail(where, f"unknown camera model {model!r} (known: {', '.join(MODELS)})")
    return MODELS.index(model)


def is_pinhole(model) -> bool:
    """True for ``None``, ``"pinhole"``, code 0 or a tensor of zeros (then the pinhole fast paths apply)."""
    if model is None:
        return True
    if torch.is_tensor(model):
        return not bool(torch.any(model != 0))
    return model_code(model) == 0


def _radtan(x, y, d):
    """OpenCV radial-tangential distortion ``d (..., >=4)`` (``k1 k2 p1 p2 [k3]``) on columns; elementwise."""
    k1, k2, p1, p2 = (d[..., i] for i in range(4))
    k3 = d[..., 4] if d.shape[-1] > 4 else torch.zeros_like(k1)
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    monotonic = (1 + r2 * (3 * k1 + r2 * (5 * k2 + r2 * 7 * k3))) > 0
    return xd, yd, monotonic


def _fisheye(x, y, z, d):
    a, b = x / z, y / z
    r = torch.sqrt(a * a + b * b)
    th = torch.atan(r)
    t2 = th * th
    k1, k2, k3, k4 = (d[..., i] for i in range(4))
    th_d = th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    small = r < 1e-8
    scale = torch.where(small, torch.ones_like(r), th_d / torch.where(small, torch.ones_like(r), r))
    monotonic = (1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))) > 0
    return a * scale, b * scale, monotonic


def _mei(x, y, z, d):
    xi = d[..., 0]
    s = z + xi * torch.sqrt(x * x + y * y + z * z)
    ok = s > 0
    s = torch.where(ok, s, torch.ones_like(s))
    xd, yd, monotonic = _radtan(x / s, y / s, d[..., 1:5])
    return xd, yd, ok & monotonic


_FUNCS = {1: _fisheye, 2: _mei}


def normalized(x: torch.Tensor, y: torch.Tensor, z: torch.Tensor, params: torch.Tensor | None, model):
    """Camera-frame columns ``x, y, z`` (one shape; ``z > 0`` assumed, the caller masks the rest) -> distorted
    normalised ``(xn, yn, ok)`` (``ok``: inside the model's monotonic range).

    ``params (..., D)`` broadcasts against the columns once indexed (``params[..., i]``); ``model`` is a name, a
    code or an int tensor of codes broadcasting against the columns. Every step is elementwise.
    """
    dt = x.dtype
    if params is None or params.shape[-1] == 0:
        params = torch.zeros(5, dtype=dt, device=x.device)
    params = params.to(dt)
    if params.shape[-1] < 5:
        params = torch.nn.functional.pad(params, (0, 5 - params.shape[-1]))
    if not torch.is_tensor(model):
        code = model_code(model)
        if code == 0:
            xd, yd, ok = _radtan(x / z, y / z, params)
            return xd, yd, ok
        return _FUNCS[code](x, y, z, params)
    xd = torch.zeros_like(x)
    yd = torch.zeros_like(x)
    ok = torch.zeros(x.shape, dtype=torch.bool, device=x.device)
    model = torch.broadcast_to(model.to(x.device), x.shape)
    for code in torch.unique(model).tolist():
        fx, fy, fok = _radtan(x / z, y / z, params) if code == 0 else _FUNCS[int(code)](x, y, z, params)
        m = model == code
        xd, yd, ok = torch.where(m, fx, xd), torch.where(m, fy, yd), torch.where(m, fok, ok)
    return xd, yd, ok


def check_params(where: str, model, params) -> None:
    """One-line error unless ``params`` (any array-like ``(D,)``) fits ``model`` (a name)."""
    n = len(params)
    if n not in PARAM_SIZES[model]:
        want = {"pinhole": "[] or OpenCV [k1, k2, p1, p2(, k3)]", "fisheye": "OpenCV fisheye [k1, k2, k3, k4]",
                "mei": "[xi, k1, k2, p1, p2]"}[model]
        raise fail(where, f"{model} parameters must be {want}, got {n} values")
