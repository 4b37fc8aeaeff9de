"""Geodesic distance on an occupancy grid by solving the Eikonal equation on device.

``|grad u| = 1`` in traversable cells, ``u = 0`` on source cells, with the
first-order Godunov upwind scheme of the fast marching method on the 4-neighbour
stencil and on the diagonal stencil, taking the smaller (an 8-neighbour scheme). Fast marching orders cells with a
heap, which does not map to an accelerator; instead all cells update in parallel
(Jacobi iterations) until nothing changes, which converges to the same solution.
Written by hand because no maintained JAX library solves Eikonal equations.

Under ``vmap`` a ``while_loop`` runs until the slowest grid of the batch stops (the others
wait, masked), so a batch of planning windows costs its slowest solve. ``compact=True``
gives every grid the same sweeps as alone, with the batch shrinking as grids stop: once
few are left, they are gathered into a smaller batch (half the size by default, then half
of that, ...) and swept there (a custom ``vmap`` rule, so the caller still writes
one grid and ``vmap``s it). Each grid's sweeps, and so its result, are those of the plain
solve, bit for bit.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

_BIG = 1e9  # finite stand-in for infinity inside the iteration (keeps NaNs out)
_WALL = 2e9  # non-traversable cells in the compact solve's field (never updated; read as _BIG would be)


def _solve_pair(a: jax.Array, b: jax.Array, h) -> jax.Array:
    """Godunov solution of ``(u - a)^2 + (u - b)^2 = h^2`` (one-sided where it degenerates)."""
    lo, hi = jnp.minimum(a, b), jnp.maximum(a, b)
    disc = 2.0 * h * h - (hi - lo) ** 2
    two_sided = 0.5 * (lo + hi + jnp.sqrt(jnp.maximum(disc, 0.0)))
    return jnp.where(hi - lo >= h, lo + h, two_sided)


def _godunov_update(u: jax.Array, h: float) -> jax.Array:
    """One Jacobi sweep of the 8-neighbour upwind update for unit speed on an (H, W) grid.

    The usual 4-neighbour stencil, and the same stencil turned by 45 degrees
    (diagonal neighbours, spacing h sqrt 2); each cell takes the smaller value.
    The diagonal stencil cuts the first-order scheme's error along diagonals.
    """
    pad = jnp.pad(u, 1, constant_values=_BIG)
    axis = _solve_pair(jnp.minimum(pad[:-2, 1:-1], pad[2:, 1:-1]), jnp.minimum(pad[1:-1, :-2], pad[1:-1, 2:]), h)
    diag = _solve_pair(jnp.minimum(pad[:-2, :-2], pad[2:, 2:]), jnp.minimum(pad[:-2, 2:], pad[2:, :-2]),
                       h * jnp.sqrt(2.0))
    return jnp.minimum(axis, diag)


@functools.partial(jax.jit, static_argnames=("cell_size", "max_iters", "check_every", "compact", "shrink"))
def geodesic_distance(
    traversable: jax.Array,
    sources: jax.Array,
    cell_size: float = 0.05,
    max_iters: int = 4096,
    check_every: int = 16,
    watch: "jax.Array | None" = None,
    compact: bool = False,
    active: "jax.Array | None" = None,
    shrink: int = 2,
) -> jax.Array:
    """Geodesic distance (metres) from ``sources`` through ``traversable`` cells.

    Args:
      traversable: (H, W) bool, cells the path may cross.
      sources: (H, W) bool, cells at distance 0 (only traversable ones count).
      cell_size: grid spacing in metres.
      max_iters: upper bound on Jacobi sweeps (a path of n cells needs about n).
      check_every: sweeps between convergence checks.
      watch: optional (H, W) bool, the cells the caller needs (e.g. around the
        agent). If every watched cell is first reached after n sweeps, the
        iteration stops after 2 n plus two checks (a shorter path to them has at
        most about sqrt(2) n hops, so their values are final; checked against the
        full solve in the tests); far cells may still be too large (never too small).
      compact: under ``vmap``, stopped grids leave the batch (see the module docstring);
        the same result, bit for bit.
      active: optional () bool; false skips the solve (no sweep: the result is 0 on the
        sources and ``inf`` elsewhere). Under ``vmap`` a batch where few grids are active
        costs about those grids' solves with ``compact`` (the others leave at once); without
        it the batch still loops until its slowest active grid stops.
      shrink: with ``compact``, the factor by which the batch shrinks from stage to stage (the
        grids still running are gathered once at most 1 / ``shrink`` of a stage runs): 2 sweeps
        fewer stopped grids than 4, at the price of more stages (a gather and a scatter each).

    Returns:
      (H, W) float32 metres; ``inf`` on non-traversable or unreachable cells.
      Batch over leading axes with ``jax.vmap``.
    """
    if compact:
        solve = _compact_solver(float(cell_size), int(max_iters), int(check_every), watch is not None, int(shrink))
        return solve(traversable, sources, jnp.zeros_like(traversable, bool) if watch is None else watch,
                     jnp.ones((), bool) if active is None else jnp.asarray(active, bool))
    traversable = traversable.astype(bool)
    src = sources.astype(bool) & traversable
    u0 = jnp.where(src, 0.0, _BIG).astype(jnp.float32)
    h = jnp.float32(cell_size)

    def sweep(u):
        new = _godunov_update(u, h)
        new = jnp.where(traversable & ~src, jnp.minimum(u, new), u)
        return jnp.where(traversable, new, _BIG)

    watched = jnp.zeros_like(traversable) if watch is None else watch.astype(bool)

    def block(carry):
        u, _, it, first = carry
        u_next = jax.lax.fori_loop(0, check_every, lambda _, v: sweep(v), u)
        it = it + check_every
        changed = jnp.any(u_next < u - 1e-6)
        if watch is not None:
            # A watched cell first reached after n sweeps lies about n hops from the sources;
            # any shorter path has at most ~sqrt(2) n hops, so 2 n + 2 blocks leave a margin.
            reached = jnp.all(~watched | (u_next < _BIG * 0.5))
            first = jnp.where(reached & (first < 0), it, first)
            changed = changed & ~((first >= 0) & (it >= 2 * first + 2 * check_every))
        return u_next, changed, it, first

    def cond(carry):
        _, changed, it, _ = carry
        return changed & (it < max_iters)

    start = jnp.array(True) if active is None else jnp.asarray(active, bool)
    u, _, _, _ = jax.lax.while_loop(cond, block, (u0, start, jnp.array(0), jnp.array(-1)))
    return jnp.where(u >= _BIG * 0.5, jnp.inf, u)


# --------------------------------------------------------------------------------------
# The compact solve: the same sweeps per grid, a batch that shrinks as grids stop.


def _encode(traversable: jax.Array, sources: jax.Array) -> jax.Array:
    """The field the compact sweeps start from: 0 on traversable sources, ``_BIG`` on the
    other traversable cells, ``_WALL`` on the rest. The masks live in the field itself, so a
    sweep reads one array: sources stay 0 (no update goes below the smallest neighbour) and
    walls stay ``_WALL``, which every update treats as ``_BIG`` (a one-sided step from a
    finite neighbour, or a result of at least ``_BIG`` that the minimum discards)."""
    traversable = traversable.astype(bool)
    src = sources.astype(bool) & traversable
    return jnp.where(src, 0.0, jnp.where(traversable, _BIG, _WALL)).astype(jnp.float32)


def _encoded_sweep(u: jax.Array, h) -> jax.Array:
    """One sweep of :func:`geodesic_distance` on an encoded (..., H, W) field (the same values)."""
    new = jnp.vectorize(lambda v: _godunov_update(v, h), signature="(h,w)->(h,w)")(u)
    return jnp.where(u < 0.5 * (_BIG + _WALL), jnp.minimum(u, new), u)


def _stage_sizes(batch: int, shrink: int = 2, smallest: int = 2) -> list[int]:
    """Batch sizes of the compact solve's stages: ``batch``, then a ``shrink``-th of it while
    that holds at least ``smallest`` grids."""
    sizes = [batch]
    while sizes[-1] // shrink >= smallest:
        sizes.append(sizes[-1] // shrink)
    return sizes


def _solve_batch(traversable, sources, watch, active, h: float, max_iters: int, check_every: int, use_watch: bool,
                 shrink: int = 2):
    """(B, H, W) fields of :func:`geodesic_distance` for a batch of grids (those of ``active``
    (B,) bool false are not swept), each swept in blocks
    of ``check_every`` sweeps until its own loop condition fails, the batch shrinking as they
    stop (:func:`_stage_sizes` by ``shrink``). Every grid of a stage that still runs has made the same
    number of sweeps (``it``, one scalar): grids join a stage together and leave it only by
    stopping."""
    u = _encode(traversable, sources)
    watch = watch.astype(bool)
    batch = u.shape[0]
    h = jnp.float32(h)

    def block(carry):
        """One block of sweeps for every grid of ``carry`` still running (the others keep
        their field), then the checks of :func:`geodesic_distance`'s loop."""
        u, w, first, running, it = carry
        v = jax.lax.fori_loop(0, check_every, lambda _, x: _encoded_sweep(x, h), u)
        it = it + check_every
        changed = jnp.any(v < u - 1e-6, axis=(-2, -1))
        if use_watch:
            reached = jnp.all(~w | (v < _BIG * 0.5), axis=(-2, -1))
            first = jnp.where(running & reached & (first < 0), it, first)
            changed = changed & ~((first >= 0) & (it >= 2 * first + 2 * check_every))
        u = jnp.where(running[:, None, None], v, u)
        return u, w, first, running & changed & (it < max_iters), it

    def run_while(carry, leave_at: int):
        """Blocks until at most ``leave_at`` grids of ``carry`` still run."""
        return jax.lax.while_loop(lambda c: jnp.sum(c[3]) > leave_at, block, carry)

    first = jnp.full((batch,), -1, jnp.int32)
    running = active.astype(bool)
    it = jnp.zeros((), jnp.int32)
    sizes = _stage_sizes(batch, shrink)
    for stage, size in enumerate(sizes):
        leave_at = sizes[stage + 1] if stage + 1 < len(sizes) else 0
        if size == batch:
            u, _, first, running, it = run_while((u, watch, first, running, it), leave_at)
            continue
        # At most ``size`` grids still run: gather them (and stopped ones to fill), go on, put back.
        index = jax.lax.top_k(running.astype(jnp.int32), size)[1]
        sub = run_while((u[index], watch[index], first[index], running[index], it), leave_at)
        u, first, running = u.at[index].set(sub[0]), first.at[index].set(sub[2]), running.at[index].set(sub[3])
        it = sub[4]
    return jnp.where(u >= _BIG * 0.5, jnp.inf, u)


@functools.lru_cache(maxsize=None)
def _compact_solver(h: float, max_iters: int, check_every: int, use_watch: bool, shrink: int = 2):
    """``solve(traversable, sources, watch, active) -> (H, W)`` for one grid whose ``vmap`` is
    :func:`_solve_batch` over the batch (unbatched arguments are broadcast)."""
    settings = dict(h=h, max_iters=max_iters, check_every=check_every, use_watch=use_watch, shrink=shrink)

    @jax.custom_batching.custom_vmap
    def solve(traversable, sources, watch, active):
        return _solve_batch(traversable[None], sources[None], watch[None], active[None], **settings)[0]

    @solve.def_vmap
    def solve_batch(axis_size, in_batched, traversable, sources, watch, active):
        args = [x if batched else jnp.broadcast_to(x, (axis_size,) + x.shape)
                for x, batched in zip((traversable, sources, watch, active), in_batched)]
        return _solve_batch(*args, **settings), True

    return solve
