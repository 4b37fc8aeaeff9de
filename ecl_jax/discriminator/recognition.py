"""The coarse-to-fine discriminator's pure functions (paper Section III-E), one environment.

* :func:`threshold`: the N_D levels eta = eta_low + b (1 - eta_low) / N_D, b in 0..N_D-1.
* :func:`proposal_points` (Proposal-2D's region in M3D): the valid points of the fused cloud
  whose most probable class is the goal and that lie within ``radius`` m (horizontally) of
  the agent, less those in rejected cells.
* :func:`recognise` (Recog-3D): a proposal point is confirmed at eta when its goal-class
  probability exceeds eta and so do those of at least ``min_agree`` (4) of its ``k`` (8)
  nearest neighbours in the cloud; :func:`level_accepts` answers it for every level at
  once, and :func:`nearest_confirmed` gives the confirmed point nearest the agent.
* Semantic zeroing on rejection: :func:`reject_disc` adds the cells around the agent to a
  rejected mask, :func:`zero_semantics` zeroes the object-class channels of M2D there (the
  obstacle and explored layers stay), :func:`zero_points` the class probabilities of the
  rejected points of M3D (:func:`points_in_cells`); every other cell and point is left as
  it was.
* :func:`decision_reward`: R_D, -10 for rejecting while the privileged geodesic distance to
  the goal object is below d_s, +5 for rejecting beyond it, +15 for success.

Probabilities are M3D's per-class maxima (:func:`ecl_jax.mapping.cloud.fuse`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ecl_jax.mapping import map2d as map2d_lib
from ecl_jax.mapping.cloud import PointCloud
from ecl_jax.mapping.neighbours import knn_brute


def threshold(level, num_levels: int = 14, low: float = 0.5):
    """eta of discrimination action ``level`` (paper Sec. III-E): low + level (1 - low) / N_D."""
    return low + jnp.asarray(level, jnp.float32) * (1.0 - low) / num_levels


def points_in_cells(cloud: PointCloud, cells: jax.Array, map_cfg, pool: int = 1) -> jax.Array:
    """(Q,) bool: the valid points of ``cloud`` whose 2-D cell is set in ``cells`` (S / pool,
    S / pool) bool (the map's cells max-pooled ``pool`` x ``pool``)."""
    rc = map2d_lib.to_cell(cloud.xyz[:, :2], map_cfg) // pool
    inside = jnp.all((rc >= 0) & (rc < cells.shape[0]), axis=-1)
    rc = jnp.clip(rc, 0, cells.shape[0] - 1)
    return cloud.valid & inside & cells[rc[:, 0], rc[:, 1]]


def zero_points(cloud: PointCloud, rejected: jax.Array) -> PointCloud:
    """``cloud`` with the class probabilities of the ``rejected`` (Q,) points set to 0."""
    return cloud.replace(probs=jnp.where(rejected[:, None], 0.0, cloud.probs))


def zero_semantics(m2: map2d_lib.Map2D, rejected: jax.Array, pool: int = 1) -> map2d_lib.Map2D:
    """``m2`` with the object-class channels of the ``rejected`` (S / pool, S / pool) cells
    set to 0 (the obstacle and explored channels kept), in the map's own storage."""
    full = jnp.repeat(jnp.repeat(rejected, pool, axis=0), pool, axis=1)
    return map2d_lib.clear_channels(m2, full, map2d_lib.FIRST_CLASS)


def reject_disc(rejected: jax.Array, agent_xy: jax.Array, radius: float, cell_size: float) -> jax.Array:
    """``rejected`` (R, R) bool with the cells whose centre lies within ``radius`` m of the
    agent (``agent_xy`` (2,) m, map frame centred on the grid) set: the proposal's region."""
    size = rejected.shape[0]
    centre = (jnp.arange(size) - size // 2 + 0.5) * cell_size
    dx, dy = centre[None, :] - agent_xy[0], centre[:, None] - agent_xy[1]
    return rejected | (dx * dx + dy * dy <= radius * radius)


def proposal_points(cloud: PointCloud, goal: jax.Array, agent_xy: jax.Array, radius: float) -> jax.Array:
    """(Q,) bool: the proposal O*'s points, valid, labelled the ``goal`` class (its
    probability the largest, a tie kept) and within ``radius`` m of ``agent_xy`` (2,)."""
    p_goal = jnp.take(cloud.probs, goal.astype(jnp.int32), axis=-1)
    labelled = (p_goal > 0) & (p_goal >= jnp.max(cloud.probs, axis=-1))
    near = jnp.sum((cloud.xyz[:, :2] - agent_xy) ** 2, axis=-1) <= radius * radius
    return cloud.valid & labelled & near


def _query(cloud: PointCloud, candidates: jax.Array, goal: jax.Array, max_points: int, k: int):
    """The ``max_points`` candidate slots of highest goal probability, their neighbours'
    goal probabilities: (slots (M,), used (M,) bool, p (M,), neighbour_p (M, k), neighbour_ok (M, k))."""
    p_goal = jnp.take(cloud.probs, goal.astype(jnp.int32), axis=-1)
    m = min(max_points, p_goal.shape[0])
    score, slots = jax.lax.top_k(jnp.where(candidates, p_goal, -1.0), m)
    used = score >= 0.0
    nb = knn_brute(cloud.xyz, cloud.valid, k=k, query=slots, block=m)
    return slots, used, p_goal[slots], p_goal[nb.index], nb.valid


def recognise(cloud: PointCloud, candidates: jax.Array, goal: jax.Array, eta, k: int = 8, min_agree: int = 4,
              max_points: int = 128) -> jax.Array:
    """Recog-3D: (Q,) bool, the ``candidates`` (Q,) points confirmed at ``eta``: goal
    probability > eta and at least ``min_agree`` of the ``k`` nearest other points > eta.
    At most ``max_points`` candidates are tested (those of highest goal probability)."""
    slots, used, p, nb_p, nb_ok = _query(cloud, candidates, goal, max_points, k)
    agree = jnp.sum(nb_ok & (nb_p > eta), axis=-1) >= min_agree
    ok = used & (p > eta) & agree
    return jnp.zeros(candidates.shape, bool).at[slots].max(ok)


def level_accepts(cloud: PointCloud, candidates: jax.Array, goal: jax.Array, agent_xy: jax.Array, reach: float,
                  num_levels: int = 14, low: float = 0.5, k: int = 8, min_agree: int = 4, max_points: int = 128):
    """Recog-3D at every level: (accept (N_D,) bool: some candidate is confirmed at eta_b
    within ``reach`` m of ``agent_xy``; confirmed share (N_D,) float32 of the tested ones)."""
    slots, used, p, nb_p, nb_ok = _query(cloud, candidates, goal, max_points, k)
    eta = threshold(jnp.arange(num_levels), num_levels, low)[:, None]                     # (N_D, 1)
    agree = jnp.sum(nb_ok[None] & (nb_p[None] > eta[..., None]), axis=-1) >= min_agree    # (N_D, M)
    ok = used[None] & (p[None] > eta) & agree
    near = jnp.sum((cloud.xyz[slots, :2] - agent_xy) ** 2, axis=-1) <= reach * reach
    share = jnp.sum(ok, axis=-1) / jnp.maximum(jnp.sum(used), 1)
    return jnp.any(ok & near[None], axis=-1), share.astype(jnp.float32)


def nearest_confirmed(cloud: PointCloud, confirmed: jax.Array, agent_xy: jax.Array):
    """(xyz (3,) of the confirmed point nearest the agent (horizontally), its distance () m,
    inf when none is confirmed)."""
    d = jnp.where(confirmed, jnp.linalg.norm(cloud.xyz[:, :2] - agent_xy, axis=-1), jnp.inf)
    i = jnp.argmin(d)
    return cloud.xyz[i], d[i]


def decision_reward(rejected: jax.Array, success: jax.Array, goal_distance: jax.Array, d_s: float = 1.0,
                    reject_true: float = -10.0, reject_false: float = 5.0, success_reward: float = 15.0):
    """R_D (paper Sec. III-F): ``reject_true`` for a rejection while the privileged geodesic
    ``goal_distance`` (m) is below ``d_s``, ``reject_false`` beyond it, ``success_reward`` for
    a success, else 0."""
    on_reject = jnp.where(goal_distance < d_s, reject_true, reject_false)
    return (jnp.where(rejected, on_reject, 0.0) + jnp.where(success, success_reward, 0.0)).astype(jnp.float32)
