"""A params-only copy of a training run's latest checkpoint (train_explorer.py, train_objectnav.py,
pretrain_ecl.py), to evaluate it on another machine or keep it in the repository: no optimiser or
actor state, optionally in half precision (the agents widen it to float32 when they load it).

    python experiments/export_params.py runs/explorer demo/ecl_explorer --dtype=float16
    python experiments/export_params.py runs/recog/hard out/detector_hard16 --dtype=float16   # a detector

OUT/checkpoints/<update>/ then holds the params and the saved config; OUT serves wherever a run's
workdir does for evaluation (--agent-option=explorer=OUT, checkpoint=OUT). A fine-tuning run's
output (finetune_recognition.py --out, holding detector/) is copied to OUT/detector/ with its
metrics.json, and serves as --segmenter-checkpoint=OUT.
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
    if os.path.isfile(os.path.join(args.run, "detector", "detector.json")):
        return export_detector(args)
    source = os.path.join(args.run, "checkpoints")
    if not os.path.isdir(source):
        raise ValueError(f"{args.run}: no checkpoints/ or detector/ (neither a training run's workdir nor a "
                         "fine-tuning run's output)")
    out = cli.output_dir(args.out, args.overwrite, flag="OUT")
    step = export_params(source, os.path.join(out, "checkpoints"), dtype=args.dtype)
    print(f"exported update {step} of {args.run} to {out} ({args.dtype})")
    return 0


def export_detector(args) -> int:
    """A fine-tuning run's detector (and metrics.json) in ``args.dtype`` under ``args.out``."""
    import json
    import shutil

    from ecl_jax.perception.detector import load_detector, save_detector

    with open(os.path.join(args.run, "detector", "detector.json"), encoding="utf-8") as f:
        extra = {k: v for k, v in json.load(f).items() if k not in ("config", "stored_dtype")}
    config, variables = load_detector(os.path.join(args.run, "detector"))
    out = cli.output_dir(args.out, args.overwrite, flag="OUT")
    save_detector(os.path.join(out, "detector"), config, variables, extra, dtype=args.dtype)
    if os.path.isfile(os.path.join(args.run, "metrics.json")):
        shutil.copy(os.path.join(args.run, "metrics.json"), out)
    print(f"exported the detector of {args.run} to {out} ({args.dtype})")
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
