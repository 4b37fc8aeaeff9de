"""The figures in RESULTS.md are what the saved runs give: every ObjectNav comparison saved under
docs/results/hard (``compare.py --json``) is recomputed from its runs' per-episode files, and the
SR cells that RESULTS.md quotes are those comparisons' numbers, formatted as compare.py prints
them; Table I's AP cells are the saved fine-tunes' metrics.json, and Table V's probe cells the
saved probes'."""

from __future__ import annotations

import glob
import json
import os

import numpy as np
import pytest

import compare  # experiments/compare.py (tests/conftest.py puts experiments/ on the path)
from conftest import REPO

HARD = os.path.join(REPO, "docs", "results", "hard")
# Runs that later comparisons pair with: the saved fbe_paper and fbe runs of hard val, and ecl's.
SHARED = (os.path.join(HARD, "h100_128x128_2000"), os.path.join(HARD, "h100_ecl_2000"))
# Runs that the device calls named otherwise in their comparison than their folder here.
RENAMED = {"fbe_paper_detector1": "h200_learned_2000/runs/fbe_paper_learned",
           "fbe_paper_detector2": "h200_learned2_2000/runs/fbe_paper_learned",
           "hard_fbe_paper_learned": "h200_learned2_2000/runs/fbe_paper_learned"}
# The cells RESULTS.md quotes, by comparison: a run's "SR (lo-hi) | SPL (lo-hi)" ("RUN/SR": its SR
# cell alone), or "RUN vs AGAINST"'s paired SR difference "+d (+lo to +hi)".
QUOTED = {
    "h100_128x128_2000/compare.json": ["fbe_paper_persistent", "fbe_paper_oracle", "random_sample_paper_persistent",
                                       "random_sample_paper_oracle", "fbe_persistent", "fbe_oracle",
                                       "random_sample_oracle", "fbe_persistent vs fbe_paper_persistent"],
    "h100_easy_persistent/compare.json": ["fbe_paper_persistent", "random_sample_paper_persistent",
                                          "fbe_persistent", "random_sample_persistent"],
    "h100_ecl_2000/compare_eval.json": ["ecl", "ecl vs fbe_paper_persistent"],
    "h100_ecl_2000/compare_vs_fbe.json": ["ecl vs fbe_persistent"],
    "h100_ecl_2000/compare_ablate_vs_ecl.json": ["ecl_no_recog3d/SR", "ecl_no_proposal2d/SR", "ecl_no_guid_f/SR",
                                                 "ecl_no_guid_g/SR", "ecl_no_proposal2d vs ecl", "ecl_no_guid_f vs ecl",
                                                 "ecl_no_guid_g vs ecl"],
    "h200_explorer_1000/compare.json": ["explorer_persistent", "explorer_persistent vs fbe_paper_persistent"],
    "h200_learned_2000/compare_learned.json": ["fbe_paper_learned", "ecl_learned", "ecl_learned_no_recog3d",
                                               "ecl_learned vs fbe_paper_learned"],
    "h200_learned_2000/compare_recog3d.json": ["ecl_learned_no_recog3d vs ecl_learned"],
    "h200_learned2_2000/compare_detectors.json": ["fbe_paper_detector2"],
    "h200_paper_rules_2000/compare_runs.json": ["ecl_paper_rules", "ecl_paper_rules_no_recog3d",
                                                "ecl_paper_rules vs fbe_paper_persistent"],
    "h200_paper_rules_2000/compare_recog3d.json": ["ecl_paper_rules_no_recog3d vs ecl_paper_rules"],
}
SAVED = sorted(os.path.relpath(p, HARD) for p in glob.glob(os.path.join(HARD, "**", "compare*.json"), recursive=True))


def results_md() -> str:
    """RESULTS.md without its bold marks."""
    with open(os.path.join(REPO, "RESULTS.md")) as f:
        return f.read().replace("**", "")


def results_row(label: str) -> list[str]:
    """The cells of RESULTS.md's one table row whose first cell is ``label``."""
    (line,) = [line for line in results_md().splitlines() if line.startswith(f"| {label} |")]
    return [cell.strip() for cell in line.split("|")[1:-1]]


def run_dir(comparison: str, name: str) -> str:
    """The folder of run ``name`` of a saved comparison: beside it, else one of :data:`SHARED`."""
    if name in RENAMED:
        return os.path.join(HARD, RENAMED[name])
    here = os.path.join(HARD, os.path.dirname(comparison))
    for folder in (here, os.path.join(here, "runs"), *SHARED):
        if os.path.isfile(os.path.join(folder, name, "results.json")):
            return os.path.join(folder, name)
    raise AssertionError(f"{comparison}: no saved run {name!r}")


def saved_runs(comparison: str) -> tuple[dict, list[dict]]:
    """The saved comparison and its runs, cut to the episodes it paired (``--common``)."""
    with open(os.path.join(HARD, comparison)) as f:
        saved = json.load(f)
    runs = [compare.load_run(run_dir(comparison, r["run"])) for r in saved["runs"]]
    if any(r["episodes"]["episode"].size != saved["episodes"] for r in runs):
        runs = compare.restrict_to_common(runs)
    for run, row in zip(runs, saved["runs"]):
        run["name"] = row["run"]
    return saved, runs


def test_the_saved_comparisons_are_the_ones_listed():
    assert set(QUOTED) <= set(SAVED), sorted(set(QUOTED) - set(SAVED))
    assert len(SAVED) >= 15, SAVED


