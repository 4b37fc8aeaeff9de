"""Aggregating per-episode ObjectNav metrics: SR, SPL, DTS overall and per category."""

from __future__ import annotations

import numpy as np

from ecl_jax.files import write_json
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

    return _overall_and_per_category(summary, goal)


def _overall_and_per_category(summary, goal: np.ndarray) -> dict:
    """``summary(mask)`` over all episodes and over each goal category present in ``goal``."""
    return {"overall": summary(np.ones(goal.shape[0], bool)),
            "per_category": {name: summary(goal == k) for k, name in enumerate(GOAL_CATEGORIES) if np.any(goal == k)}}


FAILURE_KINDS = ("out_of_steps", "stopped_goal_not_in_view", "stopped_outside_region")


def failure_breakdown(episodes: dict[str, np.ndarray], goal: np.ndarray, max_steps: int,
                      region_tolerance: float) -> dict:
    """Why episodes failed, as shares of all episodes (with SR they sum to 1), overall and per
    goal category.

    ``out_of_steps``: the episode used all ``max_steps`` steps (a STOP on the last step counts
    here too). The others called STOP earlier: ``stopped_goal_not_in_view`` inside the success
    region (DTS at most ``region_tolerance`` metres, ``ObjectNavEnv.region_tolerance``) with too
    few goal pixels in the frame, ``stopped_outside_region`` anywhere else (short of the region,
    or at a false detection).
    ``episodes`` and ``goal`` are as for :func:`aggregate`; each summary also counts
    ``episodes`` and ``failures``.
    """
    if max_steps < 1:
        raise ValueError(f"max_steps={max_steps}: must be >= 1")
    if not region_tolerance >= 0:
        raise ValueError(f"region_tolerance={region_tolerance}: must be >= 0 (metres)")
    goal = np.asarray(goal)
    failed = np.asarray(episodes["success"]) < 0.5
    out_of_steps = failed & (np.asarray(episodes["steps"]) >= max_steps)
    stopped = failed & ~out_of_steps
    dts = np.asarray(episodes["dts"])
    in_region = (dts >= 0) & (dts <= region_tolerance)                    # DTS is -1 where unreachable
    kinds = {"out_of_steps": out_of_steps, "stopped_goal_not_in_view": stopped & in_region,
             "stopped_outside_region": stopped & ~in_region}

    def summary(mask):
        n = int(mask.sum())
        return {"episodes": n, "failures": int((failed & mask).sum()),
                **{k: float((v & mask).sum() / max(n, 1)) for k, v in kinds.items()}}

    return _overall_and_per_category(summary, goal)


def format_table(results: dict, title: str = "", failures: "dict | None" = None) -> str:
    """A plain-text table of :func:`aggregate`'s output (SR and SPL in percent); with
    ``failures`` (:func:`failure_breakdown` of the same episodes) three more columns, the
    percent of episodes that ran out of steps, stopped in the region without the goal in view,
    and stopped outside the region."""
    rows = [("overall", results["overall"])] + list(results["per_category"].items())
    lines = [title] if title else []
    header = f"{'category':<14}{'episodes':>9}{'SR %':>8}{'SPL %':>8}{'DTS m':>8}{'steps':>8}{'path m':>8}"
    if failures is not None:
        header += f"{'steps out %':>13}{'unseen %':>10}{'outside %':>11}"
    lines.append(header)
    for name, r in rows:
        line = (f"{name:<14}{r['episodes']:>9}{100 * r['SR']:>8.1f}{100 * r['SPL']:>8.1f}{r['DTS']:>8.2f}"
                f"{r['steps']:>8.1f}{r['path_length']:>8.2f}")
        if failures is not None:
            f = failures["overall"] if name == "overall" else failures["per_category"][name]
            line += "".join(f"{100 * f[k]:>{w}.1f}" for k, w in zip(FAILURE_KINDS, (13, 10, 11)))
        lines.append(line)
    return "\n".join(lines)


def to_json(results: dict, path: str, **extra) -> None:
    """Writes ``results`` and ``extra`` as one JSON object to ``path``, atomically (a reader
    never sees an empty or half-written file)."""
    write_json(path, {**results, **extra})


def bootstrap_interval(values: np.ndarray, confidence: float = 0.95, resamples: int = 10000,
                       seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval (lo, hi) of the mean of ``values`` (N,) over episodes
    (``scipy.stats.bootstrap``), deterministic given ``seed``."""
    from scipy import stats

    values = np.asarray(values, np.float64)
    if values.ndim != 1 or values.size < 2:
        raise ValueError(f"values.shape={values.shape}: need (N,) with N >= 2 episodes")
    if np.all(values == values[0]):  # every resample has the same mean
        return float(values[0]), float(values[0])
    ci = stats.bootstrap((values,), np.mean, confidence_level=confidence, n_resamples=resamples,
                         method="percentile", vectorized=True, random_state=np.random.default_rng(seed)).confidence_interval
    return float(ci.low), float(ci.high)


def paired_difference(a: np.ndarray, b: np.ndarray, confidence: float = 0.95, resamples: int = 10000,
                      seed: int = 0) -> tuple[float, float, float]:
    """Mean of ``b - a`` over paired episodes (the same episodes played by two runs) and its
    percentile bootstrap interval: (difference, lo, hi). Episodes are resampled, each with
    both runs' values, so what the episodes share (their difficulty) cancels."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != b.shape:
        raise ValueError(f"paired values need one shape, got {a.shape} and {b.shape}")
    lo, hi = bootstrap_interval(b - a, confidence, resamples, seed)
    return float(np.mean(b - a)), lo, hi
