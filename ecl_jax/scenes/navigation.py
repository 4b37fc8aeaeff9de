"""Navigation ground truth of a house: navigable grid, main component, and the
geodesic distance field to each goal category's success region.

Footprints: every geom whose vertical extent overlaps the agent's height band
``[0.02, agent_height]`` blocks its 2-D footprint: a circle for upright round
primitives, otherwise the rectangle that bounds it in its own yaw frame (exact
for boxes, conservative for the rest). A cell is *navigable* when its centre is
farther than ``agent_radius`` from every footprint and inside the outer walls;
the scene's navigable set is the largest 4-connected component of those cells.

A goal category's *success region* is the set of navigable cells within
``success_radius`` (2-D Euclidean distance to the footprint) of an instance of
that category; ``goal_distance`` is the geodesic distance to it on the grid.
These fields are privileged information: for metrics and shaped rewards only.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from scipy import ndimage

from ecl_jax.geodesic import geodesic_distance
from ecl_jax.scenes.classes import GOAL_CATEGORIES, class_id
from ecl_jax.scenes.config import HouseConfig
from ecl_jax.scenes.house import GEOM_TYPES, House, quat_to_mat

_ROUND_TYPES = {GEOM_TYPES["sphere"], GEOM_TYPES["capsule"], GEOM_TYPES["cylinder"], GEOM_TYPES["ellipsoid"]}
_BAND_LOW = 0.02


@dataclasses.dataclass(frozen=True)
class Footprint:
    """A 2-D obstacle: ``kind`` 'circle' (radius ``half[0]``) or 'rect' (half-extents, yaw)."""

    kind: str
    x: float
    y: float
    half: tuple[float, float]
    yaw: float
    geom: int


def local_half_extents(type_code: int, size: np.ndarray) -> np.ndarray:
    """Half-extents (3,) of a geom's bounding box in its own frame, metres."""
    if type_code == GEOM_TYPES["box"] or type_code == GEOM_TYPES["ellipsoid"]:
        return np.asarray(size, np.float64)
    if type_code == GEOM_TYPES["sphere"]:
        return np.full(3, size[0])
    if type_code == GEOM_TYPES["capsule"]:
        return np.array([size[0], size[0], size[1] + size[0]])
    if type_code == GEOM_TYPES["cylinder"]:
        return np.array([size[0], size[0], size[1]])
    raise ValueError(f"no footprint for geom type {type_code}")


def geom_footprints(house: House, agent_height: float) -> list[Footprint]:
    """Footprints of the geoms that can block an agent of height ``agent_height``."""
    out = []
    for g in range(house.num_geoms):
        code = int(house.geom_type[g])
        if code == GEOM_TYPES["plane"]:
            continue
        rot = quat_to_mat(house.geom_quat[g])
        half = local_half_extents(code, house.geom_size[g])
        z_half = float(np.abs(rot[2]) @ half)
        z = float(house.geom_pos[g, 2])
        if z + z_half < _BAND_LOW or z - z_half > agent_height:
            continue
        x, y = float(house.geom_pos[g, 0]), float(house.geom_pos[g, 1])
        upright = abs(rot[2, 2]) > 1 - 1e-6
        if code in _ROUND_TYPES and upright and abs(half[0] - half[1]) < 1e-9:
            out.append(Footprint("circle", x, y, (float(half[0]), float(half[0])), 0.0, g))
            continue
        # Yaw frame from whichever local axis is most horizontal.
        axis = rot[:, 0] if abs(rot[2, 0]) < 0.9 else rot[:, 1]
        yaw = float(np.arctan2(axis[1], axis[0]))
        c, s = np.cos(yaw), np.sin(yaw)
        in_yaw = np.array([[c, s, 0.0], [-s, c, 0.0]]) @ rot
        hx, hy = np.abs(in_yaw) @ half
        out.append(Footprint("rect", x, y, (float(hx), float(hy)), yaw, g))
    return out


