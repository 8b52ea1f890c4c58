"""Is this extrinsic still right? One answer per camera from a drive's joint verdict (``robustcalib check``).

The evidence is the sequence pipeline's (:func:`~robustcalib.evaluation.calibrate.calibrate_rig` with
``learned+joint``): the candidate (the extrinsic that fits all views best), how far it would move the current
extrinsic, its per-axis 1-sigma, the number of independent views, and the held-back test
(:func:`robustcalib.methods.joint.heldout_test`): each of the three folds' corrections is fitted on the other views
from the current extrinsic and scored on the views it never saw. The **held-back gain** is the median over the folds
of the mean per-view cost improvement ``c_f(T_init) - c_f(T_fold)`` on those views (the joint cost's units): how
much better views that no fit saw line up after a correction. :func:`judge` turns it into

* ``off`` -- the held-back gain exceeds :data:`GAIN_OFF`, the mean improvement is more than :data:`T_MIN`
  standard errors above zero (the paired ``t``) and the best fit moves the extrinsic beyond the calibrate check's
  floor (2 cm or 0.2 deg): recalibrate (``robustcalib calibrate``). A flat or saddle-shaped cost does not block it:
  the unseen views gain, whatever the fit's shape;
* ``yes`` -- enough views, a well-posed fit (finite 1-sigma on every axis), a held-back gain at most
  :data:`GAIN_YES` (the views do not prefer a correction) and the best fit within the tolerance: rotation angle at
  most :data:`TOLERANCE_DEG`, translation at most :data:`TOLERANCE_CM` or twice the fit's translation 1-sigma (a
  drive that hardly constrains the translation moves it far by chance; the sentence then says how loosely);
* ``cannot_tell`` -- otherwise: too few views, a flat or saddle-shaped cost (a misalignment along the flat direction
  would not show), a gain between :data:`GAIN_YES` and :data:`GAIN_OFF`, a large gain whose mean is not above its
  noise, or a best fit beyond the tolerance that the held-back views do not back (a biased cost at the truth and a
  decalibration the held-back fits miss look alike there). The answer says what would settle it (a longer drive
  with more views, a second drive: ``calibrate --confirm``).

Why the gain and not the held-back ``t``: ``t`` measures how *sure* the improvement is, not how *large*. On drives at
the truth whose cost is slightly biased every fold gains a little and ``t`` reached 2.5-2.9 (simulated seeds 514 and
42007, kitti_raw 2.0), while a rig decalibrated by 5 cm / 0.5 deg reached only 1.8-2.9 on kitti_raw (7 views) and
simulated seed 42008, its gains large but one fold disagreeing; on those runs the gains of the two kinds did not
overlap. Rules on ``t`` (rule 1: ``off`` above 3 with every fold agreeing; rule 2: also above 1 with a best fit
beyond a 6 cm / 0.4 deg tolerance) are kept as negative results (``benchmarks/results/check_drives_rule1.md``,
``check_drives_rule2.md``).

The constants were chosen on the simulated tuning seeds 500-519 only, each seed at its truth and decalibrated by
5 cm / 0.5 deg, on drives of 12 frames (``benchmarks/check_drives.py --seeds 500-519 --name check_drives_tune5``)
and of 7 frames, as many independent views as kitti_raw has (``--frames 7 --name check_drives_tune7``);
``--gains --name check_drives_tune5,check_drives_tune7`` prints the choice: ``GAIN_YES`` is the largest gain at the
truth (1.29e-3), rounded up; ``GAIN_OFF`` twice that, lowered to the smallest decalibrated gain above ``GAIN_YES``
(1.46e-3, seed 516 at 7 frames), rounded down: 1.4e-3. That value rests on this one drive: without seed 516 the
procedure gives 2.5e-3 (``check_drives_rules.md``, seeds left out one at a time). Three decalibrated drives gained
nothing (-8.5e-4, -7.6e-4, -2.5e-4: their held-back fits missed). On 12 frames alone the procedure gave 2.6e-3 (the
margin factor 2), which left two kitti_raw decalibrations (gains 2.3e-3 and 2.5e-3) at cannot tell; the 7-frame
tuning runs were added for that reason and the rules compared were written down before they were read
(``benchmarks/results/check_drives_plan.md``, scored by ``benchmarks/check_rules.py``: a held-back / in-sample gain
ratio did not separate the tuning runs, so it is not used). The off answer's ``t > T_MIN`` keeps a large gain of one fold from calling a right rig off (as on
held-out seed 43000 at its truth, 12 frames: gain 1.9e-3, t -0.03). The margin between the thresholds is small: a
right rig whose cost is biased can read off (held-out seed 43000 at 7 frames: gain 2.2e-3, t 3.6), where
``calibrate`` still applies nothing unless its own held-back test passes. The rule is checked on held-out seeds
(43000-43009, 12 and 7 frames) and on kitti_raw, the one real drive, whose draws 1-10 were seen before the choice
and 11-20 were not (``benchmarks/check_drives.py``, docs/RESULTS.md, "robustcalib check"). Of those ten, draw 19
reads yes on a rig 5 cm / 0.5 deg off, under the old thresholds too: its error lies mostly along tz, which
kitti_raw's 7 views constrain only to about 10 cm (1-sigma), and its gain (1.29e-3) is a right rig's (kitti_raw at
its truth: 1.09e-3); the answer then says how loosely the translation is constrained.

Exit codes of ``robustcalib check`` (:data:`EXIT_CODES`): 0 yes, 1 off, 2 bad input (the CLI's convention for
every command), 3 cannot tell. Over several cameras the worst answer wins (off > cannot tell > yes).
"""

