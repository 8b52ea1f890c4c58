"""Is this extrinsic still right? One answer per camera from a drive's joint verdict (``robustcalib check``).

The evidence is the sequence pipeline's (:func:`~robustcalib.evaluation.calibrate.calibrate_rig` with
``learned+joint``): the candidate (the extrinsic that fits all views best), how far it would move the current
extrinsic, its per-axis 1-sigma, the number of independent views, and the held-back test (each fold's correction,
fitted on the other views from the current extrinsic, scored on the views it never saw: ``t`` of the per-view
improvements, :func:`robustcalib.methods.joint.heldout_test`). :func:`judge` turns them into

* ``off`` -- every fold's held-back views improve with its correction, the best fit moves the extrinsic beyond the
  calibrate check's floor (2 cm or 0.2 deg), and either the held-back ``t`` exceeds :data:`T_OFF` or it exceeds
  :data:`T_LEAN` while the best fit lies beyond the tolerance: recalibrate (``robustcalib calibrate``);
* ``yes`` -- enough views, a well-posed fit (finite 1-sigma on every axis), no such evidence, and the best fit within
  the tolerance: rotation angle at most :data:`TOLERANCE_DEG`, translation at most :data:`TOLERANCE_CM` or twice the
  fit's translation 1-sigma (a drive that hardly constrains the translation moves it far by chance; the sentence
  then says how loosely it is constrained);
* ``cannot_tell`` -- otherwise: too few views, a flat or saddle-shaped cost, folds that disagree on a strong ``t``,
  or a best fit beyond the tolerance that the held-back views do not back. The answer says what would settle it (a
  longer drive with more views, a second drive: ``calibrate --confirm``).

Why not the verdict's ``VERDICT_Z`` (4) alone: that threshold also had to keep every *applied* correction from being
worse than the start; ``check`` applies nothing, it asks whether the current extrinsic is the best the data allow.
The constants were chosen on the simulated tuning seeds 500-519 (the verdict's own tuning runs,
``benchmarks/results/joint_verdict_tune.json``, replayed by ``benchmarks/check_drives.py --replay-tuning``): started
at the truth, every held-back ``t`` was at most 2.89 (the only one above ``T_LEAN`` had a best fit of 0.19 deg),
every best fit moved the rotation by at most 0.34 deg, and the translation beyond 6 cm only where its 1-sigma
exceeded 6 cm; decalibrated by up to 10 cm / 1 deg, every ``t`` but one (folds disagreeing) was at least 6.89. A
first rule (``off`` only above ``T_OFF``, a fixed 6 cm translation tolerance) was dropped after its first held-out
runs (``benchmarks/results/check_drives_rule1.md``); the rule is checked on other seeds and on kitti_raw by
``benchmarks/check_drives.py``.

Exit codes of ``robustcalib check`` (:data:`EXIT_CODES`): 0 yes, 1 off, 2 bad input (the CLI's convention for
every command), 3 cannot tell. Over several cameras the worst answer wins (off > cannot tell > yes).
"""

from __future__ import annotations

import numpy as np

#: Held-back ``t`` above which the views' preference for a correction counts as evidence that the rig is off.
T_OFF = 3.0
#: Held-back ``t`` above which views whose folds all agree *lean* towards a correction: with a best fit beyond the
#: tolerance, that is evidence enough that the rig is off.
T_LEAN = 1.0
#: A best fit moving the extrinsic by more than this (translation norm cm, rotation angle deg) without confirmation
#: is not evidence that the rig is right: ``cannot_tell``.
TOLERANCE_CM, TOLERANCE_DEG = 6.0, 0.4
#: A confirmed correction below both of these (the calibrate check's floor) leaves the rig within tolerance.
FLOOR_CM, FLOOR_DEG = 2.0, 0.2
ANSWERS = ("yes", "off", "cannot_tell")
EXIT_CODES = {"yes": 0, "off": 1, "cannot_tell": 3}
_RANK = {"yes": 0, "cannot_tell": 1, "off": 2}
AXES = ("tx", "ty", "tz", "rx", "ry", "rz")


