"""Training curves of the agents' PPO runs (explorer, discriminator), from ``metrics.jsonl``.

    plot_training_curves({"explorer": "runs/explorer"}, "runs/explorer/curves.png")
    plot_training_curves({"full": "runs/a", "no R_n": "runs/b"}, "ablation.png")   # runs overlaid

Panels against the trainer's transitions (``env_steps``: one per decision of a semi-MDP
agent, every u env steps for the explorer): SR and SPL of the episodes that ended in each update
(``episode/success``, ``episode/spl``; updates in which none ended are skipped), area explored
per episode (``episode/coverage``, m^2) with the discriminator's accepts and rejects where
logged, the reward terms per episode (``episode/reward/*``),
the PPO losses, and transitions/s (``perf/steps_per_sec``; the first update, which compiles,
left out).
"""

from __future__ import annotations

import os
from typing import Mapping

from ecl_jax.rl.logger import load_metrics


DECISION_COUNTS = ("episode/accepts", "episode/rejects_true", "episode/rejects_false")  # the discriminator's


def _points(rows, key, episodes_only):
    return [(r["env_steps"], r[key]) for r in rows if isinstance(r.get(key), (int, float))
            and (not episodes_only or r.get("episode/count", 0) > 0)]


def plot_training_curves(runs: Mapping[str, str], path: str) -> None:
    """Writes a PNG of the curves of ``runs`` ({label: workdir}), each run one colour."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    if not runs:
        raise ValueError("plot_training_curves: no runs given")
    data = {label: load_metrics(workdir) for label, workdir in runs.items()}
    fig, axes = plt.subplots(2, 3, figsize=(15, 8))
    styles = ("-", "--", ":", "-.")
    for i, (label, rows) in enumerate(data.items()):
        color = f"C{i}"

        def curve(ax, key, name, episodes_only=True, ls="-", rows=rows):
            pts = _points(rows, key, episodes_only)
            if pts:
                ax.plot(*zip(*pts), ls=ls, marker=".", color=color, label=f"{label} {name}".strip())

        curve(axes[0, 0], "episode/success", "")
        curve(axes[0, 1], "episode/spl", "")
        curve(axes[0, 2], "episode/coverage", "")
        for j, key in enumerate(DECISION_COUNTS):
            curve(axes[0, 2], key, key.split("/")[1], ls=styles[j + 1])
        terms = sorted({k for r in rows for k in r if k.startswith("episode/reward/")})
        for j, key in enumerate(terms):
            curve(axes[1, 0], key, key.rsplit("/", 1)[1], ls=styles[j % len(styles)])
        for j, key in enumerate(("loss/policy", "loss/value", "loss/entropy", "loss/entropy_at_choices")):
            curve(axes[1, 1], key, key.split("/")[1], episodes_only=False, ls=styles[j])
        pts = _points(rows[1:], "perf/steps_per_sec", False)
        if pts:
            axes[1, 2].plot(*zip(*pts), marker=".", color=color, label=label)
    counts = any(key in r for rows in data.values() for r in rows for key in DECISION_COUNTS)
    titles = ["success rate (episodes ended in the update)", "SPL",
              "area explored (m$^2$)" + (", discriminator decisions" if counts else "") + " per episode",
              "reward terms per episode", "PPO losses", "transitions/s (after the compiling update)"]
    save_panels(fig, axes, titles, "transitions", path)


def save_panels(fig, axes, titles, xlabel: str, path: str, dpi: int = 100) -> None:
    """Titles, x label (counts as 200k, not 200000), grid and legends on each panel of
    ``axes``; writes ``fig`` to ``path`` (its directory made) and closes it."""
    import matplotlib.pyplot as plt
    from matplotlib.ticker import EngFormatter

    for ax, title in zip(axes.flat, titles):
        ax.set_title(title)
        ax.set_xlabel(xlabel)
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(fontsize=7)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
