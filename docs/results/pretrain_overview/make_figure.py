"""Draws overview.png, every E2-CL variant's coverage against the random walk's, from the run
files under docs/results/ (RESULTS.md, "Pretraining", "In short"):

    python docs/results/pretrain_overview/make_figure.py

Left: the small preset's final policies, each scored from the same 32 starts (walk 16.03 m^2),
one dot per seed. Right: the paper-budget runs (819k frames): training's second half against
the walk run's (22.00 m^2) from each run's metrics.jsonl, and the final policy from the same
64 starts against the walk's 21.23 m^2 where it was scored.
"""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ecl_jax.pretrain.report import episode_area, load_metrics  # noqa: E402

ROOT = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.dirname(ROOT)

WALK_SMALL, BOUNCE_SMALL = 16.03, 17.62  # m^2, the small preset's 32 starts
WALK_PAPER_TRAIN, WALK_PAPER_FINAL, BOUNCE_PAPER_FINAL = 22.00, 21.23, 26.37  # m^2
PAPER_REWARD, COVERAGE = "tab:blue", "tab:green"

# (label, run directories under docs/results/, colour): the paper's reward first, then the
# runs paid for new floor (ecl.coverage_reward, not in the paper).
SMALL = (
    ("defaults", [f"pretrain_room_floors/defaults_flat_s{s}" for s in range(4)], PAPER_REWARD),
    ("Eq. 1's denominator as printed", [f"pretrain_rv_literal/lit_s{s}" for s in range(4)], PAPER_REWARD),
    ("a floor colour per room", [f"pretrain_room_floors/defaults_rf_s{s}" for s in range(4)], PAPER_REWARD),
    ("texture (0.5 m)", ["pretrain_texture/tex05", "pretrain_texture/tex05_s1"], PAPER_REWARD),
    ("texture, mild aug", ["pretrain_texture/tex05mild", "pretrain_texture/tex05mild_s1"], PAPER_REWARD),
    ("T = 128 own groups, tau_v 0.02,\nmild aug (the best variant)",
     [f"pretrain_room_floors/flat_s{s}" for s in range(8)], PAPER_REWARD),
    ("the best variant,\na floor colour per room", [f"pretrain_room_floors/rf_s{s}" for s in range(8)],
     PAPER_REWARD),
    ("the best variant,\nEq. 1's denominator as printed", [f"pretrain_rv_literal/best_s{s}" for s in range(4)],
     PAPER_REWARD),
    ("defaults, RGB-D frames", [f"pretrain_rgbd/def_s{s}" for s in range(4)], PAPER_REWARD),
    ("the best variant,\nRGB-D frames", [f"pretrain_rgbd/best_s{s}" for s in range(8)], PAPER_REWARD),
    ("the best variant, RGB-D frames and a\nfloor colour per room (small_explorer)", [f"pretrain_rgbd/rf_best_s{s}" for s in range(8)],
     PAPER_REWARD),
    ("E2-CL + coverage (c = 20),\n160 updates", ["pretrain_coverage/cov20_160", "pretrain_coverage/cov20_160_s1"],
     COVERAGE),
    ("coverage only, 40 updates", ["pretrain_coverage/covonly", "pretrain_coverage/covonly_s1"], COVERAGE),
    ("coverage only, 160 updates", ["pretrain_coverage/covonly160", "pretrain_coverage/covonly160_s1"], COVERAGE),
)
# (label, run directory or a tuple of them (one per seed), final policy's area from the same 64
# starts or None, colour). Final areas without a final_policy.log beside the run are RESULTS.md's
# tables (GPU-scored); a run whose files were lost gives its second half's area (m^2) in place
# of its directory.
PAPER = (
    ("defaults, rv_frame=current", "pretrain_paper/e2cl", None, PAPER_REWARD),
    ("defaults", "pretrain_paper_sweep/next", None, PAPER_REWARD),
    ("defaults, rerun", "pretrain_paper_probe/e2cl", "log", PAPER_REWARD),
    ("texture (0.5 m)", "pretrain_texture/paper_tex", "log", PAPER_REWARD),
    ("T = 128 own groups, mild aug", "pretrain_paper_sweep/t128mild", None, PAPER_REWARD),
    ("the same, 256 envs", "pretrain_paper_sweep/t128mild256", None, PAPER_REWARD),
    ("the same, 256 envs, 4 epochs", "pretrain_paper_sweep/e4_256", None, PAPER_REWARD),
    ("64 envs, 4 epochs (cut off)", "pretrain_paper_sweep/e4_64", None, PAPER_REWARD),
    ("T = 128 own groups, tau_v 0.02", "pretrain_paper_sweep/t128tau02", 20.96, PAPER_REWARD),
    ("whole episodes, tau_v 0.02", "pretrain_paper_sweep/wep02", 21.41, PAPER_REWARD),
    ("whole episodes, tau_v 0.02, 16 envs", "pretrain_paper_sweep/wep16", "log", PAPER_REWARD),
    ("the same, seed 1", "pretrain_paper_sweep/wep16_s1", "log", PAPER_REWARD),
    ("defaults, RGB-D frames (files lost)", 19.86, 19.88, PAPER_REWARD),
    ("T = 128 own groups, tau_v 0.02,\nRGB-D frames (files lost)", 22.38, 22.67, PAPER_REWARD),
    ("the same, seeds 1-2", ("pretrain_rgbd/paper/rgbd_s1", "pretrain_rgbd/paper/rgbd_s2"), "log", PAPER_REWARD),
    ("T = 128 own groups, tau_v 0.02,\na floor colour per room, seeds 0-1",
     ("pretrain_rgbd/paper/rgbrf_s0", "pretrain_rgbd/paper/rgbrf_s1"), "log", PAPER_REWARD),
    ("the same, RGB-D frames and a floor colour\nper room (paper_explorer), seeds 0-3",
     tuple(f"pretrain_rgbd/paper/rf_s{s}" for s in range(4)), "log", PAPER_REWARD),
    ("E2-CL + coverage (c = 10), seed 0", "pretrain_coverage_paper/cov10", "log", COVERAGE),
    ("E2-CL + coverage (c = 10), seed 1", "pretrain_coverage_paper/cov10_s1", "log", COVERAGE),
    ("E2-CL + coverage (c = 10), seed 2", "pretrain_coverage_paper/cov10_s2", "log", COVERAGE),
    ("coverage only", "pretrain_coverage_paper/covonly", "log", COVERAGE),
)


