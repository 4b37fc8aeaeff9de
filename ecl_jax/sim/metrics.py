"""Aggregating per-episode ObjectNav metrics: SR, SPL, DTS overall and per category."""

from __future__ import annotations

import json

import numpy as np

from ecl_jax.scenes.classes import GOAL_CATEGORIES

PER_EPISODE_KEYS = ("success", "spl", "dts", "path_length", "steps", "collisions", "optimal_length")


def aggregate(episodes: dict[str, np.ndarray], goal: np.ndarray) -> dict:
    """Means over episodes, overall and per goal category.

    ``episodes`` maps each of ``PER_EPISODE_KEYS`` to an (N,) array; ``goal`` (N,) holds
    goal category indices. Returns ``{"overall": {...}, "per_category": {name: {...}}}``
    with ``episodes`` counts; SR and SPL in [0, 1], DTS and lengths in metres.
    """
    goal = np.asarray(goal)
    n = goal.shape[0]
    for key in PER_EPISODE_KEYS:
        if np.asarray(episodes[key]).shape != (n,):
            raise ValueError(f"episodes[{key!r}] has shape {np.shape(episodes[key])}, expected ({n},)")

    def summary(mask):
        out = {"episodes": int(mask.sum())}
        if mask.any():
            out.update({"SR": float(np.mean(episodes["success"][mask])), "SPL": float(np.mean(episodes["spl"][mask])),
                        "DTS": float(np.mean(episodes["dts"][mask]))})
            for key in ("path_length", "steps", "collisions", "optimal_length"):
                out[key] = float(np.mean(episodes[key][mask]))
        return out

    return {"overall": summary(np.ones(n, bool)),
            "per_category": {name: summary(goal == k) for k, name in enumerate(GOAL_CATEGORIES) if np.any(goal == k)}}


def format_table(results: dict, title: str = "") -> str:
    """A plain-text table of :func:`aggregate`'s output (SR and SPL in percent)."""
    rows = [("overall", results["overall"])] + list(results["per_category"].items())
    lines = [title] if title else []
    lines.append(f"{'category':<14}{'episodes':>9}{'SR %':>8}{'SPL %':>8}{'DTS m':>8}{'steps':>8}{'path m':>8}")
    for name, r in rows:
        lines.append(f"{name:<14}{r['episodes']:>9}{100 * r['SR']:>8.1f}{100 * r['SPL']:>8.1f}{r['DTS']:>8.2f}"
                     f"{r['steps']:>8.1f}{r['path_length']:>8.2f}")
    return "\n".join(lines)


def to_json(results: dict, path: str, **extra) -> None:
    with open(path, "w") as f:
        json.dump({**results, **extra}, f, indent=1)
