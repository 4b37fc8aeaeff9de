"""Procedural MJX houses, scene pools, splits, navigation ground truth and mesh import.

    from ecl_jax.scenes import HouseConfig, generate_house, generate_split, make_pool
    hard = HouseConfig.preset("hard")                 # ObjectNav-Hard (PRESETS)
"""

from ecl_jax.scenes.build import generate_split
from ecl_jax.scenes.classes import CLASS_NAMES, GOAL_CATEGORIES, OBJECT_CATEGORIES, class_id, class_name
from ecl_jax.scenes.config import PRESETS, HouseConfig
from ecl_jax.scenes.generator import generate_house
from ecl_jax.scenes.house import House
from ecl_jax.scenes.io import load_pool, load_scenes, save_scenes
from ecl_jax.scenes.mjcf import compile_house, house_to_mjcf, layout_of
from ecl_jax.scenes.navigation import navigation_ground_truth
from ecl_jax.scenes.pool import ScenePool, make_pool
from ecl_jax.scenes.splits import scene_seeds

__all__ = [
    "CLASS_NAMES", "GOAL_CATEGORIES", "OBJECT_CATEGORIES", "PRESETS", "House", "HouseConfig", "ScenePool", "class_id",
    "class_name", "compile_house", "generate_house", "generate_split", "house_to_mjcf", "layout_of", "load_pool",
    "load_scenes", "make_pool", "navigation_ground_truth", "save_scenes", "scene_seeds",
]
