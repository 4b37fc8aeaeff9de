"""Draws coverage.png: the paper-budget runs of the ``paper_explorer`` preset (RGB-D frames and
a floor colour per room, with the best variant's R_V groups) and of each change alone, against
the random walk (RESULTS.md, "Depth for F_theta?"):

    python docs/results/pretrain_rgbd/paper/make_figure.py

Left: area per episode during training, over bins of 10 updates (81,920 frames), each seed
and the seeds' mean, beside the random-walk run's (docs/results/pretrain_paper/random_walk).
Right: each final policy's lead over the walk from the same 64 starts (areas.json against
docs/results/pretrain_paper_sweep/walk_areas_64.json), with its standard error over the starts;
diamonds: each start's area averaged over the seeds, against the walk's.
"""

from __future__ import annotations

import json
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import EngFormatter  # noqa: E402
import numpy as np  # noqa: E402

from ecl_jax.pretrain.report import episode_area, load_metrics  # noqa: E402

ROOT = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.dirname(os.path.dirname(ROOT))
BIN = 10  # updates
GROUPS = (  # label, runs, colour
    ("RGB-D + a floor colour per room\n(paper_explorer)", ("rf_s0", "rf_s1", "rf_s2", "rf_s3"), "tab:blue"),
    ("RGB-D only", ("rgbd_s1", "rgbd_s2"), "tab:orange"),
    ("a floor colour per room only", ("rgbrf_s0", "rgbrf_s1"), "tab:green"),
)


def binned_area(rows):
    """Frames at each bin's end and the area per episode of the episodes that ended in it."""
    last = rows[-1]["update"]
    frames_per_update = rows[-1]["env_steps"] / last
    ends = np.arange(BIN, last + 1, BIN)
    area = np.array([episode_area(rows, e - BIN, e)[0] for e in ends], dtype=float)  # None: none ended
    kept = np.isfinite(area)
    return ends[kept] * frames_per_update, area[kept]


def main() -> None:
    fig, (left, right) = plt.subplots(1, 2, figsize=(13, 5))
    label, runs, colour = GROUPS[0]
    curves = []
    for run in runs:
        frames, area = binned_area(load_metrics(os.path.join(ROOT, run)))
        left.plot(frames, area, color=colour, alpha=0.3, lw=1)
        curves.append(area)
    left.plot(frames, np.mean(curves, 0), color=colour, lw=2.5, label=label.replace("\n", " ") + ", mean of 4 seeds")
    frames, area = binned_area(load_metrics(os.path.join(RESULTS, "pretrain_paper", "random_walk")))
    left.plot(frames, area, color="gray", lw=2.5, ls="--", marker="s",
              label="random walk (its episodes end together, every ~16 updates)")
    left.xaxis.set_major_formatter(EngFormatter())
    left.set_xlabel("frames")
    left.set_ylabel(f"area per episode (m$^2$), episodes ending in each {BIN} updates")
    left.set_title("training (thin: each seed)", fontsize=10)
    left.legend(fontsize=8, loc="lower right")

    with open(os.path.join(RESULTS, "pretrain_paper_sweep", "walk_areas_64.json"), encoding="utf-8") as f:
        walk = np.array(json.load(f)["area_per_episode"]["walk"])
    ticks, positions, y = [], [], 0.0
    for label, runs, colour in GROUPS:
        leads = []
        for run in runs:
            with open(os.path.join(ROOT, run, "areas.json"), encoding="utf-8") as f:
                leads.append(np.array(json.load(f)["area_per_episode"]["learned"]) - walk)
        for run, lead in [(f"seed {run[-1]}", lead) for run, lead in zip(runs, leads)] + [
                ("mean of the seeds", np.mean(leads, 0))]:
            mean_row = run.startswith("mean")
            right.errorbar(lead.mean(), y, xerr=lead.std(ddof=1) / np.sqrt(lead.size), fmt="D" if mean_row else "o",
                           color=colour, capsize=3, ms=7 if mean_row else 5)
            ticks.append(f"{label.splitlines()[0]}, {run}")
            positions.append(y)
            y += 1
        y += 0.5
    right.set_yticks(positions, ticks, fontsize=8)
    right.axvline(0.0, color="gray", ls="--", label="random walk (21.23 m$^2$)")
    right.set_xlabel("final policy's area minus the walk's, same 64 starts (m$^2$, ± s.e.)")
    right.set_title("final policies", fontsize=10)
    right.invert_yaxis()
    right.legend(fontsize=8, loc="lower right")
    fig.suptitle("E2-CL at the paper's budget (819k frames, one H200) against the random walk", fontsize=11)
    fig.tight_layout()
    fig.savefig(os.path.join(ROOT, "coverage.png"), dpi=110)


if __name__ == "__main__":
    main()
