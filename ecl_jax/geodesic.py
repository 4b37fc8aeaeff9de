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

``crops`` (with ``compact`` and ``watch``) sweeps less of each grid where that cannot change the
watched cells. After n sweeps a cell's value depends only on the cells within n cells of it (in
the max norm), so if the solve is to stop after T sweeps, sweep n only needs the cells within
T - n of the watched ones: a box that shrinks as the solve goes on. T is known beforehand: a
breadth-first search on bit-packed rows gives the sweep n that first reaches every watched cell
(a cell turns finite at the sweep equal to its 8-connected hop count from the sources), so T =
2 F + 2 ``check_every`` with F the check at or after n, and whether the plain loop could stop
earlier, once nothing changes: it cannot while some cell is still first reached in each
block, i.e. while some reachable cell lies more than 2 F hops out. Where that holds, the grid is
swept T times, first whole and then in boxes of ``crops`` cells around the watched ones, each
once the cells still needed fit in it; the watched cells then hold the plain solve's values bit
for bit (the others hold values no smaller than the plain solve's, up to float rounding: cells
outside the last box keep larger, not yet final ones). The other grids get the plain compact
solve.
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


@functools.partial(jax.jit, static_argnames=("cell_size", "max_iters", "check_every", "compact", "shrink", "crops"))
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
    crops: tuple = (),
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
      crops: with ``compact`` and ``watch``, box sides (cells, decreasing) that the solve sweeps
        once the cells that can still change the watched ones fit in them (see the module
        docstring): the watched cells' values bit for bit, the others no smaller (up to float
        rounding). Empty: the whole grid every sweep.

    Returns:
      (H, W) float32 metres; ``inf`` on non-traversable or unreachable cells.
      Batch over leading axes with ``jax.vmap``.
    """
    if crops and not (compact and watch is not None):
        raise ValueError(f"crops={crops!r}: needs compact=True and a watch (the boxes surround the watched cells)")
    if list(crops) != sorted(set(int(c) for c in crops), reverse=True) or any(int(c) < 1 for c in crops):
        raise ValueError(f"crops={crops!r}: must be distinct positive box sides in decreasing order")
    if compact:
        solve = _compact_solver(float(cell_size), int(max_iters), int(check_every), watch is not None, int(shrink),
                                tuple(int(c) for c in crops))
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
                 shrink: int = 2, stop_at: "jax.Array | None" = None):
    """(B, H, W) fields of :func:`geodesic_distance` for a batch of grids (those of ``active``
    (B,) bool false are not swept), each swept in blocks
    of ``check_every`` sweeps until its own loop condition fails, the batch shrinking as they
    stop (:func:`_stage_sizes` by ``shrink``). Every grid of a stage that still runs has made the same
    number of sweeps (``it``, one scalar): grids join a stage together and leave it only by
    stopping. ``stop_at`` (B,) int32: the grids where it is not negative stop after that many
    sweeps (a multiple of ``check_every``) instead, whatever their field. Returns the encoded
    fields (:func:`_decode` gives metres)."""
    u = _encode(traversable, sources)
    watch = watch.astype(bool)
    batch = u.shape[0]
    h = jnp.float32(h)
    stop_at = jnp.full((batch,), -1, jnp.int32) if stop_at is None else stop_at

    def block(carry):
        """One block of sweeps for every grid of ``carry`` still running (the others keep
        their field), then the checks of :func:`geodesic_distance`'s loop."""
        u, w, first, running, stop, it = carry
        v = jax.lax.fori_loop(0, check_every, lambda _, x: _encoded_sweep(x, h), u)
        it = it + check_every
        changed = jnp.any(v < u - 1e-6, axis=(-2, -1))
        if use_watch:
            reached = jnp.all(~w | (v < _BIG * 0.5), axis=(-2, -1))
            first = jnp.where(running & reached & (first < 0), it, first)
            changed = changed & ~((first >= 0) & (it >= 2 * first + 2 * check_every))
        u = jnp.where(running[:, None, None], v, u)
        go_on = jnp.where(stop < 0, changed & (it < max_iters), it < stop)
        return u, w, first, running & go_on, stop, it

    def run_while(carry, leave_at: int):
        """Blocks until at most ``leave_at`` grids of ``carry`` still run."""
        return jax.lax.while_loop(lambda c: jnp.sum(c[3]) > leave_at, block, carry)

    first = jnp.full((batch,), -1, jnp.int32)
    running = active.astype(bool) & (stop_at != 0)
    it = jnp.zeros((), jnp.int32)
    sizes = _stage_sizes(batch, shrink)
    for stage, size in enumerate(sizes):
        leave_at = sizes[stage + 1] if stage + 1 < len(sizes) else 0
        if size == batch:
            u, _, first, running, _, it = run_while((u, watch, first, running, stop_at, it), leave_at)
            continue
        # At most ``size`` grids still run: gather them (and stopped ones to fill), go on, put back.
        index = jax.lax.top_k(running.astype(jnp.int32), size)[1]
        sub = run_while((u[index], watch[index], first[index], running[index], stop_at[index], it), leave_at)
        u, first, running = u.at[index].set(sub[0]), first.at[index].set(sub[2]), running.at[index].set(sub[3])
        it = sub[5]
    return u