def footprint_distance(fp: Footprint, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """2-D distance (metres) from points to a footprint, 0 inside (negative inside rects)."""
    dx, dy = px - fp.x, py - fp.y
    if fp.kind == "circle":
        return np.hypot(dx, dy) - fp.half[0]
    c, s = np.cos(fp.yaw), np.sin(fp.yaw)
    lx, ly = np.abs(c * dx + s * dy) - fp.half[0], np.abs(-s * dx + c * dy) - fp.half[1]
    outside = np.hypot(np.maximum(lx, 0), np.maximum(ly, 0))
    return outside + np.minimum(np.maximum(lx, ly), 0)


def grid_origin(house: House, cfg: HouseConfig) -> np.ndarray:
    """World xy (2,) of the lower-left corner of cell [0, 0]."""
    return np.array([house.bounds[0] - cfg.grid_margin, house.bounds[1] - cfg.grid_margin])


def cell_centers(house: House, cfg: HouseConfig) -> tuple[np.ndarray, np.ndarray]:
    """World x (W,) and y (H,) of the cell centres."""
    h, w = cfg.grid_shape
    ox, oy = grid_origin(house, cfg)
    return ox + (np.arange(w) + 0.5) * cfg.cell_size, oy + (np.arange(h) + 0.5) * cfg.cell_size


def _distance_field(footprints: list[Footprint], xs, ys, cutoff: float) -> np.ndarray:
    """Min distance from every cell centre to the footprints, capped at ``cutoff``."""
    field = np.full((ys.size, xs.size), cutoff)
    cs = xs[1] - xs[0] if xs.size > 1 else 1.0
    for fp in footprints:
        reach = max(fp.half) * (np.sqrt(2) if fp.kind == "rect" else 1.0) + cutoff
        j0, j1 = np.searchsorted(xs, [fp.x - reach - cs, fp.x + reach + cs])
        i0, i1 = np.searchsorted(ys, [fp.y - reach - cs, fp.y + reach + cs])
        if j0 >= j1 or i0 >= i1:
            continue
        gx, gy = np.meshgrid(xs[j0:j1], ys[i0:i1])
        np.minimum(field[i0:i1, j0:j1], footprint_distance(fp, gx, gy), out=field[i0:i1, j0:j1])
    return field


def free_cells(house: House, cfg: HouseConfig) -> np.ndarray:
    """(H, W) bool: the agent's centre fits there (before the component filter)."""
    xs, ys = cell_centers(house, cfg)
    if house.bounds[2] - house.bounds[0] > cfg.max_extent + 1e-6 or house.bounds[3] - house.bounds[1] > cfg.max_extent + 1e-6:
        raise ValueError(
            f"house {house.seed} spans {house.bounds}, more than HouseConfig.max_extent={cfg.max_extent} m")
    clearance = _distance_field(geom_footprints(house, cfg.agent_height), xs, ys, cutoff=1.0)
    inside = ((xs[None, :] > house.bounds[0]) & (xs[None, :] < house.bounds[2])
              & (ys[:, None] > house.bounds[1]) & (ys[:, None] < house.bounds[3]))
    return inside & (clearance > cfg.agent_radius)


def main_component(free: np.ndarray) -> np.ndarray:
    """The largest 4-connected component of ``free`` (H, W) bool."""
    labels, n = ndimage.label(free)
    if n == 0:
        return np.zeros_like(free)
    sizes = np.bincount(labels.ravel())[1:]
    return labels == (1 + int(np.argmax(sizes)))


def room_masks(house: House, cfg: HouseConfig) -> list[np.ndarray]:
    """(H, W) bool per room: cell centres inside the room's wall centre lines."""
    xs, ys = cell_centers(house, cfg)
    return [((xs[None, :] > r.xmin) & (xs[None, :] < r.xmax) & (ys[:, None] > r.ymin) & (ys[:, None] < r.ymax))
            for r in house.rooms]


def region_grid(house: House, cfg: HouseConfig) -> np.ndarray:
    """(H, W) int16: the room (:meth:`House.room_regions`) of every cell centre, -1 in none
    (on a wall line, or outside)."""
    regions = house.room_regions()
    grid = np.full(cfg.grid_shape, -1, np.int16)
    for mask, region in zip(room_masks(house, cfg), regions):
        grid[mask] = region
    return grid


def goal_regions(house: House) -> np.ndarray:
    """(NUM_GOAL_CATEGORIES, R) bool: room ``r`` (:meth:`House.room_regions`) holds an
    instance of goal category ``g``."""
    regions = house.room_regions()
    out = np.zeros((len(GOAL_CATEGORIES), max(regions, default=-1) + 1), bool)
    goal_of = {class_id(name): k for k, name in enumerate(GOAL_CATEGORIES)}
    for obj in house.objects:
        if obj.class_id in goal_of:
            out[goal_of[obj.class_id], regions[obj.room]] = True
    return out


def rooms_connected(house: House, cfg: HouseConfig) -> bool:
    """True when every room has navigable cells in one connected component."""
    component = main_component(free_cells(house, cfg))
    return all(np.any(component & mask) for mask in room_masks(house, cfg))


def success_regions(house: House, cfg: HouseConfig, navigable: np.ndarray) -> np.ndarray:
    """(NUM_GOAL_CATEGORIES, H, W) bool success region per goal category."""
    xs, ys = cell_centers(house, cfg)
    footprints = geom_footprints(house, agent_height=10.0)  # any height: a tv on a stand counts
    out = np.zeros((len(GOAL_CATEGORIES),) + navigable.shape, bool)
    for k, name in enumerate(GOAL_CATEGORIES):
        cid = class_id(name)
        fps = [fp for fp in footprints if house.geom_class[fp.geom] == cid]
        if not fps:
            continue
        near = _distance_field(fps, xs, ys, cutoff=cfg.success_radius + 1.0) <= cfg.success_radius
        out[k] = near & navigable
    return out


@jax.jit
def _goal_fields(navigable, regions):
    return jax.vmap(lambda src: geodesic_distance(navigable, src))(regions)


def navigation_inputs(house: House, cfg: HouseConfig) -> tuple[np.ndarray, np.ndarray]:
    """The host-side part of :func:`navigation_ground_truth` (numpy and scipy only, so it runs
    in a process pool): ``navigable`` (H, W) bool and the success regions (6, H, W) bool."""
    navigable = main_component(free_cells(house, cfg))
    return navigable, success_regions(house, cfg, navigable)


def navigation_ground_truth(house: House, cfg: HouseConfig,
                            inputs: "tuple[np.ndarray, np.ndarray] | None" = None) -> dict[str, np.ndarray]:
    """Arrays for :class:`ecl_jax.scenes.pool.SceneNavigation` (numpy).

    Returns ``navigable`` (H, W) bool, ``goal_distance`` (6, H, W) float32 metres
    (inf where unreachable), ``goal_present`` (6,) bool (a reachable success region
    exists), ``grid_origin`` (2,) and ``bounds`` (4,) float32. ``inputs``: what
    :func:`navigation_inputs` returned for this house, when computed elsewhere; the
    distance fields are solved here, on the default device.
    """
    navigable, regions = navigation_inputs(house, cfg) if inputs is None else inputs
    goal_distance = np.asarray(_goal_fields(jnp.asarray(navigable), jnp.asarray(regions)), np.float32)
    return {
        "navigable": navigable,
        "goal_distance": goal_distance,
        "goal_present": regions.reshape(len(GOAL_CATEGORIES), -1).any(axis=1),
        "grid_origin": grid_origin(house, cfg).astype(np.float32),
        "bounds": np.asarray(house.bounds, np.float32),
    }