from __future__ import annotations

import numpy as np

#: Held-back gain (cost per view, the joint cost's units) above which the views prefer a correction by more than a
#: right rig's views do: evidence that the rig is off. The gain is the median over the folds of the mean per-view
#: improvement ``c_f(T_init) - c_f(T_fold)`` on the views each fold's fit never saw.
GAIN_OFF = 14e-4
#: Held-back gain at most this (and nothing else missing): the views do not prefer a correction: ``yes``.
GAIN_YES = 13e-4
#: The off answer also needs the mean held-back improvement this many standard errors above zero (the paired ``t``).
T_MIN = 1.0
#: A confirmed correction below both of these (the calibrate check's floor) leaves the rig within tolerance.
FLOOR_CM, FLOOR_DEG = 2.0, 0.2
#: A best fit moving the extrinsic by more than this (translation norm cm, rotation angle deg) is not answered yes:
#: with a small held-back gain, it is cannot tell. The translation may also move up to twice the fit's own
#: translation 1-sigma (a drive that hardly constrains the translation moves it far by chance).
TOLERANCE_CM, TOLERANCE_DEG = 6.0, 0.4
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
          gain_off: float = GAIN_OFF, gain_yes: float = GAIN_YES) -> dict:
    """The answer for one camera entry of ``result.yaml`` (a joint verdict, read defensively: missing keys count as
    missing evidence). Returns ``answer`` (:data:`ANSWERS`), ``sentence`` (one line, for people), ``views``,
    ``t``, ``gain`` (the held-back gain, cost per view), ``move`` (``{translation_cm, rotation_deg}``: how far the
    candidate would move the extrinsic), ``correction`` (the candidate's per-axis correction, cm / deg), ``sigma``
    (per axis, cm / deg, 1-sigma) and ``settle`` (what would settle a ``cannot_tell``; empty otherwise).

    >>> e = {"status": "no_improvement", "frames_used": 8, "heldout": {"t": 0.4, "fold_means": [1e-4, -1e-4, 0.0]},
    ...      "candidate_correction": {"translation_cm": [1.0, 0.5, 0.0], "rotation_deg": [0.05, 0.0, 0.02]},
    ...      "uncertainty": {"sigma_cm": [2.0, 2.0, 3.0], "sigma_deg": [0.1, 0.1, 0.1]}}
    >>> judge(e)["answer"]
    'yes'
    >>> judge({**e, "heldout": {"t": 2.0, "fold_means": [3e-3, 4e-3, -1e-4]},
    ...        "candidate_correction": {"translation_cm": [5.0, 0, 0], "rotation_deg": [0.5, 0, 0]}})["answer"]
    'off'
    >>> judge({**e, "frames_used": 3, "status": "unobservable"})["answer"]
    'cannot_tell'
    """
    from robustcalib.methods.joint import MIN_FRAMES

    status = entry.get("status")
    if status == "failed":
        return {"answer": "cannot_tell", "sentence": f"cannot tell: the camera could not be calibrated ({entry.get('error')})",
                "views": 0, "t": float("nan"), "gain": float("nan"), "move": None, "correction": None, "sigma": None,
                "settle": "fix the input named in the error"}
    views = int(entry.get("frames_used") or 0)
    held = entry.get("heldout") or {}
    t = _float(held.get("t"))
    fold_means = [_float(x) for x in held.get("fold_means") or []]
    gain = float(np.median(fold_means)) if fold_means and all(np.isfinite(fold_means)) else float("nan")
    corr = entry.get("candidate_correction") or entry.get("correction")
    move_t, move_r = move_of(corr) if corr else (float("nan"), float("nan"))
    unc = entry.get("uncertainty") or {}
    sigma = [_float(x, float("inf")) for x in list(unc.get("sigma_cm") or [np.inf] * 3) + list(unc.get("sigma_deg") or [np.inf] * 3)]
    out = {"views": views, "t": t, "gain": gain, "move": {"translation_cm": move_t, "rotation_deg": move_r},
           "correction": corr, "sigma": sigma, "settle": ""}
    moves = f"the best fit would move the extrinsic by {move_t:.1f} cm / {move_r:.2f} deg"
    more = (f"a longer drive (at least {MIN_FRAMES} views, each {_view_m():g} m apart, with structure at several "
            "depths) or a second drive of the rig (`robustcalib calibrate RIG --confirm OTHER`)")
    if views < MIN_FRAMES or not np.isfinite(t) or not np.isfinite(gain):
        return {**out, "answer": "cannot_tell", "settle": more,
                "sentence": f"cannot tell: {views} independent view(s), the held-back test needs {MIN_FRAMES}"
                            + (f" ({entry['reason']})" if entry.get("reason") else "") + f"; {moves}"}
    k, n_gain = len(fold_means), sum(m > 0 for m in fold_means)
    gains = (f"the views held back from each fold's fit gain {gain:.1e} per view from its correction (median of {k} "
             f"folds, {n_gain} of {k} gain; t {t:.1f})")
    beyond_floor = move_t > FLOOR_CM or move_r > FLOOR_DEG
    if gain > gain_off and t > T_MIN and beyond_floor:
        return {**out, "answer": "off",
                "sentence": f"off: {views} independent views; {gains}, above {gain_off:.1e}; {moves}: recalibrate "
                            "(`robustcalib calibrate`)"}
    if gain > gain_off and t > T_MIN:
        return {**out, "answer": "yes",
                "sentence": f"yes: {views} independent views; {gains}, but {moves}, below the floor "
                            f"{FLOOR_CM:g} cm / {FLOOR_DEG:g} deg"}
    if gain > gain_off:
        return {**out, "answer": "cannot_tell", "settle": more,
                "sentence": f"cannot tell: {gains}: above {gain_off:.1e}, but the mean gain is within {T_MIN:g} "
                            f"standard error of zero; {moves}"}
    if not all(np.isfinite(sigma)):
        return {**out, "answer": "cannot_tell", "settle": more,
                "sentence": f"cannot tell: the cost over {views} views is flat or saddle-shaped along some direction "
                            f"(no finite 1-sigma), so a misalignment along it would not show; {gains}; {moves}"}
    if gain > gain_yes:
        return {**out, "answer": "cannot_tell", "settle": more,
                "sentence": f"cannot tell: {gains}: more than a right rig's ({gain_yes:.1e}), not enough for off "
                            f"({gain_off:.1e}); {moves}"}
    sigma_t = float(np.linalg.norm(sigma[:3]))
    if move_t > max(tolerance_cm, 2.0 * sigma_t) or move_r > tolerance_deg:
        return {**out, "answer": "cannot_tell", "settle": more,
                "sentence": f"cannot tell: {moves}, beyond the tolerance {tolerance_cm:g} cm / {tolerance_deg:g} deg, "
                            f"and {gains}: at most {gain_yes:.1e}, they do not back it"}
    loose = "; translation constrained only to +-{:.1f} cm (2-sigma)".format(2 * sigma_t) if 2 * sigma_t > tolerance_cm else ""
    return {**out, "answer": "yes",
            "sentence": f"yes: {views} independent views; {gains}, at most {gain_yes:.1e}: the views do not "
                        f"prefer a correction; {moves}, within the tolerance {tolerance_cm:g} cm / "
                        f"{tolerance_deg:g} deg{loose}"}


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
