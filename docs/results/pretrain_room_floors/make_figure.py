"""Draws room_floors.png from the run files beside it (RESULTS.md, "Rooms that look alike?"):

    python docs/results/pretrain_room_floors/make_figure.py
"""

from __future__ import annotations

import json
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROOT = os.path.dirname(os.path.abspath(__file__))
SEEDS = range(8)
ARMS = (("flat", "one floor colour (default)", "tab:blue"), ("rf", "a floor colour per room", "tab:orange"))
WALK_FINAL, BOUNCE_FINAL, WALK_TRAIN = 16.03, 17.62, 14.90  # m^2, same starts / the walk run's second half


def final_area(arm: str, seed: int) -> float:
    """The learned policy's area per episode in the run's final_policy.log (rv_by_action.py's table)."""
    with open(os.path.join(ROOT, f"{arm}_s{seed}", "final_policy.log"), encoding="utf-8") as f:
        (row,) = [line for line in f if line.startswith("| learned |")]
    return float(row.split("|")[2])


def area_by_fifth(arm: str, seed: int) -> np.ndarray:
    """(5,) area per finished episode in each fifth of the run, weighted by episodes."""
    with open(os.path.join(ROOT, f"{arm}_s{seed}", "metrics.jsonl"), encoding="utf-8") as f:
        rows = [json.loads(line) for line in f]
    count = np.array([r["episode/count"] for r in rows], float)
    area = np.array([r["episode/explored_area"] if r["episode/count"] > 0 else 0.0 for r in rows])
    return np.array([(area * count)[b].sum() / count[b].sum() for b in np.array_split(np.arange(len(rows)), 5)])


def main() -> None:
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    n = len(SEEDS)
    for i, (arm, label, colour) in enumerate(ARMS):
        finals = [final_area(arm, s) for s in SEEDS]
        left.scatter(i + np.linspace(-0.12, 0.12, n), finals, color=colour)
        left.errorbar(i + 0.25, np.mean(finals), yerr=np.std(finals, ddof=1) / np.sqrt(n), fmt="D", color=colour,
                      capsize=4)
        fifths = np.stack([area_by_fifth(arm, s) for s in SEEDS])
        right.errorbar(np.arange(1, 6) * 8 - 4, fifths.mean(0), yerr=fifths.std(0, ddof=1) / np.sqrt(n), color=colour,
                       marker="o", capsize=3, label=f"E2-CL, {label} (mean of {n} seeds)")
    left.axhline(WALK_FINAL, color="gray", ls="--", label="random walk, same starts")
    left.axhline(BOUNCE_FINAL, color="k", ls=":", label="wall-bouncer, same starts")
    left.set_xticks([0, 1], ["one floor colour\n(default)", "a floor colour\nper room"])
    left.set_ylabel("final policy: area per episode (m$^2$)")
    left.set_title("final policies, 32 episodes from the same starts")
    left.legend(fontsize=8)
    right.axhline(WALK_TRAIN, color="gray", ls="--", label="random walk run, second half")
    right.set_xlabel("update (each fifth of the run)")
    right.set_ylabel("area per finished episode (m$^2$)")
    right.set_title("training (small preset)")
    right.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(ROOT, "room_floors.png"), dpi=110)


if __name__ == "__main__":
    main()
