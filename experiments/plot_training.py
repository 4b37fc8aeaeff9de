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


def write_curves(workdir: str) -> str:
    """``<workdir>/curves.png`` of one run; returns its path."""
    return write_figure({os.path.basename(os.path.normpath(workdir)): workdir}, os.path.join(workdir, "curves.png"))


def write_figure(runs: dict, out: str) -> str:
    """The curves of ``runs`` ({label: workdir}) overlaid in ``out``, written atomically; returns it."""
    from ecl_jax.files import atomic_path
    from ecl_jax.rl.curves import plot_training_curves

    with atomic_path(out) as tmp:
        plot_training_curves(runs, tmp)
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

    single = len(args.runs) == 1 and "=" not in args.runs[0]
    bad = [item for item in args.runs if "=" not in item]
    if bad and not single:
        parser.error(f"{bad[0]!r}: give one run's workdir, or label=workdir pairs")
    runs = ({os.path.basename(os.path.normpath(args.runs[0])): args.runs[0]} if single
            else dict(item.rsplit("=", 1) for item in args.runs))
    missing = [d for d in runs.values() if not os.path.exists(os.path.join(d, "metrics.jsonl"))]
    if missing:
        parser.error(f"{missing[0]}: no metrics.jsonl (not a training run's workdir)")
    default = os.path.join(args.runs[0], "curves.png") if single else "curves.png"
    print(write_figure(runs, cli.output_file(args.out) if args.out else default))
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
