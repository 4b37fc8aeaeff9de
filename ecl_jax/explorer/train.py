"""Training the explorer with the PPO trainer on its semi-MDP, and reading a trained one back.

``default_config()`` is the trainer's config (:mod:`ecl_jax.rl.configs`) with four more groups:
``env`` (the scenes and the task: a scene directory from make_scenes.py, or a generated split of
a preset; resolution, steps, segmenter), ``explorer`` (:class:`ExplorerConfig`), ``network``
(:class:`NetworkConfig`) and ``rules`` (the local policy's: ``"fbe"``, the tuned FBE's rules, or
``"fbe_paper"``). :func:`validate` checks every group before any work. :func:`train` runs
:func:`ecl_jax.rl.train_loop.run` in ``workdir`` (checkpoints with their config, exact resume,
``metrics.jsonl`` and tensorboard curves: ``episode/success`` is SR, ``episode/spl`` SPL,
``episode/coverage`` the m^2 explored by an episode's end, ``episode/reward/*`` the reward terms
summed over an episode, ``reward/env`` R_E per decision) and writes ``config.json`` beside the
checkpoints. :func:`load_explorer` reads a run's latest checkpoint for the ``explorer`` agent.
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Optional

import ml_collections

from ecl_jax.explorer.config import ExplorerConfig, NetworkConfig
from ecl_jax.rl import configs as rl_configs

RULES = ("fbe", "fbe_paper")
SEGMENTERS = ("oracle", "noisy", "persistent")


def default_config() -> ml_collections.ConfigDict:
    """The explorer run: 64 envs, 16 decisions (320 env steps) per update, the paper's gamma."""
    cfg = ml_collections.ConfigDict(rl_configs.default_config().to_dict())
    p = cfg.ppo
    p.num_envs = 64
    p.rollout_length = 16
    p.num_updates = 100
    p.num_epochs = 2
    p.num_minibatches = 4
    p.lr = 2.5e-4                        # our choice (the paper's 2.5e-5 is for far longer runs)
    p.autoreset = "fresh"                # the trainer resets finished episodes (the env has no auto-reset)
    cfg.run.checkpoint_every = 10
    cfg.env = ml_collections.ConfigDict(dict(
        scenes="", preset="hard", split="train", num_scenes=25, scene_seed=0, num_episodes=2048, episode_seed=0,
        height=128, width=128, max_steps=500, segmenter="persistent", map_size=0))
    cfg.explorer = ml_collections.ConfigDict(dataclasses.asdict(ExplorerConfig()))
    cfg.network = ml_collections.ConfigDict(dataclasses.asdict(NetworkConfig()))
    cfg.rules = "fbe"
    cfg.lock()
    return cfg


def explorer_config(cfg) -> ExplorerConfig:
    return ExplorerConfig.from_dict(cfg.explorer.to_dict())


def network_config(cfg) -> NetworkConfig:
    return NetworkConfig(**cfg.network.to_dict())


def validate(cfg, num_devices: int = 1) -> None:
    """Raises ``ValueError`` naming the first bad field of any group."""
    rl_configs.validate_config(cfg, num_devices)
    explorer_config(cfg)
    network_config(cfg)
    e = cfg.env
    for name in ("num_scenes", "num_episodes", "height", "width", "max_steps"):
        if not isinstance(e[name], int) or isinstance(e[name], bool) or e[name] < 1:
            raise ValueError(f"env.{name}={e[name]!r}: must be an integer >= 1")
    if not isinstance(e.map_size, int) or e.map_size < 0:
        raise ValueError(f"env.map_size={e.map_size!r}: must be an integer >= 0 (0: the preset's)")
    if e.segmenter not in SEGMENTERS:
        raise ValueError(f"env.segmenter={e.segmenter!r}: must be one of {SEGMENTERS}")
    if cfg.rules not in RULES:
        raise ValueError(f"rules={cfg.rules!r}: must be one of {RULES}")
    if cfg.ppo.autoreset != "fresh":
        raise ValueError(f"ppo.autoreset={cfg.ppo.autoreset!r}: must be 'fresh' (the explorer's env has no "
                         "auto-reset of its own)")


def modular_rules(rules: str):
    from ecl_jax.agents.modular import PAPER_RULES, ModularConfig

    return ModularConfig(**PAPER_RULES) if rules == "fbe_paper" else ModularConfig()


