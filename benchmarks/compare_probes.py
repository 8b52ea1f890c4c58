"""Compare stored probes (benchmarks/image_reliance.py outputs) on one score, to choose which checkpoint to publish.

    .venv/bin/python benchmarks/compare_probes.py crossmodal_match crossmodal_real default \\
        [--exclude kitti_raw] [--out benchmarks/results/probe_comparison.md]

Per set, the corrected error with the true image relative to the start, ``score = (t / t_start + r / r_start) / 2``
(below 1: the model helped; both terms weigh the same since the decalibration range fixes both starts). The mean
over the real sets that none of the checkpoints was trained on (``--exclude`` the others, e.g. ``kitti_raw`` for a
model fine-tuned on it) is the number the publication rule in docs/results/training-history.md compares; the simulated held-out
set is shown beside it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
SIM = ("sim_random", "sim_kitti")


def scores(name: str) -> dict:
    """set -> (t start, r start, t corrected, r corrected, score) of ``image_reliance_<name>.json``."""
    path = RESULTS / f"image_reliance_{name}.json"
    if not path.is_file():
        raise SystemExit(f"{path}: no stored probe (run benchmarks/image_reliance.py --name {name})")
    out = {}
    for s, res in json.loads(path.read_text())["results"].items():
        st, co = res["start"], res["corrected"]["true"]
        out[s] = (st["t"], st["r"], co["t"], co["r"], (co["t"] / st["t"] + co["r"] / st["r"]) / 2)
    return out


def table(names: list, exclude=("kitti_raw",), command: str = "", mean_label: str = "held-out real sets") -> list:
    """The comparison as markdown lines (also in docs/RESULTS.md section 7, by make_results.py)."""
    found = {n: scores(n) for n in names}
    sets = [s for s in found[names[0]] if all(s in t for t in found.values())]
    real = [s for s in sets if s not in SIM and s not in exclude]
    lines = [f"Probe comparison (`{command or 'python benchmarks/compare_probes.py ' + ' '.join(names)}`): corrected "
             "error with the true image, t (cm) / r (deg), and score = (t / t_start + r / r_start) / 2 (< 1: better "
             f"than the start). Mean over the {mean_label}: {', '.join(real)} (left out: "
             f"{', '.join(exclude) or 'none'}).", "",
             "| set | start | " + " | ".join(names) + " |", "|---" * (len(names) + 2) + "|"]
    for s in sets:
        st = found[names[0]][s]
        lines.append(f"| {s}{' (excluded)' if s in exclude else ''} | {st[0]:.2f} / {st[1]:.3f} | "
                     + " | ".join(f"{t[s][2]:.2f} / {t[s][3]:.3f} ({t[s][4]:.2f})" for t in found.values()) + " |")
    mean = {n: sum(t[s][4] for s in real) / len(real) for n, t in found.items()}
    return lines + [f"| **mean score, {mean_label}** | | " + " | ".join(f"**{mean[n]:.3f}**" for n in names) + " |"]


def summary(name: str, exclude=("kitti_raw",)) -> str:
    """One line: on how many held-out real sets probe ``name`` beats the start in t, in r and in both."""
    sc = scores(name)
    real = [s for s in sc if s not in SIM and s not in exclude]
    t_ok = [s for s in real if sc[s][2] < sc[s][0]]
    r_ok = [s for s in real if sc[s][3] < sc[s][1]]
    both = [s for s in t_ok if s in r_ok]
    sim = sc.get("sim_random")
    return (f"held-out real sets better than the start in translation on {len(t_ok)} of {len(real)}, in rotation on "
            f"{len(r_ok)}, in both on {len(both)} ({', '.join(both) or 'none'}); mean score "
            f"{sum(sc[s][4] for s in real) / len(real):.3f}"
            + (f"; sim_random {sim[0]:.2f} cm / {sim[1]:.3f} deg -> {sim[2]:.2f} cm / {sim[3]:.3f} deg" if sim else ""))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("names", nargs="+", help="probe names (image_reliance_<name>.json in benchmarks/results)")
    ap.add_argument("--exclude", nargs="*", default=["kitti_raw"], help="real sets left out of the mean")
    ap.add_argument("--out", type=Path, help="also write the table here")
    args = ap.parse_args(argv)
    text = "\n".join(table(args.names, args.exclude, "python benchmarks/compare_probes.py " + " ".join(
        sys.argv[1:] if argv is None else argv))) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
