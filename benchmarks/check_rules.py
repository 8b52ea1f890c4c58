"""Which rule should ``robustcalib check`` use? The candidate rules of ``benchmarks/results/check_drives_plan.md``
scored on the stored runs of ``benchmarks/check_drives.py`` (no new runs: each run's joint verdict is stored).

The choice reads the tuning runs only (``--tuning``, default ``check_drives_tune5`` and ``check_drives_tune7``,
the simulated seeds 500-519 with 12 and 7 frames): the rule with the most right answers among those that answer no
bad run ``yes`` and no good run ``off``; a tie keeps the simpler (listed first). The report sets (``--report``)
are scored after the choice and never change it. Writes ``<out>/check_drives_rules.md``.

* ``R0`` today's constants (GAIN_YES 13e-4, GAIN_OFF 26e-4: chosen on ``check_drives_tune5`` alone);
* ``R1`` R0, and a gain between the thresholds with ``t > T_MIN`` and a best fit beyond the tolerance is off (the
  tolerance as the yes answer reads it: 0.4 deg, 6 cm or twice the translation 1-sigma);
* ``R2`` R0, and a gain above GAIN_YES with ``t > T_MIN``, a move beyond the floor and a held-back / in-sample
  gain ratio (median fold gain over the full fit's ``cost.initial - cost.candidate``) of at least ``R_MIN`` is
  off; ``R_MIN`` above every right tuning rig's ratio (those with a gain above GAIN_YES; if none, all of them);
* ``R3`` R0's procedure (``check_drives.choose_gains``) on the union of the tuning sets.

    python benchmarks/check_rules.py
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from check_drives import RIGHT, choose_gains, kitti_group  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
R0_GAINS = {"gain_yes": 13e-4, "gain_off": 26e-4}  # today's rule (check_drives_tune5, margin 2)


def ratio(entry: dict) -> float:
    """Held-back gain (median fold) over the full fit's in-sample gain per view; nan without the costs."""
    fm, cost = (entry.get("heldout") or {}).get("fold_means") or [], entry.get("cost") or {}
    g_in = float(cost.get("initial", np.nan)) - float(cost.get("candidate", np.nan))
    return float(np.median(fm)) / g_in if fm and g_in > 0 else float("nan")


def rules(tuning: list) -> dict:
    """``{name: (description, answer(entry))}`` with each rule's constants chosen on the ``tuning`` rows."""
    from robustcalib.evaluation import check
    from robustcalib.methods.joint import MIN_FRAMES

    def base(e, gains=R0_GAINS):
        return check.judge(e, **gains)

    def beyond(j):
        sigma_t = float(np.linalg.norm(j["sigma"][:3]))
        return (j["move"]["translation_cm"] > max(check.TOLERANCE_CM, 2 * sigma_t)
                or j["move"]["rotation_deg"] > check.TOLERANCE_DEG)

    def r1(e):
        j = base(e)
        in_band = R0_GAINS["gain_yes"] < j["gain"] <= R0_GAINS["gain_off"]
        if j["answer"] == "cannot_tell" and j["views"] >= MIN_FRAMES and in_band and j["t"] > check.T_MIN and beyond(j):
            return "off"
        return j["answer"]

    good = [(base(r["entry"]), ratio(r["entry"])) for r in tuning if r["kind"] == "good"]
    above = [q for j, q in good if j["gain"] > R0_GAINS["gain_yes"] and np.isfinite(q)]
    r_min = float(np.ceil(max(above or [q for _, q in good if np.isfinite(q)]) * 100 + 1e-9) / 100)

    def r2(e):
        j = base(e)
        moved = j["move"]["translation_cm"] > check.FLOOR_CM or j["move"]["rotation_deg"] > check.FLOOR_DEG
        if (j["answer"] == "cannot_tell" and np.isfinite(j["t"]) and j["gain"] > R0_GAINS["gain_yes"]
                and j["t"] > check.T_MIN and moved and ratio(e) >= r_min):
            return "off"
        return j["answer"]

    c = choose_gains(tuning)
    g3 = {"gain_yes": c["gain_yes"], "gain_off": c["gain_off"]}
    return {"R0": (f"today's rule: GAIN_YES {R0_GAINS['gain_yes']:.1e}, GAIN_OFF {R0_GAINS['gain_off']:.1e}",
                   lambda e: base(e)["answer"]),
            "R1": ("R0, and a gain between the thresholds with t > T_MIN and a best fit beyond the tolerance is off", r1),
            "R2": (f"R0, and a gain above GAIN_YES with t > T_MIN, beyond the floor and a held-back / in-sample gain "
                   f"ratio >= R_MIN {r_min:.2f} is off", r2),
            "R3": (f"R0's procedure on all tuning runs: GAIN_YES {g3['gain_yes']:.1e}, GAIN_OFF {g3['gain_off']:.1e}",
                   lambda e: base(e, g3)["answer"])}


def group(rows: list, meta: dict) -> dict:
    """Rows by data set: simulated, kitti_raw's seen runs, kitti_raw's new draws (``check_drives.kitti_group``)."""
    out = {}
    for r in rows:
        out.setdefault(kitti_group(r, meta) or "simulated", []).append(r)
    return out


