"""Plays the same ObjectNav episodes with several settings of an agent and compares every action.

    python experiments/analysis/compare_actions.py --agent=fbe --segmenter=noisy --episodes=500 --res=128x128 \
        --batch=500 --variant=reference:compact_planning=False,plan_check_every=16 --variant=today \
        --variant=kept4:replan_every=4 --out=out/compare
    # another tree's actions (e.g. the commit before, run with its ecl_jax on PYTHONPATH): --against=ITS/today.npz

Each ``--variant NAME[:KEY=VALUE,...]`` plays the episodes with the agent's settings changed by its
options (none: the defaults; ``map.FIELD=VALUE`` changes the agent's MapConfig instead, e.g.
``map.packed_window=False``, M2D's byte layout) and writes ``OUT/NAME.npz``: ``actions`` (N, T) int8, -1 after the
episode ended, and the episodes' ``steps``, ``success``, ``spl``. Every variant after the first is
compared with the first (and each with ``--against``): how many episodes play the same actions
step for step, and for the others the first step that differs. The episodes, keys and batches
are those of ``eval_objectnav.py`` (the val split's default scenes, or ``--scenes``, the episode
file and the map size), so a variant's metrics equal that script's for the same settings.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

import ecl_jax.agents.modular  # noqa: F401  (registers fbe, random_sample)
from ecl_jax.agents import get_agent
from ecl_jax.mapping import MapConfig, MappingWrapper, map_size_for
from ecl_jax.render import RenderConfig
from ecl_jax.perception.segmenter import make_segmenter
from ecl_jax.scenes.build import generate_split
from ecl_jax.scenes.config import HouseConfig
from ecl_jax.scenes.io import load_pool
from ecl_jax.scenes.pool import make_pool
from ecl_jax.sim.env import EnvConfig, ObjectNavEnv
from ecl_jax.sim.episodes import load_episodes
from ecl_jax.sim.evaluate import make_rollout


def parse_variant(text: str) -> tuple[str, dict]:
    """``NAME[:KEY=VALUE,...]`` -> (NAME, {KEY: VALUE as a Python literal, else the string})."""
    name, _, rest = text.partition(":")
    options = {}
    for item in filter(None, rest.split(",")):
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise argparse.ArgumentTypeError(f"--variant={text!r}: options must be KEY=VALUE, e.g. plan_check_every=16")
        try:
            options[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            options[key] = value
    if not name:
        raise argparse.ArgumentTypeError(f"--variant={text!r}: needs a name, e.g. reference:plan_check_every=16")
    return name, options


def play_episodes(env, agent, indices: np.ndarray, key, batch: int) -> dict:
    """The episodes ``indices`` in chunks of ``batch`` (the last padded with its first episode),
    with the keys of :func:`ecl_jax.sim.evaluate.evaluate`, so the metrics are its own: ``actions``
    (N, T) int8 (-1 after the episode ended) and per-episode ``steps``, ``success``, ``spl``."""
    play = make_rollout(env, agent, env.unwrapped.config.max_steps, record_actions=True)
    out = {k: [] for k in ("actions", "steps", "success", "spl")}
    for start in range(0, indices.size, batch):
        chunk = indices[start:start + batch]
        padded = np.concatenate([chunk, np.full(batch - chunk.size, chunk[0], np.int32)])
        key, sub = jax.random.split(key)
        final, _, recorded = play(jnp.asarray(padded), sub)
        out["actions"].append(np.asarray(recorded["actions"]).T[:chunk.size])
        for name in ("steps", "success", "spl"):
            out[name].append(np.asarray(final[name])[:chunk.size])
    return {k: np.concatenate(v) for k, v in out.items()}


def compare(a: dict, b: dict) -> dict:
    """Episodes of two plays with the same actions step for step, and the first step where each of
    the others differs."""
    if a["actions"].shape != b["actions"].shape:
        raise ValueError(f"actions of shapes {a['actions'].shape} and {b['actions'].shape}: not the same episodes")
    differ = a["actions"] != b["actions"]
    changed = np.flatnonzero(differ.any(axis=1))
    return {"episodes": int(differ.shape[0]), "same": int(differ.shape[0] - changed.size),
            "steps_compared": int(np.sum((a["actions"] >= 0) | (b["actions"] >= 0))),
            "steps_differing": int(differ.sum()),
            "changed": {int(i): int(np.argmax(differ[i])) for i in changed}}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--agent", default="fbe")
    parser.add_argument("--segmenter", default="noisy", choices=("oracle", "noisy"))
    parser.add_argument("--episodes", type=int, default=500, help="the first N episodes of the episode file")
    parser.add_argument("--episode-file", default="docs/results/baselines/val_episodes.npz")
    parser.add_argument("--scenes", default=None, help="a make_scenes.py directory (default: the easy val split, generated)")
    parser.add_argument("--res", default="128x128", help="HxW")
    parser.add_argument("--batch", type=int, default=500)
    parser.add_argument("--max-steps", type=int, default=None, help="steps per episode (default: EnvConfig's)")
    parser.add_argument("--seed", type=int, default=0, help="as eval_objectnav.py's --seed")
    parser.add_argument("--variant", type=parse_variant, action="append", required=True,
                        help="NAME[:KEY=VALUE,...] agent settings to play; repeatable")
    parser.add_argument("--against", default=None, help="a saved NAME.npz to compare every variant with")
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    height, width = (int(v) for v in args.res.lower().split("x"))
    if args.scenes:
        pool, _, cfg, _ = load_pool(args.scenes)
    else:
        cfg = HouseConfig()
        houses, navigation, _ = generate_split("val", cfg=cfg)
        pool = make_pool(houses, cfg, navigation=navigation)
    episodes = load_episodes(args.episode_file, pool)
    env_config = EnvConfig(height=height, width=width, **({} if args.max_steps is None else {"max_steps": args.max_steps}))
    map_config = MapConfig(size=max(map_size_for(cfg, MapConfig().cell_size), MapConfig().size))  # as eval_objectnav.py
    env = MappingWrapper(ObjectNavEnv(pool, episodes, env_config, render_config=RenderConfig(texture_cell=cfg.texture_cell)),
                         make_segmenter(args.segmenter), map_config)
    indices = np.arange(args.episodes, dtype=np.int32)
    os.makedirs(args.out, exist_ok=True)
    plays, report = {}, {}
    against = dict(np.load(args.against)) if args.against else None
    for name, options in args.variant:
        fields = {k[4:]: v for k, v in options.items() if k.startswith("map.")}
        env_v = MappingWrapper(env.env, env.segmenter, dataclasses.replace(map_config, **fields)) if fields else env
        agent = get_agent(args.agent, env_v, **{k: v for k, v in options.items() if not k.startswith("map.")})
        env_v = env_v.with_cloud(agent.reads_cloud)  # as eval_objectnav.py
        plays[name] = play_episodes(env_v, agent, indices, jax.random.PRNGKey(args.seed), min(args.batch, indices.size))
        np.savez(os.path.join(args.out, f"{name}.npz"), **plays[name])
        print(f"{name} ({options}): SR {100 * plays[name]['success'].mean():.1f}, SPL {100 * plays[name]['spl'].mean():.1f}, "
              f"{int(plays[name]['steps'].sum())} agent steps", flush=True)
        pairs = ([(args.variant[0][0], plays[args.variant[0][0]])] if name != args.variant[0][0] else [])
        pairs += [(args.against, against)] if against is not None else []
        for other, play in pairs:
            result = compare(play, plays[name])
            report[f"{name} vs {other}"] = result
            print(f"{name} vs {other}: {result['same']} of {result['episodes']} episodes the same step for step, "
                  f"{result['steps_differing']} of {result['steps_compared']} agent steps differ; first differing step "
                  f"of the others: {result['changed']}", flush=True)
    with open(os.path.join(args.out, "compare.json"), "w") as f:
        json.dump({"args": {k: v for k, v in vars(args).items() if k != "variant"},
                   "variants": {n: o for n, o in args.variant}, "device": jax.devices()[0].device_kind,
                   "report": report}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
