"""Curves of the agents' PPO runs (train_explorer.py, train_objectnav.py) from their
metrics.jsonl logs; each launcher also writes <workdir>/curves.png when it ends.

    python experiments/plot_training.py runs/explorer                       # runs/explorer/curves.png
    python experiments/plot_training.py full=runs/explorer no_rn=runs/explorer_no_rn --out=table7.png

Panels against transitions (one per decision): SR, SPL, area explored per episode, the reward
terms per episode, the PPO losses, transitions/s (ecl_jax.rl.curves).
"""

from __future__ import annotations

import os
import sys

from ecl_jax import cli


def write_curves(workdir: str, out: str = "") -> str:
    """``<workdir>/curves.png`` (or ``out``) of one run; returns its path."""
    from ecl_jax.files import atomic_path
    from ecl_jax.rl.curves import plot_training_curves

    out = out or os.path.join(workdir, "curves.png")
    with atomic_path(out) as tmp:
        plot_training_curves({os.path.basename(os.path.normpath(workdir)): workdir}, tmp)
    return out


def build_parser():
    parser = cli.parser(__doc__)
    parser.add_argument("runs", nargs="+", help="one run's workdir, or label=workdir pairs")
    parser.add_argument("--out", default=None, help="PNG path (default: <workdir>/curves.png for one run, "
                                                    "curves.png for pairs)")
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)

    from ecl_jax.files import atomic_path
    from ecl_jax.rl.curves import plot_training_curves

    if len(args.runs) == 1 and "=" not in args.runs[0]:
        if not os.path.exists(os.path.join(args.runs[0], "metrics.jsonl")):
            parser.error(f"{args.runs[0]}: no metrics.jsonl (not a training run's workdir)")
        print(write_curves(args.runs[0], args.out and cli.output_file(args.out)))
        return 0
    bad = [item for item in args.runs if "=" not in item]
    if bad:
        parser.error(f"{bad[0]!r}: give one run's workdir, or label=workdir pairs")
    runs = dict(item.rsplit("=", 1) for item in args.runs)
    missing = [d for d in runs.values() if not os.path.exists(os.path.join(d, "metrics.jsonl"))]
    if missing:
        parser.error(f"{missing[0]}: no metrics.jsonl (not a training run's workdir)")
    out = args.out or "curves.png"
    with atomic_path(cli.output_file(out)) as tmp:
        plot_training_curves(runs, tmp)
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
