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


def build_parser():
    parser = cli.parser(__doc__)
    parser.add_argument("--workdir", required=True, help="the run's directory (a run there resumes from its latest "
                                                         "checkpoint)")
    parser.add_argument("--preset", default="default", choices=sorted(PRESETS),
                        help="default (hard houses, the paper's explorer) or tiny (CPU smoke run)")
    parser.add_argument("--stop-at-update", type=cli.positive_int, default=None,
                        help="stop (with a checkpoint) after this many updates in total, to resume later")
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args, rest = cli.parse_with_overrides(parser, argv)

    import jax

    from ecl_jax.explorer.train import default_config, train, validate
    from ecl_jax.rl.configs import override_config

    cfg = override_config(override_config(default_config(), PRESETS[args.preset]), rest)
    validate(cfg, jax.device_count())          # a bad value fails here, before any work
    cli.work_dir(args.workdir)
    result = train(cfg, args.workdir, stop_at_update=args.stop_at_update)
    write_curves(args.workdir)
    print(json.dumps({k: v for k, v in result.metrics.items() if k.startswith(("episode/", "reward/", "loss/"))},
                     indent=1, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
