"""Mutation testing of the geometric core with mutmut: which small code changes does no fast test notice?

    .venv/bin/python benchmarks/mutation_test.py [--quick] [--max-minutes 20] [--children 2]

Mutates ``robustcalib/geometry/``, ``robustcalib/losses/``, ``robustcalib/evaluation/metrics.py`` and
``robustcalib/evaluation/aggregate.py`` (``--quick``: ``geometry/transforms.py`` and ``evaluation/metrics.py``
only) and runs, per mutant, only the fast tests that cover the mutated function (mutmut's own test selection
out of ``FAST_TESTS``; slow tests deselected). Not part of CI's default run: ``pip install '.[mutation]'``.

The work happens in a copy (``~/.cache/robustcalib/mutation/``; mutmut writes its ``mutants/`` folder next to
the code it mutates), stopped after ``--max-minutes``: mutants not reached by then are counted as "not
checked". Writes ``benchmarks/results/mutation.txt`` (every surviving mutant with its diff) and
``benchmarks/results/mutation.md`` (counts per file), which ``benchmarks/make_results.py`` publishes in
docs/RESULTS.md. A surviving mutant is a change of behaviour that no test catches: either a missing test, or
code whose exact form does not matter (e.g. a tolerance, an error message).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results"
TARGETS = ["robustcalib/geometry/*", "robustcalib/losses/*", "robustcalib/evaluation/metrics.py",
           "robustcalib/evaluation/aggregate.py"]
QUICK_TARGETS = ["robustcalib/geometry/transforms.py", "robustcalib/evaluation/metrics.py"]
#: the fast tests of those modules (seconds each); mutmut picks, per mutant, those that call the function
FAST_TESTS = ["tests/test_geometry.py", "tests/test_projection.py", "tests/test_perturbation.py",
              "tests/test_losses.py", "tests/test_metrics.py", "tests/test_aggregate.py", "tests/test_shapes.py",
              "tests/test_constants.py"]
TEST_HELPERS = ["tests/conftest.py", "tests/toy_frames.py"]
STATUSES = ("killed", "survived", "timeout", "no tests", "not checked", "suspicious", "skipped", "segfault")


def mutmut_config(targets, tests) -> str:
    q = lambda xs: "[" + ", ".join(f'"{x}"' for x in xs) + "]"  # noqa: E731
    return (
        "[tool.pytest.ini_options]\n"
        'addopts = "-q -p no:cacheprovider --doctest-modules -m \\"not slow\\""\n'
        'markers = ["slow: longer tests"]\n\n'
        "[tool.mutmut]\n"
        'source_paths = ["robustcalib"]\n'
        f"only_mutate = {q(targets)}\n"
        f"pytest_add_cli_args_test_selection = {q(tests)}\n"
        'process_isolation = "forkserver"\n'  # torch is not fork-safe after it started its thread pools
        "use_git_change_detection = false\n"
        "timeout_multiplier = 10.0\n")


def prepare(work: Path, targets, tests) -> None:
    if work.exists():
        shutil.rmtree(work)
    (work / "tests").mkdir(parents=True)
    shutil.copytree(REPO / "robustcalib", work / "robustcalib",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pt"))  # the weights are not needed
    for t in tests + TEST_HELPERS:
        if (REPO / t).is_file():
            shutil.copy2(REPO / t, work / t)
    modules = sorted({str(p.relative_to(REPO)) for t in targets for p in REPO.glob(t) if p.suffix == ".py"})
    selection = [t for t in tests if (REPO / t).is_file()] + modules  # the modules' doctests are tests too
    (work / "pyproject.toml").write_text(mutmut_config(targets, selection))


def run_mutmut(work: Path, max_minutes: float, children: int, names=()) -> tuple[float, bool]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "PYTHONPATH": ""}  # mutmut puts its mutants/ copy first on the path; never the repository's tree
    mutmut = shutil.which("mutmut", path=str(Path(sys.executable).parent)) or "mutmut"
    t0 = time.monotonic()
    log = open(work / "mutmut.log", "w")
    proc = subprocess.Popen([mutmut, "run", "--max-children", str(children), *names], cwd=work, env=env, stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)
    try:
        proc.wait(timeout=max_minutes * 60)
        finished = proc.returncode == 0
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        finished = False
    log.close()
    return time.monotonic() - t0, finished


def collect(work: Path) -> dict:
    """``mutmut results --all true`` -> {mutant name: status}."""
    out = subprocess.run([shutil.which("mutmut", path=str(Path(sys.executable).parent)) or "mutmut", "results",
                          "--all", "true"], cwd=work, capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": ""})
    status = {}
    for line in out.stdout.splitlines():
        m = re.match(r"\s+(\S+): (.+)$", line)
        if m:
            status[m.group(1)] = m.group(2).strip()
    return status


def module_of(name: str) -> str:
    """``robustcalib.geometry.transforms.x_invert__mutmut_3`` -> ``robustcalib/geometry/transforms.py``."""
    return name.split(".x")[0].split(".x\u01c1")[0].replace(".", "/") + ".py"


_DIFFS = """
import json, sys
from mutmut.mutation.diff_apply import find_mutant, get_diff_for_mutant
out = {}
for name in json.load(sys.stdin):
    try:
        out[name] = get_diff_for_mutant(name, path=find_mutant(name).path)
    except Exception as exc:  # a mutant whose diff cannot be rebuilt is still listed
        out[name] = f"(no diff: {type(exc).__name__}: {exc})"
