"""Generates a split of procedural houses and writes them, with previews, to a directory.

    python experiments/make_scenes.py --split=val --num=5 --seed=0 --out=scenes/val
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

from tqdm.auto import tqdm

from ecl_jax.scenes.build import generate_split
from ecl_jax.scenes.classes import GOAL_CATEGORIES
from ecl_jax.scenes.config import HouseConfig
from ecl_jax.scenes.io import save_scenes
from ecl_jax.scenes.splits import SPLIT_IDS


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--split", default="val", choices=sorted(SPLIT_IDS))
    parser.add_argument("--num", type=int, default=None, help="number of scenes (default: 25 train, 5 val, 5 test)")
    parser.add_argument("--seed", type=int, default=0, help="base seed of the split")
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--no-previews", action="store_true", help="skip the top-down PNGs")
    parser.add_argument("--config", default=None,
                        help="JSON object of HouseConfig overrides, e.g. '{\"max_rooms\": 4}'")
    args = parser.parse_args(argv)

    cfg = HouseConfig.from_dict(json.loads(args.config)) if args.config else HouseConfig()
    start = time.perf_counter()
    houses, navigation, timing = generate_split(args.split, args.num, args.seed, cfg)
    save_scenes(args.out, houses, navigation, cfg, split=args.split, previews=not args.no_previews,
                extra={"base_seed": args.seed, "timing": timing},
                progress=tqdm(range(len(houses)), desc="writing", unit="scene"))
    total = time.perf_counter() - start
    per_scene = [a + b for a, b in zip(timing["house_s"], timing["navigation_s"])]
    print(f"wrote {len(houses)} {args.split} scenes to {args.out} in {total:.1f} s "
          f"(generation {statistics.mean(per_scene):.3f} s/scene: house {statistics.mean(timing['house_s']):.3f} s, "
          f"navigation {statistics.mean(timing['navigation_s']):.3f} s)")
    for k, house in enumerate(houses):
        present = [name for name, p in zip(GOAL_CATEGORIES, navigation[k]["goal_present"]) if p]
        print(f"  scene_{k:04d} seed {house.seed}: {len(house.rooms)} rooms, {len(house.objects)} objects, "
              f"{house.num_geoms} geoms, goals {', '.join(present)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
