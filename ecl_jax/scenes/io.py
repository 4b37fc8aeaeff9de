"""Saving and loading scene pools.

A pool directory holds, per scene ``k``:

* ``scene_<k>.xml``: the compact MJCF, loadable by ``mujoco.MjModel.from_xml_path``
  (labels in ``geom_user`` as (class id, instance id)),
* ``scene_<k>.npz``: the ``House`` arrays and room/door/object tables, plus the
  navigation ground truth (navigable grid, goal distance fields, ...),
* ``scene_<k>.png``: a top-down preview (optional),

and ``pool.json`` with the ``HouseConfig``, split, seeds, layout and per-scene
generation times. Loading rebuilds every array exactly.
"""

from __future__ import annotations

import json
import os
import time
from typing import Iterable

import numpy as np

from ecl_jax.scenes.config import HouseConfig
from ecl_jax.scenes.house import Door, House, ObjectInstance, Room
from ecl_jax.scenes.mjcf import house_to_mjcf, layout_of

FORMAT_VERSION = 1
_HOUSE_ARRAYS = ("geom_type", "geom_size", "geom_pos", "geom_quat", "geom_rgba", "geom_class", "geom_instance")
NAV_KEYS = ("navigable", "goal_distance", "goal_present", "grid_origin", "bounds")


def _scene_name(k: int) -> str:
    return f"scene_{k:04d}"


def house_to_arrays(house: House) -> dict[str, np.ndarray]:
    out = {name: getattr(house, name) for name in _HOUSE_ARRAYS}
    out["rooms"] = np.array([[r.xmin, r.ymin, r.xmax, r.ymax] for r in house.rooms], np.float64).reshape(-1, 4)
    out["room_types"] = np.array([r.room_type for r in house.rooms], dtype=np.str_)
    out["doors"] = np.array([[d.room_a, d.room_b, d.axis, d.line, d.lo, d.hi] for d in house.doors], np.float64).reshape(-1, 6)
    out["objects"] = np.array([[o.instance_id, o.class_id, o.room, o.x, o.y, o.yaw] for o in house.objects], np.float64).reshape(-1, 6)
    out["house_bounds"] = np.asarray(house.bounds, np.float64)
    out["wall_height"] = np.float64(house.wall_height)
    out["seed"] = np.int64(house.seed)
    return out


def house_from_arrays(data) -> House:
    rooms = [Room(*map(float, r), room_type=str(t)) for r, t in zip(data["rooms"], data["room_types"])]
    doors = [Door(int(d[0]), int(d[1]), int(d[2]), float(d[3]), float(d[4]), float(d[5])) for d in data["doors"]]
    objects = [ObjectInstance(int(o[0]), int(o[1]), int(o[2]), float(o[3]), float(o[4]), float(o[5])) for o in data["objects"]]
    return House(**{name: np.asarray(data[name]) for name in _HOUSE_ARRAYS}, rooms=rooms, doors=doors,
                 objects=objects, bounds=tuple(float(b) for b in data["house_bounds"]),
                 wall_height=float(data["wall_height"]), seed=int(data["seed"]))


def save_scenes(directory: str, houses: list[House], navigation: list[dict], cfg: HouseConfig,
                split: str = "custom", extra: "dict | None" = None, previews: bool = True,
                progress: "Iterable | None" = None) -> str:
    """Writes ``houses`` with their navigation ground truth into ``directory``."""
    if len(houses) != len(navigation) or not houses:
        raise ValueError(f"need one navigation dict per house and at least one house, got {len(houses)} houses and {len(navigation)} dicts")
    os.makedirs(directory, exist_ok=True)
    indices = range(len(houses)) if progress is None else progress
    for k in indices:
        name = _scene_name(k)
        with open(os.path.join(directory, name + ".xml"), "w") as f:
            f.write(house_to_mjcf(houses[k]))
        arrays = house_to_arrays(houses[k])
        arrays.update({f"nav_{key}": np.asarray(navigation[k][key]) for key in NAV_KEYS})
        np.savez_compressed(os.path.join(directory, name + ".npz"), **arrays)
        if previews:
            from ecl_jax.scenes.preview import save_preview

            save_preview(os.path.join(directory, name + ".png"), houses[k], cfg,
                         navigation[k]["navigable"], navigation[k]["grid_origin"])
    meta = {
        "format_version": FORMAT_VERSION,
        "split": split,
        "num_scenes": len(houses),
        "seeds": [int(h.seed) for h in houses],
        "house_config": cfg.to_dict(),
        "layout": layout_of(houses),
        "scenes": [_scene_name(k) for k in range(len(houses))],
        "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
        **(extra or {}),
    }
    with open(os.path.join(directory, "pool.json"), "w") as f:
        json.dump(meta, f, indent=1)
    return directory


def load_scenes(directory: str) -> tuple[list[House], list[dict], HouseConfig, dict]:
    """Reads a directory written by :func:`save_scenes`: (houses, navigation, config, meta)."""
    meta_path = os.path.join(directory, "pool.json")
    if not os.path.isfile(meta_path):
        raise ValueError(f"{directory!r} is not a scene directory: {meta_path} is missing (make one with experiments/make_scenes.py)")
    with open(meta_path) as f:
        meta = json.load(f)
    if meta.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{meta_path}: format_version {meta.get('format_version')!r}, this code reads {FORMAT_VERSION}")
    cfg = HouseConfig.from_dict(meta["house_config"])
    houses, navigation = [], []
    for name in meta["scenes"]:
        with np.load(os.path.join(directory, name + ".npz")) as data:
            houses.append(house_from_arrays(data))
            navigation.append({key: np.asarray(data[f"nav_{key}"]) for key in NAV_KEYS})
    return houses, navigation, cfg, meta


def load_pool(directory: str, layout: "dict[str, int] | None" = None):
    """Loads a saved directory straight into a :class:`~ecl_jax.scenes.pool.ScenePool`."""
    from ecl_jax.scenes.pool import make_pool

    houses, navigation, cfg, meta = load_scenes(directory)
    return make_pool(houses, cfg, layout or meta["layout"], navigation), houses, cfg, meta