def move_of(corr) -> tuple[float, float]:
    """(translation norm cm, rotation angle deg) of a ``{translation_cm, rotation_deg}`` correction (Euler XYZ)."""
    from scipy.spatial.transform import Rotation

    from robustcalib.geometry.transforms import EULER_CONVENTION

    t = float(np.linalg.norm(np.asarray(corr["translation_cm"], float)))
    r = float(np.degrees(Rotation.from_euler(EULER_CONVENTION, np.radians(corr["rotation_deg"])).magnitude()))
    return t, r


def _float(x, default=float("nan")) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return default


def judge(entry: dict, tolerance_cm: float = TOLERANCE_CM, tolerance_deg: float = TOLERANCE_DEG,
          t_off: float = T_OFF) -> dict:
    """The answer for one camera entry of ``result.yaml`` (a joint verdict, read defensively: missing keys count as
    missing evidence). Returns ``answer`` (:data:`ANSWERS`), ``sentence`` (one line, for people), ``views``,
    ``t``, ``move`` (``{translation_cm, rotation_deg}``: how far the candidate would move the extrinsic),
    ``correction`` (the candidate's per-axis correction, cm / deg), ``sigma`` (per axis, cm / deg, 1-sigma) and
    ``settle`` (what would settle a ``cannot_tell``; empty otherwise).

    >>> e = {"status": "no_improvement", "frames_used": 8, "heldout": {"t": 0.4, "fold_means": [1e-4, -1e-4, 0.0]},
    ...      "candidate_correction": {"translation_cm": [1.0, 0.5, 0.0], "rotation_deg": [0.05, 0.0, 0.02]},
    ...      "uncertainty": {"sigma_cm": [2.0, 2.0, 3.0], "sigma_deg": [0.1, 0.1, 0.1]}}
    >>> judge(e)["answer"]
    'yes'
    >>> judge({**e, "heldout": {"t": 7.0, "fold_means": [1e-3, 2e-3, 1e-3]},
    ...        "candidate_correction": {"translation_cm": [5.0, 0, 0], "rotation_deg": [0.5, 0, 0]}})["answer"]
    'off'
    >>> judge({**e, "frames_used": 3, "status": "unobservable"})["answer"]
    'cannot_tell'
    """
    from robustcalib.methods.joint import MIN_FRAMES

    status = entry.get("status")
    if status == "failed":
        return {"answer": "cannot_tell", "sentence": f"cannot tell: the camera could not be calibrated ({entry.get('error')})",
                "views": 0, "t": float("nan"), "move": None, "correction": None, "sigma": None,
                "settle": "fix the input named in the error"}
    views = int(entry.get("frames_used") or 0)
    held = entry.get("heldout") or {}
    t = _float(held.get("t"))
    fold_means = [_float(x) for x in held.get("fold_means") or []]
    corr = entry.get("candidate_correction") or entry.get("correction")
    move_t, move_r = move_of(corr) if corr else (float("nan"), float("nan"))
    unc = entry.get("uncertainty") or {}
    sigma = [_float(x, float("inf")) for x in list(unc.get("sigma_cm") or [np.inf] * 3) + list(unc.get("sigma_deg") or [np.inf] * 3)]
    out = {"views": views, "t": t, "move": {"translation_cm": move_t, "rotation_deg": move_r},
           "correction": corr, "sigma": sigma, "settle": ""}
    moves = f"the best fit would move the extrinsic by {move_t:.1f} cm / {move_r:.2f} deg"
    more = (f"a longer drive (at least {MIN_FRAMES} views, each {_view_m():g} m apart, with structure at several "
            "depths) or a second drive of the rig (`robustcalib calibrate RIG --confirm OTHER`)")
    if views < MIN_FRAMES or not np.isfinite(t) or not fold_means:
        return {**out, "answer": "cannot_tell", "settle": more,
                "sentence": f"cannot tell: {views} independent view(s), the held-back test needs {MIN_FRAMES}"
                            + (f" ({entry['reason']})" if entry.get("reason") else "") + f"; {moves}"}
    if not all(np.isfinite(sigma)):
        return {**out, "answer": "cannot_tell", "settle": more,
                "sentence": f"cannot tell: the cost over {views} views is flat or saddle-shaped along some direction "
                            f"(no finite 1-sigma); {moves}"}
    agree = all(m > 0 for m in fold_means)
    beyond_floor = move_t > FLOOR_CM or move_r > FLOOR_DEG
    # large: beyond the tolerance; for the translation also beyond twice the fit's own 1-sigma (a drive that hardly
    # constrains the translation moves it far by chance: tuning seeds 508 and 515)
    sigma_t = float(np.linalg.norm(sigma[:3]))
    large = move_t > max(tolerance_cm, 2.0 * sigma_t) or move_r > tolerance_deg
    if agree and beyond_floor and (t > t_off or (t > T_LEAN and large)):
        why = (f"all prefer a correction (t {t:.1f} > {t_off:g})" if t > t_off else
               f"all lean towards a correction (t {t:.1f} > {T_LEAN:g}) beyond the tolerance")
        return {**out, "answer": "off",
                "sentence": f"off: {views} independent views, held back in {len(fold_means)} folds, {why}; {moves}: "
                            "recalibrate (`robustcalib calibrate`)"}
    if t > t_off and not agree:
        bad = next(k for k, m in enumerate(fold_means) if not m > 0)
        return {**out, "answer": "cannot_tell", "settle": more,
                "sentence": f"cannot tell: the held-back views prefer a correction (t {t:.1f}) but those of fold "
                            f"{bad + 1} of {len(fold_means)} do not; {moves}"}
    if large:
        return {**out, "answer": "cannot_tell", "settle": more,
                "sentence": f"cannot tell: {moves}, beyond the tolerance {tolerance_cm:g} cm / {tolerance_deg:g} deg, "
                            f"and the {views} held-back views do not confirm it (t {t:.1f}"
                            + ("" if agree else ", folds disagree") + ")"}
    small = " (a correction is confirmed, but it is below 2 cm / 0.2 deg)" if t > t_off else ""
    weak = "; translation constrained only to +-{:.1f} cm (2-sigma)".format(2 * sigma_t) if 2 * sigma_t > tolerance_cm else ""
    return {**out, "answer": "yes",
            "sentence": f"yes: over {views} independent views the held-back frames do not prefer a correction "
                        f"(t {t:.1f}){small}; {moves}, within the tolerance {tolerance_cm:g} cm / "
                        f"{tolerance_deg:g} deg{weak}"}


