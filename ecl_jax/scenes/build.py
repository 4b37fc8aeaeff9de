"""Generating a split: houses plus navigation ground truth, with timings."""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
import time

from tqdm.auto import tqdm

from ecl_jax.scenes.config import HouseConfig
from ecl_jax.scenes.generator import generate_house
from ecl_jax.scenes.navigation import navigation_ground_truth, navigation_inputs
from ecl_jax.scenes.splits import scene_seeds


def _house_and_inputs(seed: int, cfg: HouseConfig):
    """One scene's host-side work, in a worker process: (house, navigation inputs, seconds)."""
    t0 = time.perf_counter()
    house = generate_house(seed, cfg)
    t1 = time.perf_counter()
    inputs = navigation_inputs(house, cfg)
    return house, inputs, t1 - t0, time.perf_counter() - t1


def generate_split(split: str, num: "int | None" = None, base_seed: int = 0,
                   cfg: "HouseConfig | None" = None, progress: bool = True, workers: int = 1):
    """Generates the scenes of ``split``: (houses, navigation dicts, timing dict).

    Timing holds ``house_s`` and ``navigation_s``: per-scene seconds for the
    geometry and for the navigation ground truth (with ``workers``, the host-side part
    of it in its worker; the distance fields, solved here, are in ``fields_s``, the
    whole split's seconds). ``workers`` > 1 builds the houses and their navigable grids
    in that many processes (numpy and scipy only); the results do not depend on it.
    """
    cfg = cfg or HouseConfig()
    seeds = scene_seeds(split, num, base_seed)
    houses, navigation, house_s, nav_s = [], [], [], []
    bar = lambda items: tqdm(items, desc=f"{split} scenes", disable=not progress, unit="scene", total=len(seeds))
    if workers > 1:
        # Spawned, not forked: the parent may hold an initialised JAX runtime. The workers
        # never use a device, so they start with JAX on the CPU (the parent's JAX read its
        # platform when it was imported).
        saved = os.environ.get("JAX_PLATFORMS")
        os.environ["JAX_PLATFORMS"] = "cpu"
        try:
            context = multiprocessing.get_context("spawn")
            with concurrent.futures.ProcessPoolExecutor(workers, mp_context=context) as executor:
                done = list(bar(executor.map(_house_and_inputs, seeds, [cfg] * len(seeds), chunksize=2)))
        finally:
            if saved is None:
                os.environ.pop("JAX_PLATFORMS")
            else:
                os.environ["JAX_PLATFORMS"] = saved
        start = time.perf_counter()
        for house, inputs, hs, ns in done:
            navigation.append(navigation_ground_truth(house, cfg, inputs))
            houses.append(house)
            house_s.append(hs)
            nav_s.append(ns)
        return houses, navigation, {"house_s": house_s, "navigation_s": nav_s,
                                    "fields_s": time.perf_counter() - start}
    for seed in bar(seeds):
        t0 = time.perf_counter()
        house = generate_house(seed, cfg)
        t1 = time.perf_counter()
        navigation.append(navigation_ground_truth(house, cfg))
        t2 = time.perf_counter()
        houses.append(house)
        house_s.append(t1 - t0)
        nav_s.append(t2 - t1)
    return houses, navigation, {"house_s": house_s, "navigation_s": nav_s}
