"""How much search an episode set asks for: the distribution of its shortest paths, of shortest
path over straight line, and the share of goals outside the start's room.

    python experiments/analysis/episode_stats.py --scenes=scenes/hard_val --episodes=2000 \
        --episode-file=scenes/hard_val/episodes_2000.npz

Loads the episode file if it exists, else draws the set (seed --episode-seed, the scenes'
start distances unless given) and writes it there, so eval_objectnav.py --episode-file
plays the same episodes. The straight line runs from the start to the nearest cell of the
goal's success region (ecl_jax.sim.episodes.episode_statistics).
"""

from __future__ import annotations

import os
import sys

import numpy as np

from ecl_jax import cli
from ecl_jax.files import write_json


def build_parser():
    parser = cli.parser(__doc__)
    parser.add_argument("--scenes", required=True, help="scene directory from make_scenes.py")
    parser.add_argument("--episodes", type=cli.positive_int, default=2000, help="episodes to draw")
    parser.add_argument("--episode-file", default=None, help="load (or, if missing, save) the episode set here")
    parser.add_argument("--episode-seed", type=cli.nonnegative_int, default=0, help="seed the set is drawn from")
    parser.add_argument("--min-start-distance", type=cli.nonnegative_float, default=None,
                        help="least geodesic start-to-goal distance (m; default: the scenes' HouseConfig)")
    parser.add_argument("--max-start-distance", type=cli.nonnegative_float, default=None,
                        help="largest geodesic start-to-goal distance (m; default: the scenes' HouseConfig)")
    parser.add_argument("--json", default=None, help="also write the summary to this JSON file")
    return parser


def main(argv=None) -> int:
    from ecl_jax.scenes.classes import GOAL_CATEGORIES
    from ecl_jax.scenes.io import load_pool
    from ecl_jax.sim.episodes import episode_statistics, generate_episodes, load_episodes, save_episodes

    args = build_parser().parse_args(argv)
    pool, houses, cfg, meta = load_pool(args.scenes)
    if args.episode_file and os.path.exists(args.episode_file):
        episodes = load_episodes(args.episode_file, pool)
    else:
        lo = cfg.min_start_distance if args.min_start_distance is None else args.min_start_distance
        hi = cfg.max_start_distance if args.max_start_distance is None else args.max_start_distance
        episodes = generate_episodes(pool.navigation, args.episodes, args.episode_seed, lo, hi,
                                     pool_fingerprint=pool.fingerprint, max_reach=cfg.map_reach)
        if args.episode_file:
            save_episodes(args.episode_file, episodes)
    stats = episode_statistics(episodes, pool.navigation, houses, cfg)
    s = stats["summary"]
    goals = np.bincount(np.asarray(episodes.goal), minlength=len(GOAL_CATEGORIES))
    print(f"{episodes.num_episodes} episodes in {pool.num_scenes} scenes of {args.scenes} "
          f"({meta.get('preset', 'custom')} preset)")
    print("| | mean | median | p90 |\n|---|---|---|---|")
    for name, label in (("shortest_path", "shortest path (m)"), ("straight_line", "straight line (m)"),
                        ("ratio", "shortest path / straight line")):
        print(f"| {label} | {s[name + '_mean']:.2f} | {s[name + '_median']:.2f} | {s[name + '_p90']:.2f} |")
    print(f"goal outside the start's room: {100 * s['other_room_share']:.1f}% of episodes; shortest path "
          f"{stats['shortest_path'].min():.2f}-{stats['shortest_path'].max():.2f} m; goals "
          + ", ".join(f"{name} {n}" for name, n in zip(GOAL_CATEGORIES, goals)))
    if args.json:
        write_json(cli.output_file(args.json), s)
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
