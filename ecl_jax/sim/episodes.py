"""ObjectNav episodes: deterministic sets per split, savable and loadable.

An episode is a scene of the pool, a start pose on a navigable cell, and a goal
category present in the scene whose success region is reachable and at least
``min_start_distance`` metres (geodesic) away. Sets are drawn from a seed, so the
same pool and seed give the same episodes; a saved set remembers the pool's
fingerprint and refuses to load for another pool.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from ecl_jax.files import atomic_path, read_npz
from ecl_jax.scenes.classes import GOAL_CATEGORIES


EPISODE_KEYS = ("scene", "start", "goal", "optimal_length")


@struct.dataclass
class EpisodeSet:
    """N episodes. ``scene`` (N,) int32; ``start`` (N, 3) float32 (x m, y m, yaw rad);
    ``goal`` (N,) int32 index into ``GOAL_CATEGORIES``; ``optimal_length`` (N,) float32
    metres, the geodesic distance from the start to the goal's success region."""

    scene: jax.Array
    start: jax.Array
    goal: jax.Array
    optimal_length: jax.Array
    pool_fingerprint: str = struct.field(pytree_node=False, default="")

    @property
    def num_episodes(self) -> int:
        return int(self.scene.shape[0])

    def episode(self, index) -> "EpisodeSet":
        return jax.tree.map(lambda x: x[index], self)


def start_reach(bounds: np.ndarray, start: np.ndarray) -> np.ndarray:
    """How far (m) the rectangle ``bounds`` (..., 4) reaches from ``start`` (..., 3) along the axes
    of the start frame: the largest |x| or |y| of its corners there (as ``required_size``)."""
    bounds, start = np.asarray(bounds, np.float64), np.asarray(start, np.float64)
    corners = np.stack([bounds[..., [0, 1]], bounds[..., [2, 1]], bounds[..., [0, 3]], bounds[..., [2, 3]]], -2)
    d = corners - start[..., None, :2]
    c, s = np.cos(start[..., 2])[..., None], np.sin(start[..., 2])[..., None]
    return np.max(np.maximum(np.abs(c * d[..., 0] + s * d[..., 1]), np.abs(-s * d[..., 0] + c * d[..., 1])), -1)


_HEADING_TRIES = 64


def generate_episodes(navigation, num_episodes: int, seed: int, min_start_distance: float = 1.0,
                      max_start_distance: float = 30.0, pool_fingerprint: str = "",
                      max_reach: float = 0.0) -> EpisodeSet:
    """Draws ``num_episodes`` episodes, cycling through the scenes of the pool.

    ``navigation`` is the pool's :class:`~ecl_jax.scenes.pool.SceneNavigation`
    (stacked over scenes). With ``max_reach`` (m) > 0 a start's heading is drawn among those
    from which the scene's outer walls lie within ``max_reach`` along both axes of the start
    frame (:func:`start_reach`), so a start-centred map of side ``2 * max_reach`` holds the scene
    (``HouseConfig.map_reach``); a cell with no such heading among 64 draws is drawn again.
    Deterministic given the arguments.
    """
    if num_episodes < 1:
        raise ValueError(f"num_episodes={num_episodes}: must be >= 1")
    if not 0.0 <= min_start_distance < max_start_distance:
        raise ValueError(f"min_start_distance={min_start_distance}: must be in [0, max_start_distance={max_start_distance})")
    navigable = np.asarray(navigation.navigable)
    distance = np.asarray(navigation.goal_distance)
    origin = np.asarray(navigation.grid_origin)
    cell = float(navigation.cell_size)
    num_scenes = navigable.shape[0]
    rng = np.random.default_rng([seed, 0x0B1E])
    out = {"scene": [], "start": [], "goal": [], "optimal_length": []}
    candidates = []
    for s in range(num_scenes):
        d = distance[s]
        ok = navigable[s][None] & np.isfinite(d) & (d >= min_start_distance) & (d <= max_start_distance)
        candidates.append(np.argwhere(ok))  # rows: (goal, i, j)
    usable = [s for s in range(num_scenes) if len(candidates[s])]
    if not usable:
        raise ValueError(f"no scene has a goal at least {min_start_distance} m from a navigable start")
    bounds = np.asarray(navigation.bounds)
    # Each scene's goals and each goal's start cells, found once (not per episode).
    goals = {s: np.unique(candidates[s][:, 0]) for s in usable}
    goal_cells = {(s, int(g)): candidates[s][candidates[s][:, 0] == g] for s in usable for g in goals[s]}
    for k in range(num_episodes):
        s = usable[k % len(usable)]
        goal = int(rng.choice(goals[s]))
        cells = goal_cells[s, goal]
        while True:
            _, i, j = cells[rng.integers(len(cells))]
            x, y = origin[s, 0] + (j + 0.5) * cell, origin[s, 1] + (i + 0.5) * cell
            if max_reach <= 0:
                yaw = rng.uniform(-np.pi, np.pi)
                break
            yaws = rng.uniform(-np.pi, np.pi, _HEADING_TRIES)
            fits = start_reach(bounds[s], np.stack([np.full_like(yaws, x), np.full_like(yaws, y), yaws], -1)) <= max_reach
            if fits.any():
                yaw = yaws[np.argmax(fits)]
                break
        out["scene"].append(s)
        out["start"].append((x, y, yaw))
        out["goal"].append(goal)
        out["optimal_length"].append(distance[s, goal, i, j])
    return EpisodeSet(scene=jnp.asarray(out["scene"], jnp.int32), start=jnp.asarray(out["start"], jnp.float32),
                      goal=jnp.asarray(out["goal"], jnp.int32),
                      optimal_length=jnp.asarray(out["optimal_length"], jnp.float32),
                      pool_fingerprint=pool_fingerprint)