def _decode(u: jax.Array) -> jax.Array:
    """Metres from an encoded field: ``inf`` where it holds ``_BIG`` or more."""
    return jnp.where(u >= _BIG * 0.5, jnp.inf, u)


@functools.lru_cache(maxsize=None)
def _compact_solver(h: float, max_iters: int, check_every: int, use_watch: bool, shrink: int = 2, crops: tuple = ()):
    """``solve(traversable, sources, watch, active) -> (H, W)`` for one grid whose ``vmap`` is
    :func:`_solve_batch` (or with ``crops`` :func:`_cropped_batch`) over the batch (unbatched
    arguments are broadcast)."""
    settings = dict(h=h, max_iters=max_iters, check_every=check_every, use_watch=use_watch, shrink=shrink)
    batch_solve = (functools.partial(_cropped_batch, crops=crops) if crops
                   else lambda *args, **kw: _decode(_solve_batch(*args, **kw)))

    @jax.custom_batching.custom_vmap
    def solve(traversable, sources, watch, active):
        return batch_solve(traversable[None], sources[None], watch[None], active[None], **settings)[0]

    @solve.def_vmap
    def solve_batch(axis_size, in_batched, traversable, sources, watch, active):
        args = [x if batched else jnp.broadcast_to(x, (axis_size,) + x.shape)
                for x, batched in zip((traversable, sources, watch, active), in_batched)]
        return batch_solve(*args, **settings), True

    return solve


# --------------------------------------------------------------------------------------
# The cropped solve: the same sweeps where they reach the watched cells, in shrinking boxes.

_FAR = 1 << 20  # a margin with no box edge on that side (the grid's own edge is the plain solve's too)


