"""Trains what the ECL ObjectNav agent learns beyond the explorer: the coarse-to-fine
discriminator's threshold policy (N_D = 14 levels of eta), by PPO on its semi-MDP with the
paper's rewards (-10 / +5 / +15 from the privileged geodesic distance; ecl_jax.discriminator).
The explorer is trained by train_explorer.py; --explorer-run names that run, and the ecl agent
then uses both.

    python experiments/train_objectnav.py --workdir=runs/objectnav --config.env.scenes=scenes/hard_train \
        --explorer-run=runs/explorer
        # hard train houses, persistent segmenter; checkpoints, metrics.jsonl, tb/, config.json
    python experiments/train_objectnav.py --workdir=runs/objectnav_ecl --pretrained=runs/ecl/e2cl/encoders
        # F_theta and F_phi from ECL pretraining (Table VI; without --pretrained: from scratch)
    python experiments/train_objectnav.py --workdir=/tmp/objectnav --preset=tiny     # CPU smoke run

--config.<field>=<value> overrides any field (ecl_jax.discriminator.train.default_config: ppo.*,
run.*, env.*, network.*, rules, discriminator.*, explorer_run); the config is checked before any
work. A run resumes from its latest checkpoint once its config matches the checkpoint's, bitwise as
the trainer does; raising --config.ppo.num_updates continues a finished run. Curves: episode/success
(SR), episode/spl, episode/accepts, episode/rejects_true, episode/rejects_false, env frames/s
(metrics.jsonl, tb/, curves.png).
Evaluate with eval_objectnav.py --agent=ecl --agent-option=checkpoint=WORKDIR.
"""

from __future__ import annotations

import json
import sys

from ecl_jax import cli
from plot_training import write_curves
from train_explorer import TINY as EXPLORER_TINY

# The CPU smoke preset: the explorer's tiny run, a short walk and few points.
TINY = {**{k: v for k, v in EXPLORER_TINY.items() if not k.startswith("explorer.")},
        "discriminator.walk_steps": 4, "discriminator.num_points": 16, "discriminator.max_points": 16}
PRESETS = {"default": {}, "tiny": TINY}


def build_parser():
    parser = cli.parser(__doc__)
    parser.add_argument("--workdir", required=True, help="the run's directory (a run there resumes from its latest "
                                                         "checkpoint)")
    parser.add_argument("--preset", default="default", choices=sorted(PRESETS),
                        help="default (hard houses, the paper's discriminator) or tiny (CPU smoke run)")
    parser.add_argument("--pretrained", default="", help="an ECL run or encoders directory whose F_theta and F_phi "
                                                         "the discriminator starts from ('': from scratch)")
    parser.add_argument("--explorer-run", default="", help="the train_explorer.py workdir whose explorer the ecl "
                                                           "agent uses ('': FBE's nearest frontier)")
    parser.add_argument("--stop-at-update", type=cli.positive_int, default=None,
                        help="stop (with a checkpoint) after this many updates in total, to resume later")
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args, rest = cli.parse_with_overrides(parser, argv)

    import jax

    from ecl_jax.discriminator.train import default_config, train, validate
    from ecl_jax.rl.configs import override_config

    flags = {k: v for k, v in (("network.pretrained", args.pretrained), ("explorer_run", args.explorer_run)) if v}
    cfg = override_config(override_config(override_config(default_config(), PRESETS[args.preset]), flags), rest)
    validate(cfg, jax.device_count())          # a bad value fails here, before any work
    cli.work_dir(args.workdir)
    result = train(cfg, args.workdir, stop_at_update=args.stop_at_update)
    write_curves(args.workdir)
    print(json.dumps({k: v for k, v in result.metrics.items() if k.startswith(("episode/", "reward/", "loss/"))},
                     indent=1, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
