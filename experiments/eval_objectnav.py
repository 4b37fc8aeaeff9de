"""Evaluates an agent on ObjectNav episodes: SR, SPL, DTS overall and per category.

    python experiments/eval_objectnav.py --agent=fbe --split=val --episodes=500 --segmenter=oracle --out=out/eval_fbe

Without --scenes, the split is generated with its defaults (5 val scenes of --preset).
Every agent sees the scene through the chosen segmenter and the maps of MappingWrapper, whose
size holds the scenes from every start (48 m for the hard preset, ecl_jax.mapping.map_size_for):
oracle, noisy, persistent (the noisy segmenter's errors kept per object and view), or learned
with --segmenter-checkpoint=<a finetune_recognition.py output> (the fine-tuned detector's
semantic head on the RGB(-D) frame). The scenes' config sets the defaults of --texture-cell,
--min-start-distance and --max-start-distance (the hard preset: 0.5 m texture, starts 3-80 m
from the goal):

    python experiments/make_scenes.py --preset=hard --split=val --num=20 --out=scenes/hard_val --no-previews
    python experiments/eval_objectnav.py --agent=fbe_paper --segmenter=persistent --scenes=scenes/hard_val \
        --episodes=2000 --batch=250 --episode-file=scenes/hard_val/episodes_2000.npz --out=out/hard_fbe_paper_persistent

Writes results.json (the table's numbers, and why the failed
episodes failed: out of steps, STOP in the goal's region without the goal in view, or
STOP outside it), episodes.npz (per-episode metrics), episode_0.gif
(RGB | depth | semantic of the first episode) and trajectories.png (top-down paths
of the first episodes). --episode-ids=50,85 plays only those episodes of the set (to
look again at the failures of a run: its episodes.npz holds each row's episode).
With more than one batch, both files are also written after every batch but the last, with
"partial": true in results.json, so a run killed before its end keeps the episodes it played
(compare.py --common pairs them).
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import sys
import time

import jax
import numpy as np
from tqdm.auto import tqdm

import ecl_jax.agents.modular  # noqa: F401  (registers fbe, random_sample)
import ecl_jax.discriminator.agent  # noqa: F401  (registers ecl)
import ecl_jax.explorer.agent  # noqa: F401  (registers explorer)
from ecl_jax import cli
from ecl_jax.files import atomic_path
from ecl_jax.agents import get_agent, registered_agents
from ecl_jax.mapping import MapConfig, MappingWrapper, map_size_for
from ecl_jax.perception.segmenter import (SEGMENTERS, NoisySegmenterConfig, PersistentSegmenterConfig, make_segmenter,
                                          segmenter_reads)
from ecl_jax.render import RenderConfig
from ecl_jax.scenes.build import generate_split
from ecl_jax.scenes.config import PRESETS, HouseConfig
from ecl_jax.scenes.io import load_pool
from ecl_jax.scenes.pool import make_pool
from ecl_jax.sim.env import PRIVILEGED_OBS, EnvConfig, ObjectNavEnv
from ecl_jax.sim.episodes import generate_episodes, load_episodes, save_episodes
from ecl_jax.sim.evaluate import evaluate
from ecl_jax.sim.metrics import aggregate, failure_breakdown, format_table, to_json
from ecl_jax.sim.video import episode_frames, plot_trajectories, write_video


def parse_option(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` of ``--agent-option``: VALUE as a Python literal (``0.5``, ``True``), else
    the string itself."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"--agent-option={text!r}: expected KEY=VALUE, e.g. approach_shape=square")
    try:
        return key, ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return key, value


def segmenter_config(name: str, text: "str | None"):
    """The config of segmenter ``name`` from a JSON object (None: its default)."""
    if text is None:
        return None
    values = json.loads(text)
    if name == "noisy":
        return NoisySegmenterConfig(**values)
    if name == "persistent":
        return PersistentSegmenterConfig.from_dict(values)
    raise ValueError(f"segmenter {name!r} takes no --segmenter-config here")


def parse_ids(text: str) -> list[int]:
    """'50,85,320' -> [50, 85, 320]: distinct, non-negative episode indices."""
    try:
        ids = [int(part) for part in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated episode indices, e.g. 50,85,320") from None
    if min(ids) < 0 or len(set(ids)) != len(ids):
        raise argparse.ArgumentTypeError(f"{text!r}: episode indices must be distinct and non-negative")
    return ids


def build_parser():
    parser = cli.parser(__doc__)
    parser.add_argument("--agent", default="random", choices=registered_agents(), help="the agent to evaluate")
    parser.add_argument("--agent-option", type=parse_option, action="append", default=[], metavar="KEY=VALUE",
                        help="a setting of the agent, e.g. approach_shape=square or verify_goal_pixels=0 for fbe and "
                             "random_sample (ecl_jax.agents.modular.ModularConfig); repeatable")
    parser.add_argument("--split", default="val", choices=("train", "val", "test"),
                        help="the split to generate when --scenes is not given, and the name in the results")
    parser.add_argument("--scenes", default=None,
                        help="scene directory from make_scenes.py (default: generate the split)")
    parser.add_argument("--preset", default="easy", choices=sorted(PRESETS),
                        help="house preset of a generated split (without --scenes)")
    parser.add_argument("--episodes", type=cli.positive_int, default=50, help="episodes to play (the first N of the set)")
    parser.add_argument("--episode-file", default=None, help="load (or, if missing, save) the episode set here")
    parser.add_argument("--episode-ids", type=parse_ids, default=None, metavar="I,J,...",
                        help="play only these episodes of the set (indices below --episodes)")
    parser.add_argument("--episode-seed", type=cli.nonnegative_int, default=0,
                        help="seed the episode set is drawn from")
    parser.add_argument("--min-start-distance", type=cli.nonnegative_float, default=None,
                        help="least geodesic distance (m) from a start to its goal (default: the scenes' "
                             "HouseConfig.min_start_distance, 1 m for easy)")
    parser.add_argument("--max-start-distance", type=cli.nonnegative_float, default=None,
                        help="largest geodesic distance (m) from a start to its goal (default: the scenes' "
                             "HouseConfig.max_start_distance, 30 m for easy)")
    parser.add_argument("--res", type=cli.resolution, default="128x128", help="camera image HxW in pixels")
    parser.add_argument("--max-steps", type=cli.positive_int, default=500, help="steps before an episode ends")
    parser.add_argument("--batch", type=cli.positive_int, default=64, help="episodes played at once (vmap)")
    parser.add_argument("--seed", type=cli.nonnegative_int, default=0, help="seed of the agents' and segmenter's keys")
    parser.add_argument("--out", required=True, help="output directory")
    cli.add_overwrite(parser)
    parser.add_argument("--segmenter", default="oracle", choices=sorted(SEGMENTERS),
                        help="labels the agent sees: the truth (oracle), noisy, persistent (the noisy segmenter's "
                             "errors kept per object and view) or a fine-tuned detector's (learned)")
    parser.add_argument("--segmenter-checkpoint", default=None, metavar="PATH",
                        help="for --segmenter=learned: a fine-tuning run's output (finetune_recognition.py --out)")
    parser.add_argument("--segmenter-config", default=None, metavar="JSON",
                        help="the segmenter's config fields, e.g. '{\"error_far\": 0.3}' for noisy (NoisySegmenterConfig) "
                             "or '{\"noise\": {\"error_far\": 0.3}, \"sides\": 8}' for persistent")
    parser.add_argument("--plots", type=cli.nonnegative_int, default=4,
                        help="top-down trajectory plots of the first N episodes")
    parser.add_argument("--no-video", action="store_true", help="skip episode_0.gif")
    parser.add_argument("--texture-cell", type=cli.nonnegative_float, default=None,
                        help="side (m) of the world cubes of the albedo texture; 0: flat shading (default: the "
                             "scenes' HouseConfig.texture_cell, 0 for easy as in every easy-split figure, 0.5 for hard)")
    parser.add_argument("--texture-contrast", type=cli.nonnegative_float, default=0.4,
                        help="texture factors lie in [1 - contrast, 1]")
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.episode_ids and max(args.episode_ids) >= args.episodes:
        parser.error(f"--episode-ids: {max(args.episode_ids)} is not below --episodes={args.episodes}")
    if (args.segmenter == "learned") != (args.segmenter_checkpoint is not None):
        parser.error("--segmenter-checkpoint goes with --segmenter=learned, and only with it")
    try:
        segment = make_segmenter(args.segmenter, segmenter_config(args.segmenter, args.segmenter_config),
                                 checkpoint=args.segmenter_checkpoint)
    except (ValueError, TypeError) as err:
        parser.error(f"--segmenter={args.segmenter}: {err}")
    cli.output_dir(args.out, args.overwrite)
    preset = args.preset
    if args.scenes:
        pool, houses, cfg, meta = load_pool(args.scenes)
        preset = meta.get("preset", "custom")
    else:
        cfg = HouseConfig.preset(args.preset)
        houses, navigation, _ = generate_split(args.split, cfg=cfg)
        pool = make_pool(houses, cfg, navigation=navigation)
    texture_cell = cfg.texture_cell if args.texture_cell is None else args.texture_cell
    min_start = cfg.min_start_distance if args.min_start_distance is None else args.min_start_distance
    max_start = cfg.max_start_distance if args.max_start_distance is None else args.max_start_distance
    try:
        render_config = RenderConfig(texture_cell=texture_cell, texture_contrast=args.texture_contrast)
    except ValueError as err:
        parser.error(str(err))
    if args.episode_file and os.path.exists(args.episode_file):
        episodes = load_episodes(args.episode_file, pool)
    else:
        episodes = generate_episodes(pool.navigation, args.episodes, args.episode_seed, min_start, max_start,
                                     pool_fingerprint=pool.fingerprint, max_reach=cfg.map_reach)
        if args.episode_file:
            save_episodes(args.episode_file, episodes)
    if args.episodes > episodes.num_episodes:
        raise ValueError(f"--episodes={args.episodes}: the episode set holds only {episodes.num_episodes}")
    indices = np.asarray(args.episode_ids if args.episode_ids else np.arange(args.episodes), np.int32)
    privileged = any(name in PRIVILEGED_OBS for name in segmenter_reads(segment))
    env_config = EnvConfig(height=args.res[0], width=args.res[1], max_steps=args.max_steps, privileged_obs=privileged)
    map_config = MapConfig(size=max(map_size_for(cfg, MapConfig().cell_size), MapConfig().size))
    env = MappingWrapper(ObjectNavEnv(pool, episodes, env_config, render_config=render_config), segment, map_config)
    agent_options = dict(args.agent_option)
    try:
        agent = get_agent(args.agent, env, **agent_options)
    except TypeError as err:                      # an option the agent does not take
        parser.error(f"--agent-option for --agent={args.agent}: {err}")
    env = env.with_cloud(agent.reads_cloud)       # M3D's work skipped for an agent that reads no 3-D map
    start, timings, device = time.perf_counter(), {}, jax.devices()[0].device_kind
    batch_size = min(args.batch, indices.size)
    title = (f"{args.agent} agent, {args.segmenter} segmenter, {args.split} split, {indices.size} episodes, "
             f"{args.res[0]}x{args.res[1]}, {pool.num_scenes} scenes ({preset} preset)")

    def write_run(played: np.ndarray, per_episode: dict, partial: bool):
        """results.json and episodes.npz of the episodes ``played`` so far (``partial``: more were asked
        for); returns their (results, failures)."""
        goals = np.asarray(episodes.goal)[played]
        results = aggregate(per_episode, goals)
        failures = failure_breakdown(per_episode, goals, args.max_steps, env.unwrapped.region_tolerance)
        to_json(results, os.path.join(args.out, "results.json"), agent=args.agent, segmenter=args.segmenter,
                segmenter_checkpoint=args.segmenter_checkpoint, split=args.split, preset=preset,
                episodes=int(played.size), partial=partial, episodes_asked=int(indices.size),
                episode_ids=args.episode_ids, resolution=list(args.res), seconds=time.perf_counter() - start,
                pool=pool.fingerprint, texture_cell=texture_cell, texture_contrast=args.texture_contrast,
                max_steps=args.max_steps, min_start_distance=min_start, max_start_distance=max_start,
                map_size=map_config.size, agent_options=agent_options, agent_settings=dict(agent.settings),
                failures=failures, timings=timings,
                segmenter_config=json.loads(args.segmenter_config) if args.segmenter_config else None,
                device=device)
        with atomic_path(os.path.join(args.out, "episodes.npz")) as tmp:
            np.savez(tmp, episode=played, goal=goals, **per_episode)
        return results, failures

    def save_so_far(played, per_episode):  # every batch but the last: a run cut off keeps what it played
        if played.size < indices.size:
            write_run(played, per_episode, partial=True)

    per_episode, frames = evaluate(env, agent, indices, jax.random.PRNGKey(args.seed), batch_size=batch_size,
                                   record_first=not args.no_video or args.plots > 0,
                                   progress=lambda chunks: tqdm(chunks, desc=f"{args.agent} on {args.split}", unit="batch"),
                                   timings=timings, on_batch=save_so_far)
    seconds = time.perf_counter() - start
    results, failures = write_run(indices, per_episode, partial=False)
    print(format_table(results, title, failures))
    if frames is not None and not args.no_video:
        done0 = frames["done"][:, 0]
        steps = int(np.argmax(done0)) + 1 if done0.any() else len(done0)
        steps = min(steps, 150)
        video = episode_frames(frames["rgb"][:steps], frames["depth"][:steps], frames["semantic"][:steps])
        with atomic_path(os.path.join(args.out, "episode_0.gif")) as tmp:
            write_video(tmp, video)
    if frames is not None and args.plots > 0:
        with atomic_path(os.path.join(args.out, "trajectories.png")) as tmp:
            plot_trajectories(tmp, houses, cfg, pool, episodes, frames, per_episode,
                              min(args.plots, frames["xy"].shape[1]), indices=indices)
    print(f"wrote {args.out}/results.json ({seconds:.1f} s on {device}: compile "
          f"{timings['compile_s']:.1f} s, play {timings['play_s']:.1f} s, {timings['episodes_per_s']:.1f} episodes/s, "
          f"{timings['agent_steps_per_s']:.0f} agent steps/s)")
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