def check_judge(e: dict, **gains) -> str:
    from robustcalib.evaluation import check

    return check.judge(e, **gains)["answer"]


def score(rule, rows: list) -> dict:
    a = [(r["kind"], rule(r["entry"])) for r in rows]
    return {"good": sum(k == "good" for k, _ in a), "bad": sum(k == "bad" for k, _ in a),
            "good_right": sum(k == "good" and x == RIGHT[k] for k, x in a),
            "bad_right": sum(k == "bad" and x == RIGHT[k] for k, x in a),
            "bad_yes": sum(k == "bad" and x == "yes" for k, x in a),
            "good_off": sum(k == "good" and x == "off" for k, x in a)}


def choose(cands: dict, tuning: list) -> str:
    """The rule with the most right tuning answers among the safe ones (no bad yes, no good off); ties: the first."""
    best, most = "R0", -1
    for name, (_, rule) in cands.items():
        s = score(rule, tuning)
        if s["bad_yes"] == 0 and s["good_off"] == 0 and s["good_right"] + s["bad_right"] > most:
            best, most = name, s["good_right"] + s["bad_right"]
    return best


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--tuning", default="check_drives_tune5,check_drives_tune7")
    p.add_argument("--report", default="check_drives,check_drives_held7")
    p.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    args = p.parse_args(argv)
    out = Path(args.out)
    stored = {n: json.loads((out / f"{n}.json").read_text()) for n in args.tuning.split(",") + args.report.split(",")
              if (out / f"{n}.json").is_file()}
    load = {n: d["rows"] for n, d in stored.items()}
    tuning = [r for n in args.tuning.split(",") for r in load.get(n, [])]
    cands = rules(tuning)
    chosen = choose(cands, tuning)
    lines = [f"Command: `python benchmarks/check_rules.py --tuning {args.tuning} --report {args.report}` (stored runs "
             "re-judged, no new runs). The choice reads the TUNING sets only (simulated seeds 500-519): the most right "
             "answers with no bad run answered yes and no good run answered off, ties to the simpler rule. The "
             "report sets were scored after it. kitti_raw's draws 1-10 (2 and 5: cannot tell under R0) were seen "
             "before the candidates were written down (`check_drives_plan.md`), draws 11-20 were run after R3 was "
             f"committed. **Chosen: {chosen}.**", "",
             *[f"* {n}: {d}" for n, (d, _) in cands.items()], "",
             "| set | purpose | rule | good right | bad right | bad answered yes | good answered off |",
             "|---|---|---|---|---|---|---|"]
    for n, rows in load.items():
        purpose = "tuning" if n in args.tuning.split(",") else "report"
        for label, rs in group(rows, stored[n]["meta"]).items():
            for name, (_, rule) in cands.items():
                s = score(rule, rs)
                lines.append(f"| {n}: {label} | {purpose} | {name} | {s['good_right']}/{s['good']} | "
                             f"{s['bad_right']}/{s['bad']} | {s['bad_yes']} | {s['good_off']} |")
    # how much the chosen thresholds rest on single tuning drives: R3's procedure without each tuning seed
    seeds = sorted({r["set"] for r in tuning})
    loo = {}
    for sd in seeds:
        c = choose_gains([r for r in tuning if r["set"] != sd])
        loo.setdefault((c["gain_yes"], c["gain_off"]), []).append(sd.split()[-1])
    report = {f"{n}: {g}": rs for n, rows in load.items() if n not in args.tuning.split(",")
              for g, rs in group(rows, stored[n]["meta"]).items()}
    lines += ["", "R3's thresholds with one tuning seed left out (both of its drives, 12 and 7 frames), and the report "
              "sets under them (right answers, good / bad):", "",
              "| GAIN_YES | GAIN_OFF | seeds left out | " + " | ".join(report) + " |", "|---|---|---|" + "---|" * len(report)]
    for (g_yes, g_off), left in sorted(loo.items()):
        cells = [score(lambda e: check_judge(e, gain_yes=g_yes, gain_off=g_off), rs) for rs in report.values()]
        lines.append(f"| {g_yes:.1e} | {g_off:.1e} | {', '.join(left) if len(left) < 6 else f'any of the {len(left)} others'} | "
                     + " | ".join(f"{c['good_right']}/{c['good']} / {c['bad_right']}/{c['bad']}" for c in cells) + " |")
    head = len(lines)
    lines += ["", "Held-back / in-sample gain ratio per run (R2's statistic) and the gain, 1e-4 per view:", "",
              "| set | drive | kind | gain | in-sample gain | ratio | t |", "|---|---|---|---|---|---|---|"]
    for n, rows in load.items():
        for r in rows:
            e = r["entry"]
            g_in = float((e.get("cost") or {}).get("initial", np.nan)) - float((e.get("cost") or {}).get("candidate", np.nan))
            fm = e["heldout"].get("fold_means") or [np.nan]
            lines.append(f"| {n} | {r['set']} | {r['kind']} | {np.median(fm) * 1e4:.1f} | {g_in * 1e4:.1f} | "
                         f"{ratio(e):.2f} | {e['heldout'].get('t', np.nan):.2f} |")
    (out / "check_drives_rules.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[:head]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
