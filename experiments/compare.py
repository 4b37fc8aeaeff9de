"""SR and SPL of evaluation runs with bootstrap confidence intervals, and the paired
difference of each run against the first on the same episodes.

    python experiments/compare.py out/hard_fbe_paper_persistent out/hard_fbe_persistent ...

Each RUN_DIR is an eval_objectnav.py output (results.json and episodes.npz). The
runs must have played the same episodes of the same scenes (the same episode indices with the
same goals and shortest paths, and the same pool); runs on different episode sets are refused,
as their SR cannot be paired, unless --common pairs them on the episodes every run played (a
run of the first 1,000 episodes of a saved set against runs of all 2,000, say; the shared
episodes must still match). Intervals: percentile bootstrap over episodes
(ecl_jax.sim.metrics.bootstrap_interval, --resamples draws, seed --seed); a paired
difference resamples episodes with both runs' values. Prints Markdown tables; --json
also writes the numbers.
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np

from ecl_jax import cli
from ecl_jax.files import write_json
from ecl_jax.sim.metrics import bootstrap_interval, paired_difference

EPISODE_SET_KEYS = ("episode", "goal", "optimal_length")  # what identifies the episodes a run played
# Shortest paths (m) computed on two GPU models differ in float32's last bits (7.6e-6 m between
# an H100's and an H200's geodesic); a millimetre still tells two episode sets apart.
OPTIMAL_LENGTH_TOLERANCE_M = 1e-3


def load_run(run_dir: str) -> dict:
    """``results.json`` and ``episodes.npz`` of one run, with its name (the folder's)."""
    paths = [os.path.join(run_dir, name) for name in ("results.json", "episodes.npz")]
    missing = [p for p in paths if not os.path.isfile(p)]
    if missing:
        raise ValueError(f"{run_dir!r} is not an eval_objectnav.py run directory: {', '.join(missing)} missing")
    with open(paths[0]) as f:
        results = json.load(f)
    with np.load(paths[1]) as data:
        episodes = {k: np.asarray(data[k]) for k in data.files}
    name = os.path.basename(os.path.normpath(run_dir))
    if results.get("partial"):  # cut off before its last batch: eval_objectnav.py saved what it played
        name += f" (partial: {results.get('episodes')} of {results.get('episodes_asked')} episodes)"
    return {"name": name, "results": results, "episodes": episodes}


def same_values(key: str, a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two runs' ``key`` rows (same shape) name the same episodes: shortest paths to
    :data:`OPTIMAL_LENGTH_TOLERANCE_M`, the rest exactly."""
    if key == "optimal_length":
        return bool(np.all(np.abs(a.astype(np.float64) - b) <= OPTIMAL_LENGTH_TOLERANCE_M))
    return bool(np.array_equal(a, b))


def check_same_episodes(runs: list[dict]) -> None:
    """Raises ``ValueError`` naming the first run whose episode set differs from the first run's."""
    first = runs[0]
    for run in runs[1:]:
        why = None
        if run["results"].get("pool") != first["results"].get("pool"):
            why = f"pool {run['results'].get('pool')!r} against {first['results'].get('pool')!r}"
        for key in EPISODE_SET_KEYS:
            a, b = first["episodes"].get(key), run["episodes"].get(key)
            if why:
                break
            if a is None or b is None:
                why = f"no {key!r} in episodes.npz"
            elif a.shape != b.shape or not same_values(key, a, b):
                why = f"{key} differs ({a.size} against {b.size} episodes)"
        if why:
            raise ValueError(f"runs {first['name']!r} and {run['name']!r} did not play the same episodes: {why}; "
                             "compare runs of one episode set (eval_objectnav.py --episode-file, same --episodes "
                             "and --episode-ids)")


def restrict_to_common(runs: list[dict]) -> list[dict]:
    """The runs, each cut to the episode indices every run played (in index order); raises
    ``ValueError`` when they share none."""
    common = runs[0]["episodes"]["episode"]
    for run in runs[1:]:
        common = np.intersect1d(common, run["episodes"]["episode"])
    if common.size == 0:
        raise ValueError("the runs share no episode index (--common)")
    out = []
    for run in runs:
        e = run["episodes"]
        n = e["episode"].size
        order = np.argsort(e["episode"], kind="stable")
        keep = order[np.isin(e["episode"][order], common)]
        out.append(dict(run, episodes={k: (v[keep] if v.ndim and v.shape[0] == n else v) for k, v in e.items()}))
    return out


def compare(runs: list[dict], confidence: float = 0.95, resamples: int = 10000, seed: int = 0) -> dict:
    """Per run SR and SPL (percent) with intervals; per run after the first the paired
    difference against the first (percentage points) and the episodes it won and lost."""
    check_same_episodes(runs)
    out = {"episodes": int(runs[0]["episodes"]["episode"].size), "confidence": confidence, "runs": [],
           "differences": []}
    base = runs[0]["episodes"]
    for run in runs:
        e, r = run["episodes"], run["results"]
        row = {"run": run["name"], "agent": r.get("agent"), "segmenter": r.get("segmenter")}
        for metric, key in (("SR", "success"), ("SPL", "spl")):
            lo, hi = bootstrap_interval(e[key], confidence, resamples, seed)
            row[metric] = [100 * float(np.mean(e[key])), 100 * lo, 100 * hi]
        out["runs"].append(row)
    for run in runs[1:]:
        e = run["episodes"]
        row = {"run": run["name"], "against": runs[0]["name"],
               "won": int(np.sum((e["success"] > 0.5) & (base["success"] < 0.5))),
               "lost": int(np.sum((e["success"] < 0.5) & (base["success"] > 0.5)))}
        for metric, key in (("SR", "success"), ("SPL", "spl")):
            row[metric] = [100 * v for v in paired_difference(base[key], e[key], confidence, resamples, seed)]
        out["differences"].append(row)
    return out


def format_markdown(table: dict) -> str:
    pct = round(100 * table["confidence"])
    lines = [f"{table['episodes']} episodes, {pct}% bootstrap intervals",
             "", f"| run | agent | segmenter | SR % ({pct}% CI) | SPL % ({pct}% CI) |", "|---|---|---|---|---|"]
    for r in table["runs"]:
        sr, spl = r["SR"], r["SPL"]
        lines.append(f"| {r['run']} | {r['agent']} | {r['segmenter']} | {sr[0]:.1f} ({sr[1]:.1f}-{sr[2]:.1f}) | "
                     f"{spl[0]:.1f} ({spl[1]:.1f}-{spl[2]:.1f}) |")
    if table["differences"]:
        lines += ["", f"| run | against | SR points ({pct}% CI) | SPL points ({pct}% CI) | episodes won | lost |",
                  "|---|---|---|---|---|---|"]
        for d in table["differences"]:
            sr, spl = d["SR"], d["SPL"]
            lines.append(f"| {d['run']} | {d['against']} | {sr[0]:+.1f} ({sr[1]:+.1f} to {sr[2]:+.1f}) | "
                         f"{spl[0]:+.1f} ({spl[1]:+.1f} to {spl[2]:+.1f}) | {d['won']} | {d['lost']} |")
    return "\n".join(lines)


def build_parser():
    parser = cli.parser(__doc__)
    parser.add_argument("runs", nargs="+", metavar="RUN_DIR", help="eval_objectnav.py output directories; the first "
                                                                    "is the reference of the paired differences")
    parser.add_argument("--confidence", type=cli.positive_float, default=0.95,
                        help="level of the intervals, in (0, 1)")
    parser.add_argument("--resamples", type=cli.positive_int, default=10000, help="bootstrap draws per interval")
    parser.add_argument("--seed", type=cli.nonnegative_int, default=0, help="seed of the bootstrap draws")
    parser.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    parser.add_argument("--common", action="store_true",
                        help="pair the runs on the episode indices all of them played (the rest left out)")
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not 0.0 < args.confidence < 1.0:
        parser.error(f"--confidence={args.confidence}: must be in (0, 1)")
    runs = [load_run(r) for r in args.runs]
    if args.common:
        runs = restrict_to_common(runs)
    table = compare(runs, args.confidence, args.resamples, args.seed)
    print(format_markdown(table))
    if args.json:
        write_json(cli.output_file(args.json), table)
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
