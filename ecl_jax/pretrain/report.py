"""Summaries and curves of pretraining runs, from their ``metrics.jsonl`` logs.

    rows = load_metrics("runs/ecl/e2cl")                 # one dict per logged update
    summary = summarize(rows)                            # final accuracies, area, frames/s
    plot_curves({"e2cl": "runs/ecl/e2cl", "random_walk": "runs/ecl/random_walk"}, "c.png")

Keys read (see :mod:`ecl_jax.pretrain.objectives` and :class:`ecl_jax.rl.ppo.Trainer`):
``aux/ba_acc``, ``aux/ba_majority``, ``aux/retrieval_top1``, ``aux/retrieval_chance``,
``aux/ce``, ``aux/ecl``, ``reward/rv``, ``reward/ra``, ``episode/explored_area`` with
``episode/count`` (updates in which no episode ended log 0 and are skipped),
``perf/steps_per_sec`` (frames/s of the update, the first one including compilation).
"""

from __future__ import annotations

import statistics
from typing import Mapping, Optional, Sequence

from ecl_jax.rl.curves import save_panels
from ecl_jax.rl.logger import load_metrics  # noqa: F401 (re-exported: the launchers and figures read it here)


def _tail_mean(rows: Sequence[dict], key: str, fraction: float = 0.1) -> Optional[float]:
    vals = [r[key] for r in rows if isinstance(r.get(key), (int, float))]
    if not vals:
        return None
    k = max(1, int(round(len(vals) * fraction)))
    return float(sum(vals[-k:]) / k)


def episode_area(rows: Sequence[dict], first: int = 0, last: Optional[int] = None):
    """Mean area explored per episode (m^2) over the episodes that ended in updates
    ``first < update <= last``, and their count."""
    num = den = 0.0
    for r in rows:
        if first < r["update"] <= (last if last is not None else r["update"]):
            n = r.get("episode/count", 0.0)
            if n > 0:
                num += r["episode/explored_area"] * n
                den += n
    return (num / den if den else None), den