def episode_statistics(episodes: EpisodeSet, navigation, houses=None, cfg=None) -> dict:
    """How much search an episode set asks for: numpy arrays per episode and a summary.

    ``shortest_path`` (N,) m is ``optimal_length``; ``straight_line`` (N,) m the Euclidean
    distance from the start to the nearest cell of the goal's success region, and ``ratio``
    their quotient (1 where the way is straight). With ``houses`` and their ``cfg`` also
    ``other_room`` (N,) bool: the start's room (:meth:`House.room_regions`) holds no instance
    of the goal category. ``summary`` holds the mean, median and 90th percentile of the
    first three (``shortest_path_mean``, ...) and ``other_room_share``.
    """
    from scipy import ndimage

    from ecl_jax.scenes import navigation as nav_lib

    navigable = np.asarray(navigation.navigable)
    distance = np.asarray(navigation.goal_distance)
    origin = np.asarray(navigation.grid_origin)
    cell = float(navigation.cell_size)
    scene, goal = np.asarray(episodes.scene), np.asarray(episodes.goal)
    start = np.asarray(episodes.start, np.float64)
    j = np.floor((start[:, 0] - origin[scene, 0]) / cell).astype(int)
    i = np.floor((start[:, 1] - origin[scene, 1]) / cell).astype(int)
    straight = np.zeros(len(scene))
    for s, g in sorted(set(zip(scene.tolist(), goal.tolist()))):
        region = navigable[s] & (distance[s, g] == 0)
        edt = ndimage.distance_transform_edt(~region) * cell
        rows = (scene == s) & (goal == g)
        straight[rows] = edt[i[rows], j[rows]]
    shortest = np.asarray(episodes.optimal_length, np.float64)
    out = {"shortest_path": shortest, "straight_line": straight,
           "ratio": shortest / np.maximum(straight, cell)}
    summary = {}
    for name in ("shortest_path", "straight_line", "ratio"):
        values = out[name]
        summary.update({f"{name}_mean": float(values.mean()), f"{name}_median": float(np.median(values)),
                        f"{name}_p90": float(np.percentile(values, 90))})
    if houses is not None:
        other = np.zeros(len(scene), bool)
        for s in np.unique(scene):
            grid, holds = nav_lib.region_grid(houses[s], cfg), nav_lib.goal_regions(houses[s])
            rows = np.nonzero(scene == s)[0]
            room = grid[i[rows], j[rows]]
            other[rows] = (room < 0) | ~holds[goal[rows], np.maximum(room, 0)]
        out["other_room"] = other
        summary["other_room_share"] = float(other.mean())
    out["summary"] = summary
    return out


def save_episodes(path: str, episodes: EpisodeSet) -> None:
    """Writes an episode set as ``.npz`` (with the pool fingerprint), atomically."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with atomic_path(path) as tmp:
        np.savez(tmp, scene=np.asarray(episodes.scene), start=np.asarray(episodes.start),
                 goal=np.asarray(episodes.goal), optimal_length=np.asarray(episodes.optimal_length),
                 pool_fingerprint=np.str_(episodes.pool_fingerprint), goal_categories=np.array(GOAL_CATEGORIES))


def load_episodes(path: str, pool) -> EpisodeSet:
    """Reads an episode set and checks that it belongs to ``pool``."""
    if not os.path.isfile(path):
        raise ValueError(f"episode file {path!r} does not exist")
    arrays = read_npz(path)
    missing = [k for k in EPISODE_KEYS + ("pool_fingerprint",) if k not in arrays]
    if missing:
        raise ValueError(f"episode file {path!r}: has no {missing}; is it an episode set (save_episodes)?")
    arrays = {k: arrays[k] for k in EPISODE_KEYS + ("pool_fingerprint",)}
    fingerprint = str(arrays.pop("pool_fingerprint"))
    if fingerprint != pool.fingerprint:
        raise ValueError(f"episode file {path!r} was made for pool {fingerprint!r}, not this pool {pool.fingerprint!r} "
                         "(other scenes, or the same scenes made again): draw the episodes again for these "
                         "scenes (experiments/analysis/regenerate_episodes.py keeps them when they are unchanged)")
    episodes = EpisodeSet(**{k: jnp.asarray(v) for k, v in arrays.items()}, pool_fingerprint=fingerprint)
    check_episodes(episodes, pool)
    return episodes


def check_episodes(episodes: EpisodeSet, pool) -> None:
    """Raises ``ValueError`` if an episode names a scene outside ``pool``."""
    pool.check_index(np.asarray(episodes.scene))
