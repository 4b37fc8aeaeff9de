"""Training the discriminator's threshold policy with the PPO trainer on its semi-MDP, and
reading a trained one back (for the ``ecl`` agent).

``default_config()`` is the explorer run's config (:func:`ecl_jax.explorer.train.default_config`:
``ppo``, ``run``, ``env``, ``network``, ``rules``; its ``explorer`` group configures the
explorer the ``ecl`` agent loads from ``explorer_run`` when that is unset) with one more group,
``discriminator`` (:class:`DiscriminatorConfig`), and ``explorer_run``: the
experiments/train_explorer.py workdir the ``ecl`` agent uses for its exploration goals ('' :
FBE's nearest frontier). :func:`validate` checks every group before any work; :func:`train`
runs :func:`ecl_jax.rl.train_loop.run` in ``workdir`` (checkpoints with their config, exact
resume, ``metrics.jsonl`` and tensorboard: ``episode/success`` SR, ``episode/spl``,
``episode/accepts``, ``episode/rejects_true`` and ``episode/rejects_false`` per episode,
``reward/env`` R_D per decision) and writes ``config.json`` beside the checkpoints.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Optional

import ml_collections

from ecl_jax.discriminator.config import DiscriminatorConfig
from ecl_jax.explorer import train as explorer_train


def default_config() -> ml_collections.ConfigDict:
    """The discriminator run: the explorer run's trainer, env and network groups, 25-step walks."""
    base = explorer_train.default_config()
    base.unlock()
    base.discriminator = ml_collections.ConfigDict(dataclasses.asdict(DiscriminatorConfig()))
    base.explorer_run = ""
    base.ppo.rollout_length = 8
    base.lock()
    return base


def discriminator_config(cfg) -> DiscriminatorConfig:
    return DiscriminatorConfig.from_dict(cfg.discriminator.to_dict())


def validate(cfg, num_devices: int = 1) -> None:
    """Raises ``ValueError`` naming the first bad field of any group."""
    explorer_train.validate(cfg, num_devices)
    d = discriminator_config(cfg)
    if not d.use_proposal2d:
        raise ValueError("discriminator.use_proposal2d=False: the discriminator trains at Proposal-2D's arrivals "
                         "(switch it off in evaluation: --agent-option=use_proposal2d=False)")
    if not isinstance(cfg.explorer_run, str):
        raise ValueError(f"explorer_run={cfg.explorer_run!r}: must be a train_explorer.py workdir ('' for none)")
    if cfg.explorer_run and not os.path.isdir(os.path.join(cfg.explorer_run, "checkpoints")):
        raise ValueError(f"explorer_run={cfg.explorer_run!r}: has no checkpoints/ (a train_explorer.py workdir)")


def build_env(cfg):
    """The DiscriminatorEnv of a config (scenes, episodes, segmenter and maps as the explorer's)."""
    from ecl_jax.discriminator.env import DiscriminatorEnv

    mapper = explorer_train.build_mapping_env(cfg, count=False)  # R_n's counts: the explorer's alone
    return DiscriminatorEnv(mapper, discriminator_config(cfg), cfg.ppo.discount,
                            explorer_train.modular_rules(cfg.rules), visual=explorer_train.network_config(cfg).visual)


def build_network(cfg, num_levels: int):
    from ecl_jax.discriminator.network import DiscriminatorNetwork
    from ecl_jax.explorer.network import load_pretrained

    net_cfg = explorer_train.network_config(cfg)
    pretrained = load_pretrained(net_cfg.pretrained) if net_cfg.pretrained else None
    return DiscriminatorNetwork(num_levels, net_cfg, pretrained)


def train(cfg, workdir: str, stop_at_update: Optional[int] = None, env=None):
    """Trains (or resumes) in ``workdir``; ``env`` replaces :func:`build_env`'s (tests)."""
    from ecl_jax.files import write_json
    from ecl_jax.rl.distributed import is_main_process
    from ecl_jax.rl.train_loop import check_resume, run

    import jax

    validate(cfg, jax.device_count())
    check_resume(cfg, workdir)
    env = build_env(cfg) if env is None else env
    network = build_network(cfg, env.num_actions)
    if is_main_process():
        os.makedirs(workdir, exist_ok=True)
        write_json(os.path.join(workdir, "config.json"), cfg.to_dict(), default=list)
    return run(cfg, workdir, env, network, stop_at_update=stop_at_update)


def load_discriminator(run_dir: str):
    """``(config, network, params, update)`` of the latest checkpoint under
    ``<run_dir>/checkpoints`` (a :func:`train` workdir)."""
    update, cfg, params = explorer_train.read_run(run_dir, default_config())
    return cfg, build_network(cfg, discriminator_config(cfg).num_levels), params, update
