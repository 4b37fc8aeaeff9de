"""Trains the dual-thinking explorer with PPO on its semi-MDP (one transition per decision,
every u = 20 steps; paper Section III-D and ecl_jax.explorer).

    python experiments/train_explorer.py --workdir=runs/explorer --config.env.scenes=scenes/hard_train
        # hard train houses, persistent segmenter; checkpoints, metrics.jsonl, tb/, config.json
    python experiments/train_explorer.py --workdir=runs/explorer_no_rn --config.explorer.use_novelty=False
        # a Table VII row (also use_progress, use_frontiers for Guid-F, use_guides for Guid-G)
    python experiments/train_explorer.py --workdir=runs/explorer_ecl --config.network.pretrained=runs/ecl/e2cl/encoders
        # F_theta and F_phi from ECL pretraining (frozen; --config.network.freeze_pretrained=False fine-tunes)
    python experiments/train_explorer.py --workdir=/tmp/explorer --preset=tiny     # CPU smoke run

--config.<field>=<value> overrides any field (ecl_jax.explorer.train.default_config: ppo.*, run.*,
env.*, explorer.*, network.*, rules); the config is checked before any work. A run resumes from
its latest checkpoint once its config matches the checkpoint's, bitwise as the trainer does; a
finished run says so, and raising --config.ppo.num_updates continues it. Curves (metrics.jsonl, curves.png,
tb/): episode/success (SR), episode/spl, episode/coverage (m^2 explored), episode/reward/* and
env frames/s. Evaluate with eval_objectnav.py --agent=explorer --agent-option=checkpoint=WORKDIR.
"""

from __future__ import annotations

import json
import sys

from ecl_jax import cli
from plot_training import write_curves

# The CPU smoke preset: a few small scenes, tiny frames and network.
TINY = {"ppo.num_envs": 4, "ppo.rollout_length": 2, "ppo.num_updates": 2, "ppo.num_minibatches": 2,
        "run.checkpoint_every": 1, "run.progress_bar": False, "run.tensorboard": False,
        "env.preset": "easy", "env.num_scenes": 1, "env.num_episodes": 8, "env.height": 16, "env.width": 16,
        "env.max_steps": 12, "env.segmenter": "oracle",
        "explorer.decide_every": 3, "explorer.map_crop": 16, "explorer.map_scale": 8, "explorer.num_points": 16,
        "explorer.select_iters": 64,
        "network.unet_features": (4, 4, 8, 8), "network.point_features": (8, 8), "network.visual": False,
        "network.core_size": 16, "network.head_hidden": 16}
PRESETS = {"default": {}, "tiny": TINY}


def add_run_flags(parser, what: str):
    """The flags every PPO launcher of the agents' parts shares: --workdir, --preset (over
    :data:`PRESETS`' names) and --stop-at-update; ``what`` names the default preset's contents."""
    parser.add_argument("--workdir", required=True, help="the run's directory (a run there resumes from its latest "
                                                         "checkpoint)")
    parser.add_argument("--preset", default="default", choices=sorted(PRESETS),
                        help=f"default ({what}) or tiny (CPU smoke run)")
    parser.add_argument("--stop-at-update", type=cli.positive_int, default=None,
                        help="stop (with a checkpoint) after this many updates in total, to resume later")
    return parser


def train_from_flags(args, overrides, trainer, presets: dict, flags: dict | None = None) -> int:
    """``trainer`` a module with ``default_config``, ``validate`` and ``train``: its default
    config, then ``presets[args.preset]``, ``flags`` and the --config overrides; checked before
    any work, trained in --workdir, its curves drawn and its last episode, reward and loss
    metrics printed."""
    import jax

    from ecl_jax.rl.configs import override_config

    cfg = trainer.default_config()
    for layer in (presets[args.preset], flags or {}, overrides):
        cfg = override_config(cfg, layer)
    trainer.validate(cfg, jax.device_count())          # a bad value fails here, before any work
    cli.work_dir(args.workdir)
    result = trainer.train(cfg, args.workdir, stop_at_update=args.stop_at_update)
    write_curves(args.workdir)
    print(json.dumps({k: v for k, v in result.metrics.items() if k.startswith(("episode/", "reward/", "loss/"))},
                     indent=1, sort_keys=True))
    return 0


def build_parser():
    return add_run_flags(cli.parser(__doc__), "hard houses, the paper's explorer")


def main(argv=None) -> int:
    args, rest = cli.parse_with_overrides(build_parser(), argv)
    from ecl_jax.explorer import train as trainer

    return train_from_flags(args, rest, trainer, PRESETS)


if __name__ == "__main__":
    sys.exit(cli.run(main))