@pytest.mark.parametrize("comparison", SAVED)
def test_each_saved_comparison_holds_its_runs_figures(comparison):
    """SR, SPL and the episodes won and lost, from each run's episodes.npz (the intervals are
    bootstrap draws: recomputed whole for the headline comparison below)."""
    saved, runs = saved_runs(comparison)
    compare.check_same_episodes(runs)
    base = runs[0]["episodes"]
    for run, row in zip(runs, saved["runs"]):
        e = run["episodes"]
        assert e["episode"].size == saved["episodes"], (comparison, row["run"])
        for metric, key in (("SR", "success"), ("SPL", "spl")):
            np.testing.assert_allclose(100 * float(np.mean(e[key])), row[metric][0], rtol=0, atol=1e-6,
                                       err_msg=f"{comparison}: {row['run']} {metric}")
            assert row[metric][1] <= row[metric][0] <= row[metric][2], (comparison, row)
    for run, row in zip(runs[1:], saved["differences"]):
        e = run["episodes"]
        assert row["run"] == run["name"] and row["against"] == runs[0]["name"], (comparison, row)
        assert row["won"] == int(np.sum((e["success"] > 0.5) & (base["success"] < 0.5))), (comparison, row)
        assert row["lost"] == int(np.sum((e["success"] < 0.5) & (base["success"] > 0.5))), (comparison, row)
        np.testing.assert_allclose(100 * float(np.mean(e["success"] - base["success"])), row["SR"][0], rtol=0,
                                   atol=1e-6, err_msg=f"{comparison}: {row['run']} SR points")


def test_the_headline_comparison_recomputes_bit_for_bit():
    """Table VI's row: ecl against fbe_paper and fbe on 2,000 hard val episodes, intervals too."""
    saved, runs = saved_runs("h100_ecl_2000/compare_eval.json")
    assert compare.compare(runs) == saved


def test_results_md_quotes_the_saved_comparisons():
    text = results_md()
    missing = []
    for comparison, cells in QUOTED.items():
        with open(os.path.join(HARD, comparison)) as f:
            saved = json.load(f)
        runs = {r["run"]: r for r in saved["runs"]}
        differences = {f"{d['run']} vs {d['against']}": d["SR"] for d in saved["differences"]}
        for cell in cells:
            if " vs " in cell:
                d, lo, hi = differences[cell]
                quoted = f"{d:+.1f} ({lo:+.1f} to {hi:+.1f})"
            else:
                name, _, only = cell.partition("/")
                metrics = [only] if only else ["SR", "SPL"]
                quoted = " | ".join(f"{v:.1f} ({lo:.1f}-{hi:.1f})" for v, lo, hi in (runs[name][m] for m in metrics))
            if quoted not in text:
                missing.append(f"{comparison} {cell}: {quoted}")
    assert not missing, "RESULTS.md does not quote:\n  " + "\n  ".join(missing)


TABLE_I = os.path.join(REPO, "docs", "results", "recognition", "h100_s0")
# Table I's rows in RESULTS.md by recognition.sh's row names.
TABLE_I_ROWS = {"scratch": "from scratch", "simclr": "SimCLR, offline, on the same frames",
                "ecl": "ECL (E2-CL + BA + GC)", "walk": "random walk + BA + GC"}


def test_table_i_is_the_saved_fine_tunes():
    """table.md is what recognition_table.py makes of the saved metrics.json files, and RESULTS.md's
    Table I rows quote their box / mask AP on each frame set."""
    import recognition_table

    found = recognition_table.collect([TABLE_I])
    assert sorted(found) == sorted(TABLE_I_ROWS) and all(list(seeds) == [0] for seeds in found.values()), found
    text, _ = recognition_table.table(found)
    assert open(os.path.join(TABLE_I, "table.md")).read().startswith(text + "\n")
    for row, label in TABLE_I_ROWS.items():
        final = found[row][0]["final"]
        cells = [f"{100 * final[s]['bbox']['AP']:.1f} / {100 * final[s]['segm']['AP']:.1f}"
                 for s in ("train_test", "val", "ood")]
        assert results_row(label)[1:4] == cells, (label, cells)


PROBES = os.path.join(REPO, "docs", "results")
# Table V's rows in RESULTS.md: the encoders behind their small-preset probe cell (seeds in
# order) and their paper-budget cell (walk_frames of pretrain_paper_probe/probe.json).
TABLE_V_PROBES = {"full E2-CL + ECL": (["e2cl_default_s0", "e2cl_default_s1"], "e2cl"),
                  "no BA": (["no_ce"], None), "no GC": (["no_ecl"], None), "no R_V": (["no_rv"], None),
                  "no R_A": (["no_ra"], None), "random wandering (BA + GC)": (["walk_s0", "walk_s1"], "walk"),
                  "(a randomly initialised F_theta)": (["random init"], "random init")}


def test_table_v_probe_cells_are_the_saved_probes():
    def maps(path, part=None):
        with open(os.path.join(PROBES, path)) as f:
            saved = json.load(f)
        return {r["encoder"]: r["map"] for r in (saved[part] if part else saved)["results"]}

    small = maps("probe_small/probe_table_v.json")
    paper = maps("pretrain_paper_probe/probe.json", "walk_frames")
    for label, (small_names, paper_name) in TABLE_V_PROBES.items():
        cells = results_row(label)
        assert cells[6].startswith(", ".join(f"{small[n]:.3f}" for n in small_names)), (cells, small_names)
        assert cells[7] == (f"{paper[paper_name]:.3f}" if paper_name else "not measured"), (cells, paper_name)
