"""Frontiers on the agent's 2-D map and the explorer's goal-selection rules.

All functions take plain arrays on the planning grid (square cells of
``cell_size`` metres) so the non-learned baselines and the learned explorer share
them unchanged:

* ``free`` (H, W) bool: explored and not obstacle (the agent may plan through it);
* ``explored`` (H, W) bool;
* ``distance`` (H, W) float32: geodesic distance in metres from the agent
  (:func:`ecl_jax.geodesic.geodesic_distance`), ``inf`` where unreachable.

A *frontier cell* is a free cell with an unexplored 4-neighbour. Frontier cells
are clustered on a fixed grid of ``block`` x ``block`` cells (fixed shapes under
``jit``): each block holding frontier cells is one cluster, represented by its
frontier cell nearest (geodesically) to the agent. Information gain U(f) counts
the unexplored cells within ``gain_radius`` of that cell per axis (a square window,
:func:`box_sum`), in square metres; given ``navigable`` only the unexplored cells that
may be walked (no mapped obstacle within the agent's radius), as the paper's U counts
unexplored *navigable* cells.
Score(f) = U(f) - alpha d_g(p, f) (paper Section III-D). Local mode keeps the
best N_E clusters with d_thre < d_g < d_max / 2, d_max the geodesic distance of the
farthest frontier (so only the closer half of the frontiers qualifies), masking the
rest (Eq. 6 masks their logits); with none valid, global mode offers N_E compass guides
instead. The Table VII ablations turn either kind of goal off (Guid-F: no frontier
candidates, Guid-G: no compass guides).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct


def any_4_neighbour(mask: jax.Array) -> jax.Array:
    """(H, W) bool: cells with at least one 4-neighbour in ``mask`` (nothing beyond the edge)."""
    pad = jnp.pad(mask, 1, constant_values=False)
    return pad[:-2, 1:-1] | pad[2:, 1:-1] | pad[1:-1, :-2] | pad[1:-1, 2:]


def frontier_cells(free: jax.Array, explored: jax.Array) -> jax.Array:
    """(H, W) bool: free cells with at least one unexplored 4-neighbour."""
    return free & any_4_neighbour(~explored)


_SHIFTED_SIDE = 17  # boxes up to this side are summed by shifted adds, larger ones from prefix sums


def _line_sums(x: jax.Array, radius: int, axis: int) -> jax.Array:
    """Sums of ``x`` over the 2 r + 1 cells around each along ``axis`` (nothing beyond the edge)."""
    n = x.shape[axis]
    pad = [(0, 0)] * x.ndim
    pad[axis] = (radius, radius)
    x = jnp.pad(x, pad)
    return sum(jax.lax.slice_in_dim(x, d, d + n, axis=axis) for d in range(2 * radius + 1))


def box_sum(mask: jax.Array, radius: int) -> jax.Array:
    """(H, W): number of true cells of ``mask`` in the (2r+1)^2 square around each cell.

    Small boxes (side up to 17) by shifted adds along each axis, larger ones as differences of a
    2-D prefix sum read by shifted slices; counts of whole cells in float32, exact either way."""
    x = mask.astype(jnp.float32)
    if 2 * radius + 1 <= _SHIFTED_SIDE:
        return _line_sums(_line_sums(x, radius, 0), radius, 1)
    h, w = mask.shape
    # The prefix sum with a zero row and column in front, its last row and column repeated r
    # times beyond (the clipped ends of the box) and its first r times before: c[i] is the sum
    # of the rows above i - r.
    c = jnp.pad(jnp.cumsum(jnp.cumsum(x, 0), 1), ((1, 0), (1, 0)))
    c = jnp.pad(c, radius, mode="edge")
    hi, lo = slice(2 * radius + 1, 2 * radius + 1 + h), slice(0, h)
    right, left = slice(2 * radius + 1, 2 * radius + 1 + w), slice(0, w)
    return c[hi, right] - c[lo, right] - c[hi, left] + c[lo, left]


def disc_any(mask: jax.Array, radius: int) -> jax.Array:
    """(H, W) bool: whether a true cell of ``mask`` lies within ``radius`` cells of each cell
    (Euclidean distance between cell centres), i.e. ``mask`` dilated by a disc. Built as the
    union over row offsets dy of row-wise runs of half-width floor(sqrt(r^2 - dy^2)), from one
    prefix sum along the rows, read by shifted slices."""
    h, w = mask.shape
    # Row prefix sums, with ``radius`` empty rows above and below so every offset is a slice, and
    # ``radius`` columns of each end repeated beyond it (the runs clipped at the edges).
    c = jnp.pad(jnp.cumsum(mask.astype(jnp.float32), 1), ((radius, radius), (1, 0)))
    c = jnp.pad(c, ((0, 0), (radius, radius)), mode="edge")
    out = jnp.zeros((h, w), bool)
    for dy in range(-radius, radius + 1):
        half = math.isqrt(radius * radius - dy * dy)
        rows = c[radius + dy:radius + dy + h]                    # row i + dy for each row i
        run = rows[:, radius + half + 1:radius + half + 1 + w] - rows[:, radius - half:radius - half + w]
        out = out | (run > 0.5)
    return out


@struct.dataclass
class Frontiers:
    """Frontier clusters, one slot per block (N = (H / block) * (W / block)).

    ``cell`` (N, 2) int32 row/column of the representative cell; ``valid`` (N,)
    bool; ``distance`` (N,) metres (geodesic from the agent); ``gain`` (N,) square
    metres of unexplored area within ``gain_radius`` per axis; ``score`` (N,).
    """

    cell: jax.Array
    valid: jax.Array
    distance: jax.Array
    gain: jax.Array
    score: jax.Array


def cluster_frontiers(free, explored, distance, cell_size: float, block: int = 16, gain_radius: float = 2.0,
                      alpha: float = 0.2, navigable: "jax.Array | None" = None) -> Frontiers:
    """Clusters frontier cells per block and scores them (see module docstring).
    ``navigable`` (H, W) bool: the cells U(f) may count (None: every unexplored cell)."""
    h, w = free.shape
    if h % block or w % block:
        raise ValueError(f"block={block}: the planning grid {h}x{w} must be a multiple of it")
    frontier = frontier_cells(free, explored) & jnp.isfinite(distance)
    gain_cells = ~explored if navigable is None else ~explored & navigable
    unexplored_area = box_sum(gain_cells, int(round(gain_radius / cell_size))) * cell_size**2
    nb_i, nb_j = h // block, w // block
    d = jnp.where(frontier, distance, jnp.inf).reshape(nb_i, block, nb_j, block).transpose(0, 2, 1, 3)
    d = d.reshape(nb_i * nb_j, block * block)
    best = jnp.argmin(d, axis=1)
    best_d = jnp.min(d, axis=1)
    bi, bj = jnp.divmod(jnp.arange(nb_i * nb_j), nb_j)
    ci, cj = jnp.divmod(best, block)
    cell = jnp.stack([bi * block + ci, bj * block + cj], axis=-1).astype(jnp.int32)
    valid = jnp.isfinite(best_d)
    gain = jnp.where(valid, unexplored_area[cell[:, 0], cell[:, 1]], 0.0)
    score = jnp.where(valid, gain - alpha * best_d, -jnp.inf)
    return Frontiers(cell=cell, valid=valid, distance=jnp.where(valid, best_d, jnp.inf), gain=gain, score=score)


@struct.dataclass
class ExplorerChoices:
    """The explorer's N_E candidate goals. ``cell`` (N_E, 2) int32; ``mask`` (N_E,) bool
    (invalid actions to be masked, Eq. 6); ``global_mode`` () bool: compass guides;
    ``score`` (N_E,) float32 each slot's Score(f) = U(f) - alpha d_g, -inf where the slot
    holds no frontier (masked, or a compass guide)."""

    cell: jax.Array
    mask: jax.Array
    global_mode: jax.Array
    score: jax.Array


def select_goals(frontiers: Frontiers, agent_cell: jax.Array, grid_shape, cell_size: float, num_goals: int = 4,
                 d_thre: float = 2.0, d_max: "float | None" = None, guide_distance: "float | None" = None,
                 use_frontiers: bool = True, use_guides: bool = True) -> ExplorerChoices:
    """The paper's selection rule: best ``num_goals`` frontiers with d_thre < d_g < d_max / 2.

    ``d_max`` defaults to the geodesic distance of the farthest valid frontier (the paper's
    d_g^max), so only the closer half of the frontiers qualifies; a number fixes it. With
    fewer qualifying frontiers the remaining slots are masked; with none, global mode
    returns ``num_goals`` compass guides (+x, +y, -x, -y of the map frame for four) at
    ``guide_distance`` m (default: half the grid's side), clipped to the grid, all valid.

    Table VII's switches: ``use_frontiers=False`` (no Guid-F) always gives the guides;
    ``use_guides=False`` (no Guid-G) replaces them, when no frontier qualifies, by the
    best ``num_goals`` of all valid frontiers whatever their distance, and when there is
    no frontier at all by the agent's own cell in slot 0 (the agent turns where it is),
    the other slots masked.
    """
    h, w = grid_shape
    valid_distance = jnp.where(frontiers.valid, frontiers.distance, 0.0)
    d_max = jnp.max(valid_distance) if d_max is None else jnp.asarray(d_max, jnp.float32)
    guide_distance = float(max(h, w) * cell_size) / 2 if guide_distance is None else guide_distance
    ok = frontiers.valid & (frontiers.distance > d_thre) & (frontiers.distance < d_max / 2)
    if not use_frontiers:
        ok = jnp.zeros_like(ok)
    local_cell, local_mask, local_score = _best(frontiers, ok, num_goals)
    any_local = jnp.any(local_mask)
    if use_guides:
        reach = guide_distance / cell_size
        angles = jnp.arange(num_goals) * (2 * jnp.pi / num_goals)
        compass = agent_cell[None, :] + jnp.stack([jnp.sin(angles), jnp.cos(angles)], -1) * reach
        other_cell = jnp.clip(jnp.round(compass), 0, jnp.asarray([h - 1, w - 1])).astype(jnp.int32)
        other_mask = jnp.ones(num_goals, bool)
        other_score = jnp.full(num_goals, -jnp.inf, jnp.float32)
    else:
        any_cell, any_mask, any_score = _best(frontiers, frontiers.valid, num_goals)
        here = jnp.broadcast_to(jnp.asarray(agent_cell, jnp.int32), (num_goals, 2))
        none = ~jnp.any(any_mask)
        other_cell = jnp.where(none, here, any_cell)
        other_mask = jnp.where(none, jnp.arange(num_goals) == 0, any_mask)
        other_score = jnp.where(none, -jnp.inf, any_score)
    return ExplorerChoices(cell=jnp.where(any_local, local_cell, other_cell),
                           mask=jnp.where(any_local, local_mask, other_mask),
                           global_mode=~any_local,
                           score=jnp.where(any_local, local_score, other_score).astype(jnp.float32))


def _best(frontiers: Frontiers, ok: jax.Array, num_goals: int):
    """The ``num_goals`` best-scored clusters among ``ok``: (cell (N_E, 2), mask (N_E,),
    score (N_E,)); fewer clusters than ``num_goals`` leave the last slots masked (score -inf)."""
    pad = max(num_goals - ok.shape[0], 0)
    score = jnp.pad(jnp.where(ok, frontiers.score, -jnp.inf), (0, pad), constant_values=-jnp.inf)
    top_score, top = jax.lax.top_k(score, num_goals)
    return frontiers.cell[jnp.minimum(top, ok.shape[0] - 1)], jnp.isfinite(top_score), top_score
