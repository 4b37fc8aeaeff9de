"""Generates a split of procedural houses and writes them, with previews, to a directory.

    python experiments/make_scenes.py --split=val --num=5 --seed=0 --out=scenes/val
    python experiments/make_scenes.py --preset=hard --split=val --num=20 --out=scenes/hard_val --workers=16

--preset picks a named HouseConfig (easy, the default, or hard: ObjectNav-Hard,
ecl_jax.scenes.config.PRESETS) and --config overrides its fields. The directory keeps
the config and the preset's name (pool.json); what reads it takes the scenes' defaults
from there (eval_objectnav.py: the world-fixed texture and the episodes' start distances).
--workers builds the houses and their navigable grids in that many processes (the
distance fields are then solved in this one, on its default device).
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np
from tqdm.auto import tqdm

from ecl_jax import cli
from ecl_jax.scenes.build import generate_split
from ecl_jax.scenes.classes import GOAL_CATEGORIES, class_id
from ecl_jax.scenes.config import PRESETS, HouseConfig
from ecl_jax.scenes.house import is_opening
from ecl_jax.scenes.io import save_scenes
from ecl_jax.scenes.splits import SPLIT_IDS


def house_summary(house, navigation: dict, cfg: HouseConfig) -> dict:
    """Numbers that say how hard a house is to search: rooms (an L-shaped room counts once),
    L-shaped rooms, floor inside the outer walls (m^2), sides (m), doors (the openings that join
    an L's arms or the hallway's branch aside) and those of the narrowest width, clutter pieces,
    goal instances and goal categories present."""
    regions = house.room_regions()
    arms = np.bincount(regions)
    hallway = {regions[k] for k, room in enumerate(house.rooms) if room.room_type == "corridor"}
    xmin, ymin, xmax, ymax = house.bounds
    goal_ids = {class_id(name) for name in GOAL_CATEGORIES}
    doors = [d for d in house.doors if not is_opening(d, house.rooms[d.room_a], house.rooms[d.room_b])]
    return {"rooms": len(arms), "l_rooms": int(sum(n > 1 for r, n in enumerate(arms) if r not in hallway)),
            "floor_m2": (xmax - xmin) * (ymax - ymin), "long_side_m": max(xmax - xmin, ymax - ymin),
            "short_side_m": min(xmax - xmin, ymax - ymin),
            "doors": len(doors), "narrow_doors": sum(abs(d.width - cfg.door_width[0]) < 1e-6 for d in doors),
            "clutter": sum(o.class_id == class_id("clutter") for o in house.objects),
            "goal_instances": sum(o.class_id in goal_ids for o in house.objects),
            "goal_categories": int(np.sum(navigation["goal_present"])), "geoms": house.num_geoms}



def build_parser():
    parser = cli.parser(__doc__)
    parser.add_argument("--split", default="val", choices=sorted(SPLIT_IDS), help="which split's seeds")
    parser.add_argument("--num", type=cli.positive_int, default=None,
                        help="number of scenes (default: 25 train, 5 val, 5 test)")
    parser.add_argument("--seed", type=cli.nonnegative_int, default=0, help="base seed of the split")
    parser.add_argument("--out", required=True, help="output directory")
    cli.add_overwrite(parser)
    parser.add_argument("--no-previews", action="store_true", help="skip the top-down PNGs")
    parser.add_argument("--preset", default="easy", choices=sorted(PRESETS), help="named HouseConfig (default easy)")
    parser.add_argument("--config", type=cli.json_object, default={},
                        help="JSON object of HouseConfig overrides on the preset, e.g. '{\"max_rooms\": 4}'")
    parser.add_argument("--workers", type=cli.positive_int, default=1, help="processes that build the houses (default 1)")
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    cfg = HouseConfig.preset(args.preset, **args.config)
    cli.output_dir(args.out, args.overwrite)
    start = time.perf_counter()
    houses, navigation, timing = generate_split(args.split, args.num, args.seed, cfg, workers=args.workers)
    generated = time.perf_counter() - start
    save_scenes(args.out, houses, navigation, cfg, split=args.split, previews=not args.no_previews,
                extra={"base_seed": args.seed, "timing": timing, "preset": args.preset},
                progress=tqdm(range(len(houses)), desc="writing", unit="scene"))
    total = time.perf_counter() - start
    per_scene = [a + b for a, b in zip(timing["house_s"], timing["navigation_s"])]
    print(f"wrote {len(houses)} {args.split} scenes ({args.preset} preset) to {args.out} in {total:.1f} s "
          f"(generated in {generated:.1f} s with {args.workers} worker(s); per scene {statistics.mean(per_scene):.3f} s: "
          f"house {statistics.mean(timing['house_s']):.3f} s, navigation {statistics.mean(timing['navigation_s']):.3f} s)")
    summaries = []
    for k, house in enumerate(houses):
        summary = house_summary(house, navigation[k], cfg)
        summaries.append(summary)
        present = [name for name, p in zip(GOAL_CATEGORIES, navigation[k]["goal_present"]) if p]
        print(f"  scene_{k:04d} seed {house.seed}: {summary['rooms']} rooms ({summary['l_rooms']} L-shaped), "
              f"{summary['floor_m2']:.0f} m^2 ({summary['long_side_m']:.1f} x {summary['short_side_m']:.1f} m), "
              f"{summary['doors']} doors ({summary['narrow_doors']} of {cfg.door_width[0]} m), {len(house.objects)} objects "
              f"({summary['clutter']} clutter), {house.num_geoms} geoms, {summary['goal_instances']} goal instances of "
              f"{', '.join(present)}")
    keys = [k for k in summaries[0] if k not in ("short_side_m",)]
    print("mean [min, max] over the scenes: " + "; ".join(
        f"{k} {np.mean([s[k] for s in summaries]):.1f} [{min(s[k] for s in summaries):.4g}, "
        f"{max(s[k] for s in summaries):.4g}]" for k in keys))
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