def _pack_rows(mask: jax.Array) -> jax.Array:
    """(B, H, W) bool -> (B, H, ceil(W / 32)) uint32: cell j of a row is bit j % 32 of word j // 32."""
    b, h, w = mask.shape
    words = -(-w // 32)
    bits = jnp.pad(mask, ((0, 0), (0, 0), (0, 32 * words - w))).reshape(b, h, words, 32).astype(jnp.uint32)
    return jnp.sum(bits << jnp.arange(32, dtype=jnp.uint32), axis=-1, dtype=jnp.uint32)


def _grow_packed(reach: jax.Array, open_cells: jax.Array) -> jax.Array:
    """One hop of an 8-connected breadth-first search on packed rows: ``reach`` with the
    ``open_cells`` next to it (a 3 x 3 box dilation, then masked)."""
    zero = jnp.zeros_like(reach[..., :1])
    before = jnp.concatenate([zero, reach[..., :-1]], axis=-1)  # the word of the cells left of each word
    after = jnp.concatenate([reach[..., 1:], zero], axis=-1)
    row = reach | (reach << 1) | (before >> 31) | (reach >> 1) | (after << 31)
    zero_row = jnp.zeros_like(row[..., :1, :])
    up = jnp.concatenate([zero_row, row[..., :-1, :]], axis=-2)
    down = jnp.concatenate([row[..., 1:, :], zero_row], axis=-2)
    return reach | ((row | up | down) & open_cells)


def _watch_stops(traversable, sources, watch, active, check_every: int, max_iters: int):
    """(eligible (B,) bool, stop (B,) int32): the grids of a (B, H, W) batch whose plain solve stops
    by the watch rule after exactly ``stop`` sweeps, found by a breadth-first search (see the
    module docstring): every watched cell is first reached by sweep n (its hop count), the first
    check at or after n is F, stop = 2 F + 2 ``check_every`` is within the loop's last check, and
    some reachable cell is more than 2 F hops out, so every block before ``stop`` first reaches a
    cell and the loop cannot stop earlier for want of change. The others (a watched cell
    unreachable, or every cell reached too soon) get ``eligible`` false."""
    ce = check_every
    cap = -(-max_iters // ce) * ce  # the sweeps after the plain loop's last check
    open_cells = _pack_rows(traversable)
    reach = _pack_rows(sources & traversable)
    watched = _pack_rows(watch)
    all_watched = lambda r: jnp.all((watched & ~r) == 0, axis=(-2, -1))
    hops = jnp.where(all_watched(reach), 0, -1)  # (B,) sweeps that first reach every watched cell
    done = ~active | ~jnp.any(watched != 0, axis=(-2, -1))  # an empty watch: no box to centre (plain)
    eligible = jnp.zeros_like(done)

    def step(carry, _):
        reach, n, hops, done, eligible = carry
        grown = _grow_packed(reach, open_cells)
        n = n + 1
        grew = jnp.any(grown != reach, axis=(-2, -1))
        hops = jnp.where((hops < 0) & all_watched(grown), n, hops)
        first = jnp.maximum(-(-hops // ce), 1) * ce
        decided = (hops >= 0) & (n == 2 * first + 1)  # grew at hop 2 F + 1: a cell lies beyond 2 F hops
        eligible = jnp.where(done, eligible, decided & grew & (2 * first + 2 * ce <= cap))
        done = done | decided | ~grew | ((hops >= 0) & (2 * first + 2 * ce > cap)) | (n > cap)
        return (grown, n, hops, done, eligible), None

    def block(carry):
        return jax.lax.scan(step, carry, None, length=ce, unroll=True)[0]  # one fusion per block where it can

    carry = jax.lax.while_loop(lambda c: ~jnp.all(c[3]), block, (reach, jnp.zeros((), jnp.int32), hops, done, eligible))
    first = jnp.maximum(-(-carry[2] // ce), 1) * ce
    return carry[4], jnp.where(carry[4], 2 * first + 2 * ce, -1).astype(jnp.int32)


def _box(watch: jax.Array, side: int, axis: int):
    """(start (B,), margin (B,)) int32 of boxes of ``side`` cells along ``axis`` (1 rows, 2 columns)
    of a (B, H, W) ``watch``, centred on its watched cells and clipped to the grid: the sweeps the
    box holds every cell that can change a watched one (the distance from the watched cells to
    the first cell beyond the box, less one; ``_FAR`` where the box ends at the grid's edge)."""
    size = watch.shape[axis]
    line = jnp.any(watch, axis=3 - axis)  # (B, size): lines holding a watched cell
    lo = jnp.argmax(line, axis=-1)
    hi = size - 1 - jnp.argmax(line[:, ::-1], axis=-1)
    start = jnp.clip((lo + hi + 1) // 2 - side // 2, 0, size - side)
    before = jnp.where(start > 0, lo - start, _FAR)
    beyond = jnp.where(start + side < size, start + side - 1 - hi, _FAR)
    return start.astype(jnp.int32), jnp.maximum(jnp.minimum(before, beyond), 0).astype(jnp.int32)


def _cropped_batch(traversable, sources, watch, active, h: float, max_iters: int, check_every: int,
                   use_watch: bool, shrink: int = 2, crops: tuple = ()):
    """:func:`_solve_batch` with the shrinking boxes of ``crops`` (see the module docstring): the
    grids :func:`_watch_stops` finds eligible are swept their ``stop`` sweeps, whole while the
    cells still needed do not fit in the first box, then in each box in turn; the others get the
    plain compact solve. Returns (B, H, W) metres."""
    ce = check_every
    traversable, sources, watch = traversable.astype(bool), sources.astype(bool), watch.astype(bool)
    active = active.astype(bool)
    eligible, stop = _watch_stops(traversable, sources, watch, active, ce, max_iters)
    batch, height, width = traversable.shape
    sides = [(min(c, height), min(c, width)) for c in crops]
    boxes = [(_box(watch, r, 1), _box(watch, c, 2)) for r, c in sides]
    margins = [jnp.minimum(rows[1], cols[1]) for rows, cols in boxes] + [jnp.zeros((batch,), jnp.int32)]
    round_up = lambda n: -(-jnp.maximum(n, 0) // ce) * ce
    left = jnp.where(eligible, stop, 0)
    whole = round_up(left - margins[0])  # sweeps of the whole grid (a multiple of ``check_every``)
    counts = []
    left = left - whole
    for margin in margins[1:]:
        counts.append(round_up(left - margin))
        left = left - counts[-1]
    u = _solve_batch(traversable, sources, watch, active & (~eligible | (whole > 0)), h, max_iters, ce, use_watch,
                     shrink, stop_at=jnp.where(eligible, whole, -1))
    h = jnp.float32(h)
    for (rows, cols), (r, c), count in zip(boxes, sides, counts):
        start = jnp.stack([rows[0], cols[0]], -1)
        crop = jax.vmap(lambda x, at: jax.lax.dynamic_slice(x, (at[0], at[1]), (r, c)))(u, start)

        def block(carry):
            x, done = carry
            y = jax.lax.fori_loop(0, ce, lambda _, v: _encoded_sweep(v, h), x)
            return jnp.where((done < count)[:, None, None], y, x), done + ce

        crop, _ = jax.lax.while_loop(lambda carry: jnp.any(carry[1] < count), block,
                                     (crop, jnp.zeros((batch,), jnp.int32)))
        u = jax.vmap(lambda x, part, at: jax.lax.dynamic_update_slice(x, part, (at[0], at[1])))(u, crop, start)
    return _decode(u)