def final_area(run: str) -> float:
    """The learned policy's area per episode (m^2) in ``run``/final_policy.log."""
    with open(os.path.join(RESULTS, run, "final_policy.log"), encoding="utf-8") as f:
        (row,) = [line for line in f if line.startswith("| learned |")]
    return float(row.split("|")[2])


def second_half_area(run: str) -> float:
    """Area per episode (m^2) over the episodes that ended in the run's second half."""
    rows = load_metrics(os.path.join(RESULTS, run))
    area, _ = episode_area(rows, first=rows[-1]["update"] // 2)
    return area


def main() -> None:
    fig, (left, right) = plt.subplots(1, 2, figsize=(13, 8.5))
    for i, (label, runs, colour) in enumerate(SMALL):
        ratios = np.array([final_area(r) for r in runs]) / WALK_SMALL
        left.scatter(ratios, np.full(len(ratios), i), color=colour, alpha=0.6, s=18)
        left.errorbar(ratios.mean(), i - 0.25, xerr=ratios.std(ddof=1) / np.sqrt(len(ratios)), fmt="D",
                      color=colour, capsize=3, ms=5)
    left.set_yticks(range(len(SMALL)), [label for label, _, _ in SMALL], fontsize=8)
    left.axvline(1.0, color="gray", ls="--", label="random walk")
    left.axvline(BOUNCE_SMALL / WALK_SMALL, color="k", ls=":", label="wall-bouncer")
    left.set_xlabel("final policy's area per episode / the walk's (same 32 starts)")
    left.set_title("small preset (CPU): dots seeds, diamonds mean ± s.e.", fontsize=10)
    fig.suptitle("E2-CL's coverage against the random walk; green: paid for new floor (not the paper's reward)",
                 fontsize=11)
    left.invert_yaxis()
    left.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=2)

    for i, (label, runs, final, colour) in enumerate(PAPER):
        for run in runs if isinstance(runs, tuple) else (runs,):   # a tuple: one run per seed
            train = run if isinstance(run, float) else second_half_area(run)
            right.scatter(train / WALK_PAPER_TRAIN, i, color=colour, marker="o",
                          label="training, second half" if i == 0 else None)
            if final is not None:
                area = final_area(run) if final == "log" else final
                right.scatter(area / WALK_PAPER_FINAL, i, facecolors="none", edgecolors=colour, marker="s", s=50,
                              label="final policy, same 64 starts" if final == "log" and label == "defaults, rerun"
                              else None)
    right.set_yticks(range(len(PAPER)), [label for label, _, _, _ in PAPER], fontsize=8)
    right.axvline(1.0, color="gray", ls="--", label="random walk")
    right.axvline(BOUNCE_PAPER_FINAL / WALK_PAPER_FINAL, color="k", ls=":", label="wall-bouncer (final)")
    right.set_xlabel("area per episode / the walk's")
    right.set_title("paper budget (819k frames, GPU)", fontsize=10)
    right.invert_yaxis()
    right.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=2)
    fig.tight_layout()
    fig.savefig(os.path.join(ROOT, "overview.png"), dpi=110)


if __name__ == "__main__":
    main()