print(json.dumps(out))
"""


def diffs(work: Path, names: list) -> dict:
    """The source diff of each mutant, in one process (``mutmut show`` per mutant costs a start-up each)."""
    import json

    out = subprocess.run([sys.executable, "-c", _DIFFS], cwd=work, input=json.dumps(names), capture_output=True,
                         text=True, env={**os.environ, "PYTHONPATH": ""})
    try:
        return json.loads(out.stdout.strip().splitlines()[-1])
    except (json.JSONDecodeError, IndexError):
        return {}


def write_results(status: dict, origin: dict, targets, seconds: float, finished: bool, label: str) -> None:
    per_file: dict[str, Counter] = {}
    for name, st in status.items():
        per_file.setdefault(module_of(name), Counter())[st] += 1
    total = Counter()
    for c in per_file.values():
        total.update(c)
    run = (f"{seconds / 60:.1f} min, {'finished' if finished else 'stopped at the time limit'}" if seconds else
           "time-boxed runs and rechecks")
    head = f"mutmut over {', '.join(targets)}; fast tests {', '.join(FAST_TESTS)}; {run} ({label})"
    cols = [s for s in STATUSES if total.get(s)]
    md = [f"<!-- benchmarks/mutation_test.py: {head} -->", "",
          "| file | mutants | " + " | ".join(cols) + " | killed share of checked |",
          "|---|---|" + "---|" * len(cols) + "---|"]
    for path in sorted(per_file) + ["total"]:
        c = total if path == "total" else per_file[path]
        checked = sum(v for k, v in c.items() if k not in ("not checked", "skipped"))
        share = f"{(c['killed'] + c['timeout']) / checked:.0%}" if checked else "-"
        label_ = f"**{path}**" if path == "total" else f"`{path}`"
        md.append(f"| {label_} | {sum(c.values())} | " + " | ".join(str(c.get(s, 0)) for s in cols) + f" | {share} |")
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "mutation.md").write_text("\n".join(md) + "\n")
    survivors = sorted(n for n, s in status.items() if s in ("survived", "no tests"))
    txt = [f"# {head}", f"# {sum(total.values())} mutants: " + ", ".join(f"{k} {v}" for k, v in total.most_common()),
           f"# surviving (or untested) mutants: {len(survivors)}", ""]
    diff = {}
    for w in set(origin[n] for n in survivors):  # each mutant's diff from the work folder that checked it
        diff.update(diffs(w, [n for n in survivors if origin[n] == w]))
    for name in survivors:
        txt += [f"## {name}: {status[name]}", diff.get(name, "(no diff)").strip(), ""]
    (RESULTS / "mutation.txt").write_text("\n".join(txt) + "\n")
    print("\n".join(md))
    print(f"wrote {RESULTS / 'mutation.md'} and {RESULTS / 'mutation.txt'} ({len(survivors)} survivors)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="geometry/transforms.py and evaluation/metrics.py only")
    ap.add_argument("--targets", nargs="+", help="mutate only these (globs relative to the repository; default: all)")
    ap.add_argument("--max-minutes", type=float, default=20.0, help="stop mutmut after this long (default 20)")
    ap.add_argument("--children", type=int, default=2, help="parallel mutant runs (default 2)")
    ap.add_argument("--work", nargs="+", default=[str(Path.home() / ".cache" / "robustcalib" / "mutation")],
                    help="working copy (default ~/.cache/robustcalib/mutation); with --collect-only several, merged "
                         "(a mutant checked in any of them counts as checked)")
    ap.add_argument("--collect-only", action="store_true", help="rewrite the results from an earlier run's work folder")
    ap.add_argument("--recheck", action="store_true",
                    help="in an earlier run's work folder, copy the current tests in and rerun only its surviving "
                         "mutants (same mutants as that run, new tests: what the new tests killed)")
    args = ap.parse_args()
    try:
        import mutmut  # noqa: F401
    except ImportError:
        print("mutation_test.py: mutmut is not installed (pip install '.[mutation]')", file=sys.stderr)
        return 2
    targets = args.targets or (QUICK_TARGETS if args.quick else TARGETS)
    work = Path(args.work[0])
    seconds, finished = 0.0, False
    if args.recheck:
        before = collect(work)
        names = sorted(n for n, v in before.items() if v in ("survived", "no tests"))
        for t in FAST_TESTS + TEST_HELPERS:  # mutmut runs the tests from its mutants/ copy
            for dst in (work / t, work / "mutants" / t):
                if (REPO / t).is_file():
                    shutil.copy2(REPO / t, dst)
        seconds, finished = run_mutmut(work, args.max_minutes, args.children, names)
    elif not args.collect_only:
        prepare(work, targets, FAST_TESTS)
        seconds, finished = run_mutmut(work, args.max_minutes, args.children)
    status, origin = {}, {}
    for w in map(Path, args.work if args.collect_only else [work]):
        for name, st in collect(w).items():
            if status.get(name) in (None, "not checked", "None"):
                status[name], origin[name] = st, w
    if not status:
        print(f"mutation_test.py: {work / 'mutmut.log'}: mutmut produced no results (see that log)", file=sys.stderr)
        return 2
    # mutants that were generated but not reached before the time limit have no exit code yet
    status = {k: ("not checked" if v in ("not checked", "None") else v) for k, v in status.items()}
    label = ("quick" if args.quick else "full") + (
        f", merged from {len(args.work)} earlier work folder(s)" if args.collect_only else "") + (
        ", its survivors rechecked with the current tests" if args.recheck else "")
    write_results(status, origin, targets, seconds, finished, label)
    return 0


if __name__ == "__main__":
    sys.exit(main())
