"""Generating a split: houses plus navigation ground truth, with timings."""

from __future__ import annotations

import time

from tqdm.auto import tqdm

from ecl_jax.scenes.config import HouseConfig
from ecl_jax.scenes.generator import generate_house
from ecl_jax.scenes.navigation import navigation_ground_truth
from ecl_jax.scenes.splits import scene_seeds


def generate_split(split: str, num: "int | None" = None, base_seed: int = 0,
                   cfg: "HouseConfig | None" = None, progress: bool = True):
    """Generates the scenes of ``split``: (houses, navigation dicts, timing dict).

    Timing holds ``house_s`` and ``navigation_s``: per-scene seconds for the
    geometry and for the navigation ground truth.
    """
    cfg = cfg or HouseConfig()
    houses, navigation, house_s, nav_s = [], [], [], []
    for seed in tqdm(scene_seeds(split, num, base_seed), desc=f"{split} scenes", disable=not progress, unit="scene"):
        t0 = time.perf_counter()
        house = generate_house(seed, cfg)
        t1 = time.perf_counter()
        navigation.append(navigation_ground_truth(house, cfg))
        t2 = time.perf_counter()
        houses.append(house)
        house_s.append(t1 - t0)
        nav_s.append(t2 - t1)
    return houses, navigation, {"house_s": house_s, "navigation_s": nav_s}
