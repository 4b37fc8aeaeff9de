"""The k-nearest-neighbour query of the 3-D map (the paper's octree query, on device).

For every valid point of a cloud, the ``k`` nearest *other* valid points by
Euclidean distance, as fixed-shape arrays with a mask (fewer than ``k`` other
points leave masked slots). Ties go to the lower slot index. Two exact methods:

* :func:`knn_brute`: all pairs, a block of query rows at a time (``lax.map``), so
  memory is ``block x Q``; optionally only for a subset of query slots (e.g. the
  points of a proposal), which costs ``len(query) x Q``.
* :func:`knn_grid`: a uniform grid of ``cell`` metres. Points are sorted by cell
  key; each point takes as candidates up to ``capacity`` points from each of the 27
  cells around its own (located by binary search in the sorted keys) and keeps the
  ``k`` nearest. The answer is *certified* exact when the k-th distance is below the
  distance from the point to the outside of its 3 x 3 x 3 block of cells and no
  candidate cell held more than ``capacity`` points; the other points (isolated
  ones, overfull cells) are answered by the brute force, in blocks, in a
  ``while_loop`` that runs as many blocks as there are such points. Same answer as
  :func:`knn_brute`; the speed depends on how many points certify.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from ecl_jax.mapping.cloud import SENTINEL

_BITS = (11, 11, 9)
_OFFSETS = np.array(list(itertools.product((-1, 0, 1), repeat=3)), np.int32)  # (27, 3)


@struct.dataclass
class Neighbours:
    """``index`` (Q, k) int32 slots of the neighbours, nearest first; ``distance`` (Q, k)
    float32 metres (``inf`` where masked); ``valid`` (Q, k) bool."""

    index: jax.Array
    distance: jax.Array
    valid: jax.Array


def _check(xyz, valid, k):
    if xyz.ndim != 2 or xyz.shape[1] != 3 or valid.shape != xyz.shape[:1]:
        raise ValueError(f"xyz.shape={tuple(xyz.shape)}, valid.shape={tuple(valid.shape)}: must be (Q, 3) and (Q,)")
    if not isinstance(k, int) or not 1 <= k < xyz.shape[0]:
        raise ValueError(f"k={k!r}: must be an integer in [1, Q={xyz.shape[0]})")


def _rows(xyz, valid, rows, k):
    """Brute-force k-NN of the points ``rows`` (B,) against all points."""
    q = xyz.shape[0]
    diff = xyz[rows][:, None, :] - xyz[None, :, :]
    d2 = jnp.sum(diff * diff, axis=-1)
    bad = ~valid[None, :] | (rows[:, None] == jnp.arange(q)[None, :])
    neg, idx = jax.lax.top_k(jnp.where(bad, -jnp.inf, -d2), k)
    ok = jnp.isfinite(neg) & valid[rows][:, None]
    return idx.astype(jnp.int32), jnp.where(ok, jnp.sqrt(-neg), jnp.inf), ok


def knn_brute(xyz: jax.Array, valid: jax.Array, k: int = 8, query: "jax.Array | None" = None,
              block: int = 512) -> Neighbours:
    """Exact k-NN by all pairs. ``xyz`` (Q, 3), ``valid`` (Q,); ``query`` (M,) int32 slots
    to answer (default: all Q). Returns :class:`Neighbours` with M rows."""
    xyz, valid = jnp.asarray(xyz, jnp.float32), jnp.asarray(valid, bool)
    _check(xyz, valid, k)
    rows = jnp.arange(xyz.shape[0], dtype=jnp.int32) if query is None else jnp.asarray(query, jnp.int32)
    m = rows.shape[0]
    b = max(1, min(block, m))
    pad = (-m) % b
    blocks = jnp.pad(rows, (0, pad)).reshape(-1, b)
    idx, dist, ok = jax.lax.map(lambda r: _rows(xyz, valid, r, k), blocks)
    cut = lambda x: x.reshape(m + pad, k)[:m]
    return Neighbours(index=cut(idx), distance=cut(dist), valid=cut(ok))


def _cell_keys(cells):
    parts = []
    for axis, bits in enumerate(_BITS):
        half = 1 << (bits - 1)
        parts.append(jnp.clip(cells[..., axis] + half, 0, (1 << bits) - 1))
    return (parts[0] << (_BITS[1] + _BITS[2])) | (parts[1] << _BITS[2]) | parts[2]


def grid_pass(xyz: jax.Array, valid: jax.Array, k: int = 8, cell: float = 0.15, capacity: int = 16,
              block: int = 1024):
    """The grid stage of :func:`knn_grid` alone, in cell-key order: (order (Q,) slots sorted
    by cell key, neighbours (Q, k) as sorted positions, distances (Q, k), certified (Q,))."""
    xyz, valid = jnp.asarray(xyz, jnp.float32), jnp.asarray(valid, bool)
    _check(xyz, valid, k)
    q = xyz.shape[0]
    cells = jnp.floor(xyz / cell).astype(jnp.int32)
    key = jnp.where(valid, _cell_keys(cells), SENTINEL)
    order = jnp.argsort(key).astype(jnp.int32)
    ks, xs, vs, cs = key[order], xyz[order], valid[order], cells[order]
    offsets = jnp.asarray(_OFFSETS)

    def grid_rows(r):  # r (B,) sorted positions
        nkey = _cell_keys(cs[r][:, None, :] + offsets[None])  # (B, 27)
        lo = jnp.searchsorted(ks, nkey, side="left").astype(jnp.int32)
        hi = jnp.searchsorted(ks, nkey, side="right").astype(jnp.int32)
        overflow = jnp.any(hi - lo > capacity, axis=-1)
        cand = lo[..., None] + jnp.arange(capacity, dtype=jnp.int32)  # (B, 27, M)
        cok = (cand < hi[..., None]).reshape(r.shape[0], -1)
        cand = jnp.minimum(cand, q - 1).reshape(r.shape[0], -1)
        diff = xs[cand] - xs[r][:, None, :]
        d2 = jnp.sum(diff * diff, axis=-1)
        bad = ~cok | (cand == r[:, None])
        neg, pos = jax.lax.top_k(jnp.where(bad, -jnp.inf, -d2), k)
        nb = jnp.take_along_axis(cand, pos, axis=1)
        dist = jnp.where(jnp.isfinite(neg), jnp.sqrt(-neg), jnp.inf)
        # Distance from the point to the outside of its 3x3x3 block of cells.
        low = cs[r].astype(jnp.float32) * cell
        inner = jnp.minimum(xs[r] - low, low + cell - xs[r])
        margin = cell + jnp.min(jnp.maximum(inner, 0.0), axis=-1)
        certified = ~overflow & (dist[:, -1] < margin * (1.0 - 1e-5))
        return nb, dist, certified

    # Valid points sort first: only the blocks that hold some are searched.
    b = max(1, min(block, q))
    total = q + (-q) % b
    n_valid = jnp.sum(valid.astype(jnp.int32))

    def body(i, carry):
        nb, dist, cert = carry
        r = jnp.minimum(i * b + jnp.arange(b, dtype=jnp.int32), q - 1)
        bn, bd, bc = grid_rows(r)
        put = lambda buf, x: jax.lax.dynamic_update_slice_in_dim(buf, x, i * b, 0)
        return put(nb, bn), put(dist, bd), put(cert, bc)

    init = (jnp.zeros((total, k), jnp.int32), jnp.full((total, k), jnp.inf, jnp.float32), jnp.zeros((total,), bool))
    nb, dist, cert = jax.lax.fori_loop(0, (n_valid + b - 1) // b, body, init)
    nb, dist, cert = nb[:q], dist[:q], cert[:q] & vs
    return order, nb, dist, cert


def knn_grid(xyz: jax.Array, valid: jax.Array, k: int = 8, cell: float = 0.15, capacity: int = 16,
             block: int = 1024, fallback_block: int = 256) -> Neighbours:
    """Exact k-NN through a grid with a certified brute-force fallback (module docstring).
    ``xyz`` (Q, 3) m, ``valid`` (Q,); ``block`` query rows per grid pass."""
    xyz, valid = jnp.asarray(xyz, jnp.float32), jnp.asarray(valid, bool)
    _check(xyz, valid, k)
    q = xyz.shape[0]
    order, nb, dist, cert = grid_pass(xyz, valid, k, cell, capacity, block)
    xs, vs = xyz[order], valid[order]
    # Fallback for the valid points that did not certify.
    need = vs & ~cert
    n_need = jnp.sum(need.astype(jnp.int32))
    todo = jnp.argsort(~need).astype(jnp.int32)  # needed rows first (stable)
    fb = max(1, min(fallback_block, q))
    todo = jnp.pad(todo, (0, (-q) % fb))

    def body(i, carry):
        nb, dist = carry
        r = jax.lax.dynamic_slice(todo, (i * fb,), (fb,))
        live = (i * fb + jnp.arange(fb)) < n_need
        bn, bd, _ = _rows(xs, vs, r, k)
        nb = nb.at[r].set(jnp.where(live[:, None], bn, nb[r]))
        dist = dist.at[r].set(jnp.where(live[:, None], bd, dist[r]))
        return nb, dist

    nb, dist = jax.lax.fori_loop(0, (n_need + fb - 1) // fb, body, (nb, dist))
    # Back to the caller's slot order; ties (equal distances) ordered by slot, as the brute force.
    nb_orig, dist = _sort_ties(order[nb], dist)
    ok = jnp.isfinite(dist) & vs[:, None]
    out_index = jnp.zeros((q, k), jnp.int32).at[order].set(jnp.where(ok, nb_orig, 0))
    out_dist = jnp.full((q, k), jnp.inf, jnp.float32).at[order].set(jnp.where(ok, dist, jnp.inf))
    out_ok = jnp.zeros((q, k), bool).at[order].set(ok)
    return Neighbours(index=out_index, distance=out_dist, valid=out_ok)


def _sort_ties(index, dist):
    """Rows sorted by (distance, slot) so ties come out as in :func:`knn_brute`."""
    order = jnp.lexsort((index, dist), axis=-1)
    return jnp.take_along_axis(index, order, -1), jnp.take_along_axis(dist, order, -1)


def knn(xyz: jax.Array, valid: jax.Array, k: int = 8, method: str = "grid", **kwargs) -> Neighbours:
    """k-NN of every point with ``method`` ``grid`` or ``brute`` (both exact)."""
    if method == "grid":
        return knn_grid(xyz, valid, k, **kwargs)
    if method == "brute":
        return knn_brute(xyz, valid, k, **kwargs)
    raise ValueError(f"knn method={method!r}: must be one of brute, grid")