def _view_m() -> float:
    from robustcalib.methods.joint import VIEW_DISTANCE_M

    return VIEW_DISTANCE_M


def judge_result(result: dict, **kwargs) -> dict:
    """:func:`judge` for every camera of a ``result.yaml`` mapping: ``{"answer": worst, "cameras": {name: judged}}``."""
    cams = {name: judge(e, **kwargs) for name, e in (result.get("cameras") or {}).items()}
    worst = max((c["answer"] for c in cams.values()), key=_RANK.get, default="cannot_tell")
    return {"answer": worst, "cameras": cams}


def format_check(judged: dict) -> str:
    """Lines for people: per camera the answer in a sentence, then the per-axis evidence."""
    lines = []
    for name, c in judged["cameras"].items():
        lines.append(f"{name}: {c['sentence']}")
        if c.get("correction") and c.get("sigma"):
            vals = list(c["correction"]["translation_cm"]) + list(c["correction"]["rotation_deg"])
            cells = [f"{a} {v:+.2f} +- {s:.2f}" for a, v, s in zip(AXES, vals, c["sigma"])]
            lines.append("    best-fit correction +- 1-sigma: " + ", ".join(cells[:3]) + " cm; " + ", ".join(cells[3:]) + " deg")
        if c.get("settle"):
            lines.append(f"    what would settle it: {c['settle']}")
    word = {"yes": "YES, the extrinsic is still right", "off": "NO, the extrinsic is off",
            "cannot_tell": "CANNOT TELL"}[judged["answer"]]
    lines.append(f"answer: {word} (exit {EXIT_CODES[judged['answer']]})")
    return "\n".join(lines)