def summarize(rows: Sequence[dict]) -> dict:
    """Final values (mean of the last 10% of updates) and totals of one run."""
    if not rows:
        raise ValueError("no logged updates")
    frames_per_update = rows[0]["env_steps"] // rows[0]["update"]
    sps = [r["perf/steps_per_sec"] for r in rows if "perf/steps_per_sec" in r]
    num_updates = rows[-1]["update"]
    out = {
        "updates": num_updates, "frames": rows[-1]["env_steps"],
        "seconds": float(sum(frames_per_update / s for s in sps)),
        "frames_per_s": float(statistics.median(sps[1:] if len(sps) > 1 else sps)),
        "frames_per_s_with_compile": float(rows[-1]["env_steps"]
                                           / sum(frames_per_update / s for s in sps)),
    }
    for name, key in (("ba_acc", "aux/ba_acc"), ("ba_majority", "aux/ba_majority"),
                      ("forward_share", "aux/forward_share"),
                      ("ce", "aux/ce"), ("ecl", "aux/ecl"),
                      ("retrieval_top1", "aux/retrieval_top1"),
                      ("retrieval_top1_g2v", "aux/retrieval_top1_g2v"),
                      ("retrieval_chance", "aux/retrieval_chance"), ("rv", "reward/rv"),
                      ("alpha_ra", "reward/ra"), ("entropy", "loss/entropy")):
        value = _tail_mean(rows, key)
        if value is not None:
            out[name] = value
    area, n = episode_area(rows)
    late, n_late = episode_area(rows, first=num_updates // 2)
    out.update(area_per_episode=area, episodes=n, area_per_episode_last_half=late,
               episodes_last_half=n_late)
    first_area = next(((r["episode/explored_area"], r["update"]) for r in rows
                       if r.get("episode/count", 0) > 0), (None, None))
    out["area_first_episodes"] = first_area[0]
    return out


def summarize_runs(runs: Mapping[str, str], config=None) -> dict:
    """``{"runs": {label: summarize(...)}, ...}`` with the E2-CL / random-walk area ratio."""
    out = {"runs": {label: summarize(load_metrics(d)) for label, d in runs.items()}}
    if config is not None:
        from ecl_jax.pretrain.config import total_frames
        out["config"] = {"frames": total_frames(config), "num_envs": config.ppo.num_envs,
                         "rollout_length": config.ppo.rollout_length,
                         "num_updates": config.ppo.num_updates,
                         "res": f"{config.env.height}x{config.env.width}",
                         "encoder": f"{config.model.resnet}/w{config.model.width}",
                         "l": config.ecl.l, "segmenter": config.env.segmenter}
    r = out["runs"]
    if "e2cl" in r and "random_walk" in r:
        a, b = r["e2cl"].get("area_per_episode_last_half"), r["random_walk"].get("area_per_episode")
        out["area_ratio_e2cl_over_random_walk"] = (a / b) if a and b else None
    return out


def plot_curves(runs: Mapping[str, str], path: str) -> None:
    """Curves of the runs ``{label: workdir}`` against frames: action-prediction accuracy,
    2-D to 3-D retrieval top-1, area explored per episode, R_V / R_A, losses, frames/s."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = {label: load_metrics(d) for label, d in runs.items()}
    fig, axes = plt.subplots(2, 3, figsize=(15, 8))
    colors = {label: f"C{i}" for i, label in enumerate(data)}

    def curve(ax, key, label, rows, **kw):
        pts = [(r["env_steps"], r[key]) for r in rows if isinstance(r.get(key), (int, float))]
        if pts:
            ax.plot(*zip(*pts), label=kw.pop("name", label), color=colors[label], **kw)

    for label, rows in data.items():
        curve(axes[0, 0], "aux/ba_acc", label, rows)
        curve(axes[0, 0], "aux/ba_majority", label, rows, ls=":", name=f"{label} majority")
        curve(axes[0, 1], "aux/retrieval_top1", label, rows)
        curve(axes[0, 1], "aux/retrieval_chance", label, rows, ls=":", name=f"{label} chance")
        pts = [(r["env_steps"], r["episode/explored_area"]) for r in rows
               if r.get("episode/count", 0) > 0]
        if pts:
            axes[0, 2].plot(*zip(*pts), "o-", label=label, color=colors[label])
        curve(axes[1, 0], "reward/rv", label, rows, name=f"{label} R_V")
        curve(axes[1, 0], "reward/ra", label, rows, ls="--", name=f"{label} alpha R_A")
        if any(r.get("reward/env") for r in rows):                  # ecl.coverage_reward > 0
            curve(axes[1, 0], "reward/env", label, rows, ls="-.", name=f"{label} coverage")
        curve(axes[1, 1], "aux/ce", label, rows, name=f"{label} L_CE")
        curve(axes[1, 1], "aux/ecl", label, rows, ls="--", name=f"{label} L_ECL")
        curve(axes[1, 2], "perf/steps_per_sec", label, rows[1:])     # update 1 compiles
    titles = ["action-prediction accuracy (BA)", "2-D to 3-D retrieval top-1 (GC)",
              "area explored per episode (m$^2$)", "rewards per frame", "losses",
              "frames/s (after the compiling update)"]
    save_panels(fig, axes, titles, "frames", path, dpi=110)


def format_summary(summary: dict) -> str:
    """A Markdown table of :func:`summarize_runs`'s output."""
    keys = ["frames", "seconds", "frames_per_s", "ba_acc", "ba_majority", "forward_share",
            "retrieval_top1", "retrieval_chance", "area_per_episode", "area_per_episode_last_half", "rv",
            "alpha_ra"]
    runs = summary["runs"]
    lines = ["| run | " + " | ".join(keys) + " |", "|---" * (len(keys) + 1) + "|"]
    for label, s in runs.items():
        cells = []
        for k in keys:
            v = s.get(k)
            cells.append("" if v is None else (f"{v:,.0f}" if k in ("frames", "frames_per_s")
                                               else f"{v:.3f}" if isinstance(v, float) else str(v)))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    if summary.get("area_ratio_e2cl_over_random_walk") is not None:
        lines.append(f"\narea per episode, E2-CL (last half) / random walk: "
                     f"{summary['area_ratio_e2cl_over_random_walk']:.3f}")
    return "\n".join(lines)
