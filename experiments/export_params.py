"""A params-only copy of a training run's latest checkpoint (train_explorer.py, train_objectnav.py,
pretrain_ecl.py), to evaluate it on another machine or keep it in the repository: no optimiser or
actor state, optionally in half precision (the agents widen it to float32 when they load it).

    python experiments/export_params.py runs/explorer demo/ecl_explorer --dtype=float16

OUT/checkpoints/<update>/ then holds the params and the saved config; OUT serves wherever a run's
workdir does for evaluation (--agent-option=explorer=OUT, checkpoint=OUT).
"""

from __future__ import annotations

import os
import sys

from ecl_jax import cli


def build_parser():
    from ecl_jax.rl.checkpoint import EXPORT_DTYPES

    parser = cli.parser(__doc__)
    parser.add_argument("run", help="the run's workdir (holding checkpoints/)")
    parser.add_argument("out", help="the new workdir; OUT/checkpoints receives the copy")
    parser.add_argument("--dtype", default="float32", choices=EXPORT_DTYPES,
                        help="the stored params' precision (float16: half the bytes)")
    cli.add_overwrite(parser, "OUT")
    return parser


def main(argv=None) -> int:
    from ecl_jax.rl.checkpoint import export_params

    args = build_parser().parse_args(argv)
    source = os.path.join(args.run, "checkpoints")
    if not os.path.isdir(source):
        raise ValueError(f"{args.run}: no checkpoints/ (not a training run's workdir)")
    out = cli.output_dir(args.out, args.overwrite, flag="OUT")
    step = export_params(source, os.path.join(out, "checkpoints"), dtype=args.dtype)
    print(f"exported update {step} of {args.run} to {out} ({args.dtype})")
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