def map_config(house_cfg, explorer: ExplorerConfig, map_size: int = 0, count: bool = True):
    """The 2-D map of a run: ``map_size`` cells, or the preset's (:func:`map_size_for`), rounded
    up to a multiple of the explorer's selection blocks."""
    from ecl_jax.mapping import MapConfig, map_size_for

    size = map_size or max(map_size_for(house_cfg, MapConfig().cell_size), MapConfig().size)
    unit = explorer.select_pool * explorer.block
    return MapConfig(size=unit * -(-size // unit), count_observations=count)


def build_env(cfg):
    """The ExplorerEnv of a config: the scenes, episodes, segmenter and maps."""
    from ecl_jax.explorer.env import ExplorerEnv

    ex = explorer_config(cfg)
    mapper = build_mapping_env(cfg, count=ex.use_novelty)
    return ExplorerEnv(mapper, ex, cfg.ppo.discount, modular_rules(cfg.rules), visual=network_config(cfg).visual)


def build_mapping_env(cfg, count: bool):
    """The MappingWrapper over the ObjectNavEnv of a config's ``env`` group (maps counting
    observations with ``count``)."""
    from ecl_jax.mapping import MappingWrapper
    from ecl_jax.perception.segmenter import make_segmenter, segmenter_reads
    from ecl_jax.render import RenderConfig
    from ecl_jax.scenes.build import generate_split
    from ecl_jax.scenes.config import HouseConfig
    from ecl_jax.scenes.io import load_pool
    from ecl_jax.scenes.pool import make_pool
    from ecl_jax.sim.env import PRIVILEGED_OBS, EnvConfig, ObjectNavEnv
    from ecl_jax.sim.episodes import generate_episodes

    e = cfg.env
    if e.scenes:
        pool, _, house_cfg, _ = load_pool(e.scenes)
    else:
        house_cfg = HouseConfig.preset(e.preset)
        houses, navigation, _ = generate_split(e.split, num=e.num_scenes, base_seed=e.scene_seed, cfg=house_cfg,
                                               progress=False)
        pool = make_pool(houses, house_cfg, navigation=navigation)
    episodes = generate_episodes(pool.navigation, e.num_episodes, e.episode_seed, house_cfg.min_start_distance,
                                 house_cfg.max_start_distance, pool_fingerprint=pool.fingerprint,
                                 max_reach=house_cfg.map_reach)
    segment = make_segmenter(e.segmenter)
    privileged = any(name in PRIVILEGED_OBS for name in segmenter_reads(segment))
    env_cfg = EnvConfig(height=e.height, width=e.width, max_steps=e.max_steps, privileged_obs=privileged)
    base = ObjectNavEnv(pool, episodes, env_cfg, render_config=RenderConfig(texture_cell=house_cfg.texture_cell))
    return MappingWrapper(base, segment, map_config(house_cfg, explorer_config(cfg), e.map_size, count=count))


def build_network(cfg, num_goals: int):
    from ecl_jax.explorer.network import ExplorerNetwork, load_pretrained

    net_cfg = network_config(cfg)
    pretrained = load_pretrained(net_cfg.pretrained) if net_cfg.pretrained else None
    return ExplorerNetwork(num_goals, net_cfg, pretrained)


def train(cfg, workdir: str, stop_at_update: Optional[int] = None, env=None):
    """Trains (or resumes) in ``workdir``; ``env`` replaces :func:`build_env`'s (tests)."""
    from ecl_jax.files import write_json
    from ecl_jax.rl.distributed import is_main_process
    from ecl_jax.rl.train_loop import check_resume, run

    import jax

    validate(cfg, jax.device_count())
    check_resume(cfg, workdir)          # a checkpoint of another config fails here, before any work
    env = build_env(cfg) if env is None else env
    network = build_network(cfg, env.num_actions)
    if is_main_process():
        os.makedirs(workdir, exist_ok=True)
        write_json(os.path.join(workdir, "config.json"), cfg.to_dict(), default=list)
    return run(cfg, workdir, env, network, stop_at_update=stop_at_update)


def load_explorer(run_dir: str):
    """``(config, network, params, update)`` of the latest checkpoint under
    ``<run_dir>/checkpoints`` (a :func:`train` workdir). A run with pretrained encoders needs
    their directory still there, for the modules' architecture (the weights are in the
    checkpoint)."""
    update, cfg, params = read_run(run_dir, default_config())
    return cfg, build_network(cfg, explorer_config(cfg).num_goals), params, update


def read_run(run_dir: str, base):
    """``(update, config, params)`` of the latest checkpoint under ``<run_dir>/checkpoints``:
    the config is ``base`` with the checkpoint's saved values of its fields; params in float32
    (a half-precision export widened)."""
    from ecl_jax.rl.checkpoint import params_in_float32, read_latest

    update, saved, state = read_latest(os.path.join(os.fspath(run_dir), "checkpoints"))
    fields = rl_configs.flatten(base.to_dict())
    cfg = rl_configs.override_config(base, {k: tuple(v) if isinstance(fields[k], tuple) else v
                                            for k, v in rl_configs.flatten(saved["trainer"]).items() if k in fields})
    return update, cfg, params_in_float32(state["params"])
