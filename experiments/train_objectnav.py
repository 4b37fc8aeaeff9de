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

import sys

from ecl_jax import cli
from train_explorer import TINY as EXPLORER_TINY
from train_explorer import add_run_flags, train_from_flags

# The CPU smoke preset: the explorer's tiny run, a short walk and few points.
TINY = {**{k: v for k, v in EXPLORER_TINY.items() if not k.startswith("explorer.")},
        "discriminator.walk_steps": 4, "discriminator.num_points": 16, "discriminator.max_points": 16}
PRESETS = {"default": {}, "tiny": TINY}


def build_parser():
    parser = add_run_flags(cli.parser(__doc__), "hard houses, the paper's discriminator")
    parser.add_argument("--pretrained", default="", help="an ECL run or encoders directory whose F_theta and F_phi "
                                                         "the discriminator starts from ('': from scratch)")
    parser.add_argument("--explorer-run", default="", help="the train_explorer.py workdir whose explorer the ecl "
                                                           "agent uses ('': FBE's nearest frontier)")
    return parser


def main(argv=None) -> int:
    args, rest = cli.parse_with_overrides(build_parser(), argv)
    from ecl_jax.discriminator import train as trainer

    flags = {k: v for k, v in (("network.pretrained", args.pretrained), ("explorer_run", args.explorer_run)) if v}
    return train_from_flags(args, rest, trainer, PRESETS, flags)


if __name__ == "__main__":
    sys.exit(cli.run(main))
