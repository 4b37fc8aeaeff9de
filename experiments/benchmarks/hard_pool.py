"""How long a pool of hard train houses takes to build and how much device memory it holds.

    python experiments/benchmarks/hard_pool.py --scenes=1000 --workers=16 --json=pool.json
    python experiments/benchmarks/hard_pool.py --scenes=2 --workers=2          # CPU smoke run

Generates the scenes of the train split with HouseConfig.preset(--preset) (--workers
processes build the houses and their navigable grids; the distance fields are solved on the
default device), stacks them with make_pool and prints the seconds of each stage, the
pool's bytes by part (mjx model, geometry, navigation) and the device's bytes in use before and
after (memory_stats, where the device has them).
"""

from __future__ import annotations

import sys
import time

import jax
import numpy as np

from ecl_jax import cli
from ecl_jax.files import write_json


def tree_bytes(tree) -> int:
    return int(sum(np.prod(x.shape) * x.dtype.itemsize for x in jax.tree.leaves(tree) if hasattr(x, "dtype")))


def device_bytes() -> "int | None":
    stats = jax.devices()[0].memory_stats()
    return None if not stats else int(stats.get("bytes_in_use", 0))


def build_parser():
    from ecl_jax.scenes.config import PRESETS

    parser = cli.parser(__doc__)
    parser.add_argument("--scenes", type=cli.positive_int, default=1000, help="train houses in the pool")
    parser.add_argument("--workers", type=cli.positive_int, default=16, help="processes that build the houses")
    parser.add_argument("--preset", default="hard", choices=sorted(PRESETS), help="house preset")
    parser.add_argument("--json", default=None, help="also write the row to this JSON file")
    return parser


def main(argv=None) -> int:
    from ecl_jax.scenes.build import generate_split
    from ecl_jax.scenes.config import HouseConfig
    from ecl_jax.scenes.pool import make_pool

    args = build_parser().parse_args(argv)
    cfg = HouseConfig.preset(args.preset)
    before = device_bytes()
    start = time.perf_counter()
    houses, navigation, timing = generate_split("train", args.scenes, cfg=cfg, progress=False, workers=args.workers)
    generated = time.perf_counter()
    pool = make_pool(houses, cfg, navigation=navigation)
    jax.block_until_ready(pool)
    stacked = time.perf_counter()
    row = {"device": jax.devices()[0].device_kind, "preset": args.preset, "scenes": args.scenes,
           "workers": args.workers, "generate_s": generated - start, "fields_s": timing.get("fields_s"),
           "make_pool_s": stacked - generated, "geom_slots": pool.geometry.num_geoms,
           "model_bytes": tree_bytes(pool.model), "geometry_bytes": tree_bytes(pool.geometry),
           "navigation_bytes": tree_bytes(pool.navigation), "device_bytes_before": before,
           "device_bytes_after": device_bytes()}
    row["pool_bytes"] = row["model_bytes"] + row["geometry_bytes"] + row["navigation_bytes"]
    print(f"{args.scenes} {args.preset} train scenes on {row['device']}: generated in {row['generate_s']:.1f} s with "
          f"{args.workers} workers (fields {row['fields_s'] or 0:.1f} s of it), stacked in {row['make_pool_s']:.1f} s; "
          f"pool {row['pool_bytes'] / 2**30:.2f} GiB (model {row['model_bytes'] / 2**30:.2f}, geometry "
          f"{row['geometry_bytes'] / 2**30:.2f}, navigation {row['navigation_bytes'] / 2**30:.2f}; "
          f"{row['geom_slots']} geom slots)"
          + (f"; device bytes in use {before / 2**30:.2f} -> {row['device_bytes_after'] / 2**30:.2f} GiB"
             if before is not None else ""), flush=True)
    if args.json:
        write_json(cli.output_file(args.json), row)
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
