"""benchmarks/make_results.py fails loudly (one line, non-zero exit) instead of republishing old outputs."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture()
def make_results(monkeypatch, tmp_path):
    spec = importlib.util.spec_from_file_location("make_results", REPO / "benchmarks" / "make_results.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_missing_stored_output_is_a_one_line_error(make_results, tmp_path, monkeypatch):
    monkeypatch.setattr(make_results, "RESULTS", tmp_path)
    with pytest.raises(SystemExit) as exc:
        make_results.check_stored_outputs()
    msg = str(exc.value)
    assert "sim_single.json: stored output missing; rerun benchmarks/make_results.py --only sim" in msg and "\n" not in msg
    # every stored output but one present: that one is named
    for _, name in make_results.stored_outputs():
        (tmp_path / name).write_text("x")
    (tmp_path / "speed_projection.txt").unlink()
    with pytest.raises(SystemExit, match="speed_projection.txt: stored output missing; .*--only speed"):
        make_results.check_stored_outputs()
    (tmp_path / "speed_projection.txt").write_text("x")
    monkeypatch.setattr(make_results, "MUTATION", tmp_path / "nowhere")
    with pytest.raises(SystemExit, match="mutation.md: stored output missing; run benchmarks/mutation_test.py"):
        make_results.check_stored_outputs()


def test_missing_checkpoint_stops_the_measurement(make_results, tmp_path, monkeypatch):
    monkeypatch.setattr(make_results, "WEIGHTS", tmp_path)
    monkeypatch.setattr(make_results, "run", lambda *a, **k: pytest.fail("must not measure without the checkpoint"))
    # the default model (crossmodal.pt since session 11) first, then the former default for the sections that
    # compare with it
    with pytest.raises(SystemExit, match=r"crossmodal\.pt: missing; run benchmarks/train_crossmodal.py --ship VARIANT "
                                         r"--to crossmodal\.pt first"):
        make_results.measure("sim")
    (tmp_path / "crossmodal.pt").write_bytes(b"")
    for section in ("real", "methods"):
        with pytest.raises(SystemExit, match=r"default\.pt: missing; run benchmarks/train_default.py --ship first"):
            make_results.measure(section)
    monkeypatch.setattr(make_results, "RUNS", tmp_path / "runs")
    with pytest.raises(SystemExit, match="full/last.pt: missing; run benchmarks/train_default.py first"):
        make_results.measure("ablation")


def test_results_page_is_short_and_links_every_appendix(make_results, monkeypatch):
    """docs/RESULTS.md is the headline table and one line per section; each section's full text is its appendix."""
    lines = ["# Measured results", "", "intro", "## 1. First (a note)", "", "| table |", "One. Two.", "### sub", "x",
             "## Second", "", "```", "code.", "```", "Only sentence here"]
    pre, sections = make_results.split_sections(lines)
    assert pre == ["# Measured results", "", "intro"] and [t for t, _ in sections] == ["1. First (a note)", "Second"]
    assert "### sub" in sections[0][1] and make_results.slug(sections[0][0]) == "first"
    assert make_results.first_sentence(sections[0][1]) == "One." and make_results.first_sentence(sections[1][1]) == \
        "Only sentence here"
    monkeypatch.syspath_prepend(str(REPO / "benchmarks"))      # as when the script runs
    main, _, appendices = make_results.assemble(None)         # from the stored outputs in benchmarks/results/
    assert len(main.splitlines()) <= 300 and main.count("| learned+joint (drive) |") >= 1
    for name in appendices:
        assert f"(results/{name})" in main
