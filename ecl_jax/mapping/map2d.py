"""The 2-D semantic map M2D: obstacles, explored space and object classes on 5 cm cells.

Representation (one environment; ``vmap`` batches it). Read it through the properties:

* ``m.grid`` (S, S, K) **uint8**, K = C + 2: channel 0 obstacle, 1 explored, 2 + k
  object class k (``OBJECT_CATEGORIES`` order, so goal category g is channel 2 + g).
  Values are probabilities times 255: obstacle and explored are 0 or 255; a class
  channel holds the largest probability (quantised to 1/255) projected into the cell
  for that class during the episode (max-fusion over time).
* ``m.visited`` (S, S) uint8: 255 on the cells the agent's centre has passed through
  (its trajectory); ``m.pose`` (3,) the latest pose (x m, y m, theta rad) in the map
  frame; ``m.steps`` () updates since the episode began.

Frame: the episode-start frame of the observation pose (see
:mod:`ecl_jax.mapping.projection`). Cell ``(i, j)`` holds the points with
``j = floor(x / cell_size) + S // 2`` and ``i = floor(y / cell_size) + S // 2`` (row
index from y, column index from x, as the scenes' navigation grid), so the start is
at the centre.

**Lazy reset.** Clearing S^2 K bytes per environment at every episode start would cost
a pass over the whole batch of maps per step under ``vmap`` (a ``where`` over every
map), more than the rest of the update. Instead the raw arrays (``cells``, ``trail``)
carry a per-cell ``stamp`` (uint8) and the map an ``epoch`` (1..255) that a reset
advances; a cell whose stamp is not the current epoch reads as empty (the
properties mask it). An update touches only (a) a square window, placed ahead of the
agent along its heading, that holds everything it can see (stale cells there are zeroed
and stamped first) and (b) a band of rows that sweeps the map every
``ceil(S / sweep_rows)`` <= 200 updates and zeroes stale cells, so no stale cell lives
until its epoch number comes round again (255 episodes take at least 255 updates).
Memory: S^2 (K + 2) bytes, 14.1 MB for the default S = 912, K = 15.

**Packed storage** (``MapConfig.packed_window``, the default where ``S`` is a multiple of 4):
``cells`` holds the same bytes as (S, S K / 4) uint32 words (read them through ``channels``,
``grid`` or :func:`with_channels`; one channel of the whole map through :func:`read_layer`, and
class channels cleared by :func:`clear_channels`, both on the words). Under ``vmap`` the window's per-env dynamic slice and
update become a gather and a scatter with one element per byte; as words they move a
quarter of the elements. The window then starts on a column that is a multiple of 4 and is
a few columns wider (:func:`window_shape`) so that its rows are whole words; only the
window is unpacked to bytes (a bitcast of the whole map would be a pass over all of it:
XLA expands a bitcast between element widths into shifts). The maps are the same.

**Observation counts** (``MapConfig.count_observations``, for the explorer's novelty
reward R_n): ``m.counts`` (S, S) uint8, per cell the number of updates that explored it
this episode (saturating at 255), and ``m.novelty`` () the paper's
r^n = sum_i A_i / sqrt(n_i) over the explored cells (A_i the cell's area, m^2), kept
up to date from the view window alone (only its cells change). Without the option
``counts`` is (0, 0) and ``novelty`` stays 0.

Per update, from depth, pose and class probabilities:

* **obstacle**: pixels that hit something (depth below ``max_depth``) with a height in
  ``obstacle_heights`` above the floor;
* **explored**: every cell under some pixel ray within range. All rays of a pixel
  column share one top-down direction, so a cell is explored when it is in the
  camera's horizontal field of view and no farther (in z-depth) than the column's
  deepest pixel, capped at ``explored_range`` (pixels with no hit count to the range);
* **classes**: each hit pixel below ``semantic_max_height`` writes its
  ``semantic_topk`` most probable object classes, max-fused into its cell.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from ecl_jax.mapping.config import MapConfig
from ecl_jax.mapping.projection import as_depth, check_pose, check_probs, hit_mask, map_points
from ecl_jax.render.camera import Camera
from ecl_jax.sim.episodes import start_reach

OBSTACLE: int = 0
EXPLORED: int = 1
FIRST_CLASS: int = 2
MAX_EPOCH: int = 255
MAX_SWEEP_PERIOD: int = 200  # updates; must stay below MAX_EPOCH


def _fresh(stamp: jax.Array, epoch: jax.Array) -> jax.Array:
    return stamp == jnp.expand_dims(jnp.asarray(epoch, jnp.uint8), (-1, -2))


@struct.dataclass
class Map2D:
    """See the module docstring. Shapes for one environment (a leading batch axis under vmap)."""

    cells: jax.Array  # (S, S, K) uint8 raw (stale where stamp != epoch), or packed: (S, S K / 4) uint32
    trail: jax.Array  # (S, S) uint8, raw
    stamp: jax.Array  # (S, S) uint8
    epoch: jax.Array  # () int32 in 1..255
    sweep: jax.Array  # () int32, first row of the next sweep band
    pose: jax.Array  # (3,) float32
    steps: jax.Array  # () int32
    counts: jax.Array  # (S, S) uint8 raw observation counts, or (0, 0) without count_observations
    novelty: jax.Array  # () float32 sum_i A_i / sqrt(n_i) over the explored cells, m^2

    @property
    def packed(self) -> bool:
        """Whether ``cells`` holds 32-bit words (see the module docstring)."""
        return self.cells.dtype == jnp.uint32

    @property
    def num_channels(self) -> int:
        """K, the channels per cell, whatever the storage."""
        return 4 * self.cells.shape[-1] // self.stamp.shape[-1] if self.packed else self.cells.shape[-1]

    @property
    def channels(self) -> jax.Array:
        """(S, S, K) uint8 raw channels (stale where stamp != epoch), whatever the storage."""
        return _as_bytes(self.cells, self.num_channels) if self.packed else self.cells

    @property
    def grid(self) -> jax.Array:
        """(S, S, K) uint8 map channels of the current episode."""
        return jnp.where(_fresh(self.stamp, self.epoch)[..., None], self.channels, jnp.uint8(0))

    @property
    def visited(self) -> jax.Array:
        """(S, S) uint8: 255 on the trajectory of the current episode."""
        return jnp.where(_fresh(self.stamp, self.epoch), self.trail, jnp.uint8(0))

    @property
    def observations(self) -> jax.Array:
        """(S, S) uint8: n_i, the updates that explored each cell this episode (with
        ``MapConfig.count_observations``)."""
        return jnp.where(_fresh(self.stamp, self.epoch), self.counts, jnp.uint8(0))


def packs(cfg: MapConfig) -> bool:
    """Whether maps of ``cfg`` store their channels as words (``packed_window``, ``size % 4 == 0``)."""
    return cfg.packed_window and cfg.size % 4 == 0


def init_map2d(cfg: MapConfig) -> Map2D:
    """An empty map (everything unexplored, no classes, agent at the start)."""
    s, k = cfg.size, cfg.num_channels
    counts = (s, s) if cfg.count_observations else (0, 0)
    cells = jnp.zeros((s, s * k // 4), jnp.uint32) if packs(cfg) else jnp.zeros((s, s, k), jnp.uint8)
    return Map2D(cells=cells, trail=jnp.zeros((s, s), jnp.uint8),
                 stamp=jnp.zeros((s, s), jnp.uint8), epoch=jnp.ones((), jnp.int32), sweep=jnp.zeros((), jnp.int32),
                 pose=jnp.zeros((3,), jnp.float32), steps=jnp.zeros((), jnp.int32),
                 counts=jnp.zeros(counts, jnp.uint8), novelty=jnp.zeros((), jnp.float32))


def reset_map2d(m: Map2D, reset: jax.Array) -> Map2D:
    """``m`` emptied where the boolean ``reset`` (one per environment) is set: O(1), the
    epoch advances (see the module docstring)."""
    return m.replace(epoch=jnp.where(reset, m.epoch % MAX_EPOCH + 1, m.epoch),
                     pose=jnp.where(reset, jnp.zeros_like(m.pose), m.pose),
                     steps=jnp.where(reset, jnp.zeros_like(m.steps), m.steps),
                     novelty=jnp.where(reset, jnp.zeros_like(m.novelty), m.novelty))


def to_cell(xy: jax.Array, cfg: MapConfig) -> jax.Array:
    """(..., 2) int32 cell (i, j) = (row from y, column from x) of map-frame points (..., 2)."""
    xy = jnp.asarray(xy, jnp.float32)
    half = cfg.size // 2
    j = jnp.floor(xy[..., 0] / cfg.cell_size).astype(jnp.int32) + half
    i = jnp.floor(xy[..., 1] / cfg.cell_size).astype(jnp.int32) + half
    return jnp.stack([i, j], axis=-1)


def cell_center(cell: jax.Array, cfg: MapConfig) -> jax.Array:
    """(..., 2) map-frame (x, y) of the centres of cells (..., 2) = (i, j)."""
    half = cfg.size // 2
    cell = jnp.asarray(cell)
    return jnp.stack([(cell[..., 1] - half + 0.5) * cfg.cell_size, (cell[..., 0] - half + 0.5) * cfg.cell_size], -1)


def view_disc(camera: Camera, cfg: MapConfig) -> tuple[float, float]:
    """(offset, radius) m of a disc centred ``offset`` ahead of the agent (along its heading)
    that holds every point an update can write: the triangle of the camera's horizontal field
    of view out to ``max(explored_range, max_depth)`` of z-depth, and the ``max_step`` disc
    around the agent that the trajectory segment lies in. The disc passes through the
    triangle's two far corners and the point ``max_step`` behind the agent; where that is no
    smaller than the agent-centred disc (wide fields of view), that one is used
    (offset 0)."""
    depth = max(cfg.explored_range, camera.max_depth)
    half_width = depth * camera.tan_half_hfov
    centred = math.hypot(depth, half_width)
    step = cfg.max_step
    offset = (depth ** 2 + half_width ** 2 - step ** 2) / (2.0 * (depth + step))
    if offset + step >= centred:
        return 0.0, max(centred, step)
    return offset, offset + step


def view_window(camera: Camera, cfg: MapConfig) -> int:
    """Side (cells) of the square window that an update reads and writes: it holds
    :func:`view_disc` (about 0.47 of the agent-centred square's cells at the default 79
    degree field of view)."""
    _, radius = view_disc(camera, cfg)
    return 2 * (math.ceil(radius / cfg.cell_size) + 1) + 1


def window_shape(camera: Camera, cfg: MapConfig, packed: "bool | None" = None) -> tuple[int, int]:
    """(rows, columns) of the window an update reads and writes: the square :func:`view_window`
    in the byte layout; packed (default: :func:`packs` of ``cfg``), its columns rounded up to a
    multiple of 4 from ``view_window + 3`` (the window starts on a column that is a multiple
    of 4 and still holds the square)."""
    n = view_window(camera, cfg)
    return (n, _aligned_columns(n)) if (packs(cfg) if packed is None else packed) else (n, n)


def _aligned_columns(n: int) -> int:
    """Columns of a window that starts on a multiple of 4 and holds ``n`` columns from any start."""
    return 4 * math.ceil((n + 3) / 4)


def _first_column(column: jax.Array, cols: int, size: int) -> jax.Array:
    """First column of the packed window of ``cols`` columns that holds the square from ``column``:
    ``column`` rounded down to a multiple of 4, no farther right than ``size - cols``."""
    return jnp.minimum(column // 4 * 4, size - cols)


def with_channels(m: Map2D, channels: jax.Array) -> Map2D:
    """``m`` with its raw channels replaced by ``channels`` (S, S, K) uint8, in ``m``'s storage."""
    return m.replace(cells=_as_words(channels) if m.packed else channels)


def _as_words(cells: jax.Array) -> jax.Array:
    """(..., R, C, K) uint8 -> (..., R, C K / 4) uint32 words of the same bytes (C K a multiple of 4)."""
    *lead, r, c, k = cells.shape
    return jax.lax.bitcast_convert_type(cells.reshape(*lead, r, c * k // 4, 4), jnp.uint32)


def _as_bytes(words: jax.Array, k: int) -> jax.Array:
    """The inverse of :func:`_as_words`: (..., R, W) uint32 -> (..., R, 4 W / k, k) uint8."""
    *lead, r, w = words.shape
    return jax.lax.bitcast_convert_type(words, jnp.uint8).reshape(*lead, r, 4 * w // k, k)


def _read_cells(cells: jax.Array, start, shape: tuple[int, int], k: int) -> jax.Array:
    """(rows, cols, K) uint8 raw channels of the window at cell ``start`` of either storage
    (packed: ``start[1]`` and ``cols`` multiples of 4)."""
    if cells.dtype == jnp.uint32:
        return _as_bytes(jax.lax.dynamic_slice(cells, (start[0], start[1] * k // 4), (shape[0], shape[1] * k // 4)), k)
    return jax.lax.dynamic_slice(cells, (start[0], start[1], 0), (*shape, k))


def _write_cells(cells: jax.Array, win: jax.Array, start) -> jax.Array:
    """``cells`` with the window ``win`` (rows, cols, K) uint8 written at cell ``start`` (as :func:`_read_cells`)."""
    if cells.dtype == jnp.uint32:
        return jax.lax.dynamic_update_slice(cells, _as_words(win), (start[0], start[1] * win.shape[-1] // 4))
    return jax.lax.dynamic_update_slice(cells, win, (start[0], start[1], 0))


def read_channels(m: Map2D, start, shape: tuple[int, int]) -> jax.Array:
    """(rows, cols, K) uint8 raw channels of the window of ``shape`` at cell ``start`` (inside the
    map) from either storage; packed, only the words of an aligned window around it are read."""
    size, k = m.stamp.shape[-1], m.num_channels
    wide = _aligned_columns(shape[1])
    if not m.packed or wide > size:
        return jax.lax.dynamic_slice(m.channels, (start[0], start[1], 0), (*shape, k))
    col = _first_column(start[1], wide, size)
    win = _read_cells(m.cells, (start[0], col), (shape[0], wide), k)
    return jax.lax.dynamic_slice(win, (0, start[1] - col, 0), (*shape, k))


def cells_at(m: Map2D, i: jax.Array, j: jax.Array) -> jax.Array:
    """(..., K) uint8 raw channels of the cells ``(i, j)`` (int arrays of one shape, in the map),
    gathered from either storage (packed: the words that hold each cell's K bytes)."""
    if not m.packed:
        return m.cells[i, j]
    k = m.num_channels
    first = j * k
    nw = (k + 3) // 4 + 1  # words that can hold K bytes from any offset in a word
    w = jnp.minimum(first[..., None] // 4 + jnp.arange(nw), m.cells.shape[-1] - 1)  # clipped ones go unread
    b = jax.lax.bitcast_convert_type(m.cells[i[..., None], w], jnp.uint8).reshape(*i.shape, 4 * nw)
    return jnp.take_along_axis(b, first[..., None] % 4 + jnp.arange(k), axis=-1)


def _byte_places(k: int):
    """Where a cell's bytes sit in packed rows: 4 cells hold K whole words (4 K bytes). For byte
    ``i`` of word ``w`` of such a group of 4: the cell (0..3) and the channel it holds."""
    byte = 4 * np.arange(k)[:, None] + np.arange(4)[None, :]  # (K words, 4 bytes) byte offset in the group
    return byte // k, byte % k


def read_layer(m: Map2D, channel: int) -> jax.Array:
    """(S, S) uint8: raw channel ``channel`` of every cell, from either storage. Packed, each
    cell's byte is shifted out of the one word that holds it (static slices: 4 cells take K whole
    words), so the other channels are never unpacked."""
    if not m.packed:
        return m.cells[..., channel]
    k = m.num_channels
    groups = m.cells.reshape(*m.cells.shape[:-1], m.cells.shape[-1] // k, k)  # (..., S, S / 4, K words)
    byte = k * np.arange(4) + channel  # the channel's byte offset for each cell of a group
    cells = [(groups[..., b // 4] >> (8 * (b % 4))) & 0xFF for b in byte]
    return jnp.stack(cells, -1).reshape(m.stamp.shape).astype(jnp.uint8)


def clear_channels(m: Map2D, cells: jax.Array, first: int) -> Map2D:
    """``m`` with channels ``first`` .. K - 1 of the ``cells`` (S, S) bool set to 0 (the others
    kept), in either storage. Packed: one pass over the words, each ANDed with a mask of the bytes
    to clear (no unpacking to bytes and back)."""
    k = m.num_channels
    if not m.packed:
        return m.replace(cells=jnp.where(cells[..., None] & (jnp.arange(k) >= first), jnp.uint8(0), m.cells))
    owner, channel = _byte_places(k)
    quads = cells.reshape(*cells.shape[:-1], cells.shape[-1] // 4, 4)  # (..., S, S / 4, 4 cells)
    words = []
    for w in range(k):
        mask = jnp.zeros(quads.shape[:-1], jnp.uint32)
        for i in range(4):
            if channel[w, i] >= first:
                mask = mask | jnp.where(quads[..., owner[w, i]], jnp.uint32(0xFF << (8 * i)), jnp.uint32(0))
        words.append(mask)
    groups = m.cells.reshape(*m.cells.shape[:-1], m.cells.shape[-1] // k, k)
    return m.replace(cells=(groups & ~jnp.stack(words, -1)).reshape(m.cells.shape))


def sweep_rows(cfg: MapConfig) -> int:
    """Rows of the sweep band per update."""
    return min(cfg.size, math.ceil(cfg.size / MAX_SWEEP_PERIOD))


def check_map2d_fits(camera: Camera, cfg: MapConfig) -> None:
    """Raises ``ValueError`` unless the map holds at least the camera's view window."""
    need = window_shape(camera, cfg)[1]
    if cfg.size < need:
        raise ValueError(f"MapConfig.size={cfg.size}: must be at least {need} cells to hold the view of "
                         f"max(explored_range={cfg.explored_range}, max_depth={camera.max_depth}) m "
                         f"at cell_size={cfg.cell_size} m")


def _quantise(p: jax.Array) -> jax.Array:
    return jnp.round(jnp.clip(p, 0.0, 1.0) * 255.0).astype(jnp.uint8)


def _top_classes(p: jax.Array, k: int):
    """The ``k`` largest entries of the last axis (values, indices), by repeated argmax:
    reductions that fuse with the producer of ``p`` (lowest index first on ties)."""
    vals, idxs = [], []
    ids = jnp.arange(p.shape[-1])
    for _ in range(k):
        i = jnp.argmax(p, axis=-1)
        vals.append(jnp.max(p, axis=-1))
        idxs.append(i)
        p = jnp.where(ids == i[..., None], -jnp.inf, p)
    return jnp.stack(vals, -1), jnp.stack(idxs, -1).astype(jnp.int32)


def update_map2d(m: Map2D, depth: jax.Array, probs: jax.Array, pose: jax.Array, camera: Camera,
                 cfg: MapConfig) -> Map2D:
    """Adds one frame: ``depth`` (H, W[, 1]) z-depth m, ``probs`` (H, W, C + 1) class
    probabilities (background last), ``pose`` (3,) map-frame (x, y, theta)."""
    check_map2d_fits(camera, cfg)
    d = as_depth(depth, camera)
    probs = check_probs(probs, camera, cfg.num_classes)
    pose = check_pose(pose)
    s, kc = cfg.size, cfg.num_channels
    epoch = m.epoch.astype(jnp.uint8)

    # (b) The sweep band: zero stale cells, stamp them.
    rows = sweep_rows(cfg)
    r0 = jnp.minimum(m.sweep, s - rows)
    st = jax.lax.dynamic_slice(m.stamp, (r0, 0), (rows, s))
    ok = st == epoch
    zero = jnp.zeros((), r0.dtype)
    cells = _write_cells(m.cells, jnp.where(ok[..., None], _read_cells(m.cells, (r0, zero), (rows, s), kc),
                                            jnp.uint8(0)), (r0, zero))
    trail = jax.lax.dynamic_update_slice(
        m.trail, jnp.where(ok, jax.lax.dynamic_slice(m.trail, (r0, 0), (rows, s)), jnp.uint8(0)), (r0, 0))
    counts = m.counts
    if cfg.count_observations:
        counts = jax.lax.dynamic_update_slice(
            m.counts, jnp.where(ok, jax.lax.dynamic_slice(m.counts, (r0, 0), (rows, s)), jnp.uint8(0)), (r0, 0))
    # Every cell of the band gets the epoch; written from the stamps just read (equal to the epoch
    # where they already were), so the write follows the read and XLA updates the stamps in place
    # (a constant band, independent of the read, made it copy the whole (S, S) stamp array first).
    stamp = jax.lax.dynamic_update_slice(m.stamp, jnp.where(ok, st, epoch), (r0, 0))
    sweep = jnp.where(m.sweep + rows < s, m.sweep + rows, 0)

    # (a) The view window (ahead of the agent), refreshed, then written. Packed storage: the
    # window starts on a column that is a multiple of 4 and holds the square from there
    # (window_shape); only the square is written (explored, pixels, trajectory), as in the byte
    # layout, and the added columns are only refreshed (stale cells zeroed), which reads the same.
    n = view_window(camera, cfg)
    rows, cols = window_shape(camera, cfg, m.packed)  # the map's storage decides
    offset, _ = view_disc(camera, cfg)
    centre = pose[:2] + offset * jnp.stack([jnp.cos(pose[2]), jnp.sin(pose[2])])
    square = jnp.clip(to_cell(centre, cfg) - n // 2, 0, s - n)  # what is written: the n x n square from here
    start = jnp.stack([square[0], _first_column(square[1], cols, s)]) if m.packed else square
    in_square = jnp.arange(cols) - (square[1] - start[1])
    in_square = (in_square >= 0) & (in_square < n)
    wst = jax.lax.dynamic_slice(stamp, (start[0], start[1]), (rows, cols))
    wok = wst == epoch
    win = jnp.where(wok[..., None], _read_cells(cells, start, (rows, cols), kc), jnp.uint8(0))
    wtr = jnp.where(wok, jax.lax.dynamic_slice(trail, (start[0], start[1]), (rows, cols)), jnp.uint8(0))

    explored = _explored(start, (rows, cols), d, pose, camera, cfg) & in_square
    win = win.at[..., EXPLORED].max(jnp.where(explored, jnp.uint8(255), jnp.uint8(0)))
    novelty = m.novelty
    if cfg.count_observations:
        old = jnp.where(wok, jax.lax.dynamic_slice(counts, (start[0], start[1]), (rows, cols)), jnp.uint8(0))
        new = jnp.minimum(old.astype(jnp.int32) + explored, 255).astype(jnp.uint8)
        novelty = novelty + cfg.cell_size ** 2 * jnp.sum(novelty_terms(new) - novelty_terms(old))
        counts = jax.lax.dynamic_update_slice(counts, new, (start[0], start[1]))

    win = _write_pixels(win, square, d, probs, pose, camera, cfg)

    # Trajectory: the segment from the previous pose to this one.
    prev = jnp.where(m.steps > 0, m.pose[:2], pose[:2])
    t = jnp.linspace(0.0, 1.0, cfg.trajectory_samples)[:, None]
    tcell = to_cell(prev + t * (pose[:2] - prev), cfg) - square
    tok = jnp.all((tcell >= 0) & (tcell < n), axis=-1)
    tcell = tcell + (square - start)
    wtr = wtr.reshape(-1).at[jnp.where(tok, tcell[:, 0] * cols + tcell[:, 1], rows * cols)].set(
        jnp.uint8(255), mode="drop").reshape(rows, cols)

    cells = _write_cells(cells, win, start)
    trail = jax.lax.dynamic_update_slice(trail, wtr, (start[0], start[1]))
    stamp = jax.lax.dynamic_update_slice(stamp, jnp.where(wok, wst, epoch), (start[0], start[1]))  # as the band's
    return Map2D(cells=cells, trail=trail, stamp=stamp, epoch=m.epoch, sweep=sweep, pose=pose, steps=m.steps + 1,
                 counts=counts, novelty=novelty)


def novelty_terms(counts: jax.Array) -> jax.Array:
    """1 / sqrt(n_i) of observation counts ``counts`` (any shape, integers), 0 where n_i = 0:
    the per-cell terms of the novelty r^n = sum_i A_i / sqrt(n_i) (per unit area)."""
    n = counts.astype(jnp.float32)
    return jnp.where(n > 0, jax.lax.rsqrt(jnp.maximum(n, 1.0)), 0.0)


def _pixel_writes(n: int, start: jax.Array, depth: jax.Array, probs: jax.Array, pose: jax.Array, camera: Camera,
                  cfg: MapConfig):
    """What one frame writes into the (n, n) window at cell ``start``, per pixel: ``cell`` (H, W)
    int32 flat cell index in the window, ``obstacle`` (H, W) bool, ``semantic`` (H, W, k) bool
    for each of the ``k = semantic_topk`` classes ``top_k`` (H, W, k) int32 with the quantised
    probabilities ``top_q`` (H, W, k) uint8."""
    pts = map_points(depth, pose, camera)
    local = to_cell(pts[..., :2], cfg) - start
    inside = hit_mask(depth, camera) & jnp.all((local >= 0) & (local < n), axis=-1)
    z = pts[..., 2]
    lo, hi = cfg.obstacle_heights
    obstacle = inside & (z >= lo) & (z <= hi)
    top_p, top_k = _top_classes(probs[..., :cfg.num_classes], cfg.semantic_topk)
    top_q = _quantise(top_p)
    semantic = (inside & (z <= cfg.semantic_max_height))[..., None] & (top_q > 0)
    return local[..., 0] * n + local[..., 1], obstacle, semantic, top_k, top_q


def _shift(x: jax.Array, axis: int, fill) -> jax.Array:
    """``x`` (H, W, ...) moved one pixel down (axis 0) or right (axis 1): each pixel sees the
    value of the pixel above it or to its left; ``fill`` on the first row or column."""
    pad = [(0, 0)] * x.ndim
    pad[axis] = (1, 0)
    return jax.lax.slice_in_dim(jnp.pad(x, pad, constant_values=fill), 0, x.shape[axis], axis=axis)


def _drop_covered(cell: jax.Array, obstacle: jax.Array, semantic: jax.Array, top_k: jax.Array, top_q: jax.Array):
    """(obstacle, semantic) of :func:`_pixel_writes` less the writes that the pixel above or to
    the left already makes: the same cell and, for a class, the same class with a value at
    least as large. A dropped write is covered by a kept one along a chain of such pixels, so
    the maximum per (cell, channel), and the map, are the same. Walls and floors put runs of
    neighbouring pixels into one cell, so this drops most writes (90-98% of the obstacle ones
    and 80-90% of the class ones in 128x128 frames): on a GPU a uint8 max-write is a
    compare-and-swap loop on its 32-bit word, and writes to one cell wait for each other."""
    for axis in (0, 1):
        same_cell = _shift(cell, axis, -1) == cell
        obstacle = obstacle & ~(same_cell & _shift(obstacle, axis, False))
        k2, q2, s2 = _shift(top_k, axis, -1), _shift(top_q, axis, 0), _shift(semantic, axis, False)
        covered = jnp.any(s2[..., None, :] & (k2[..., None, :] == top_k[..., :, None])
                          & (q2[..., None, :] >= top_q[..., :, None]), axis=-1)
        semantic = semantic & ~(covered & same_cell[..., None])
    return obstacle, semantic


def _write_pixels(win: jax.Array, start: jax.Array, depth: jax.Array, probs: jax.Array, pose: jax.Array,
                  camera: Camera, cfg: MapConfig) -> jax.Array:
    """The window ``win`` (n, cols, K) uint8 with one frame's pixels max-written into its n x n
    square at cell ``start`` (the whole window in the byte layout; packed, the window starts at
    :func:`_first_column`): obstacle hits and each pixel's ``semantic_topk`` classes (see the
    module docstring), less the writes another pixel's covers (:func:`_drop_covered`)."""
    n, cols = win.shape[:2]
    cell, obstacle, semantic, top_k, top_q = _pixel_writes(n, start, depth, probs, pose, camera, cfg)
    obstacle, semantic = _drop_covered(cell, obstacle, semantic, top_k, top_q)
    if cols != n:  # square cell -> window cell
        cell = cell // n * cols + cell % n + (start[1] - _first_column(start[1], cols, cfg.size))
    return _max_write(win, cell, obstacle, semantic, top_k, top_q)


def _max_write(win: jax.Array, cell: jax.Array, obstacle: jax.Array, semantic: jax.Array, top_k: jax.Array,
               top_q: jax.Array) -> jax.Array:
    """``win`` (rows, cols, K) with the writes of :func:`_pixel_writes` max-scattered into it."""
    base, drop = cell * win.shape[-1], win.size  # index ``drop`` is out of bounds: the scatter skips it
    index = jnp.concatenate([jnp.where(obstacle, base + OBSTACLE, drop).reshape(-1),
                             jnp.where(semantic, base[..., None] + FIRST_CLASS + top_k, drop).reshape(-1)])
    value = jnp.concatenate([jnp.full(obstacle.size, 255, jnp.uint8), top_q.reshape(-1)])
    return win.reshape(-1).at[index].max(value, mode="drop").reshape(win.shape)


def _explored(start: jax.Array, shape: tuple[int, int], depth: jax.Array, pose: jax.Array, camera: Camera,
              cfg: MapConfig) -> jax.Array:
    """``shape`` = (rows, cols) bool: cells of the window at ``start`` under some pixel ray within range."""
    ii = start[0] + jnp.arange(shape[0])[:, None]
    jj = start[1] + jnp.arange(shape[1])[None, :]
    centre = cell_center(jnp.stack(jnp.broadcast_arrays(ii, jj), -1), cfg)
    dx, dy = centre[..., 0] - pose[0], centre[..., 1] - pose[1]
    c, sn = jnp.cos(pose[2]), jnp.sin(pose[2])
    fwd = c * dx + sn * dy
    left = -sn * dx + c * dy
    w = camera.width
    # Continuous column coordinate of the direction (1, left / fwd): u_j = (1 - 2 (j + 0.5) / W) tan.
    col_f = (1.0 - left / jnp.where(fwd > 0, fwd, 1.0) / camera.tan_half_hfov) * (0.5 * w)
    in_view = (fwd > 0) & (col_f >= 0) & (col_f < w)
    col = jnp.clip(jnp.floor(col_f).astype(jnp.int32), 0, w - 1)
    reach = jnp.minimum(jnp.max(depth, axis=0), cfg.explored_range)  # (W,) deepest z-depth per column
    return in_view & (fwd <= reach[col])


def as_float(m: Map2D) -> jax.Array:
    """(S, S, K) float32 in [0, 1]."""
    return m.grid.astype(jnp.float32) / 255.0


def egocentric_crop(m: Map2D, cfg: MapConfig, size: int, scale: int = 1, rotate: bool = True) -> jax.Array:
    """(size, size, K + 1) float32 in [0, 1]: the map around the agent, for policy inputs.

    Channels: the K map channels, then the trajectory (``visited``). The agent is at
    the centre; each output cell covers ``scale`` x ``scale`` map cells (their
    maximum), so the crop spans ``size * scale * cell_size`` metres. With ``rotate``
    the agent's heading points up (row 0 is ahead, column 0 on its left); without,
    +y is up and +x right. Outside the map reads 0.
    """
    if not isinstance(size, int) or size < 1 or not isinstance(scale, int) or scale < 1:
        raise ValueError(f"egocentric_crop size={size!r}, scale={scale!r}: must be positive integers")
    n = size * scale
    offs = (0.5 * n - jnp.arange(n, dtype=jnp.float32) - 0.5) * cfg.cell_size  # row: ahead/up; col: left
    a, b = jnp.meshgrid(offs, offs, indexing="ij")
    px, py, theta = m.pose[0], m.pose[1], m.pose[2]
    if rotate:
        c, s = jnp.cos(theta), jnp.sin(theta)
        x, y = px + c * a - s * b, py + s * a + c * b
    else:
        x, y = px - b, py + a
    cell = to_cell(jnp.stack([x, y], -1), cfg)
    ok = jnp.all((cell >= 0) & (cell < cfg.size), axis=-1)
    i, j = jnp.clip(cell[..., 0], 0, cfg.size - 1), jnp.clip(cell[..., 1], 0, cfg.size - 1)
    ok = ok & _fresh(m.stamp[i, j], m.epoch)
    layers = jnp.concatenate([cells_at(m, i, j), m.trail[i, j][..., None]], axis=-1)
    layers = jnp.where(ok[..., None], layers, jnp.uint8(0))
    if scale > 1:
        layers = layers.reshape(size, scale, size, scale, -1).max(axis=(1, 3))
    return layers.astype(jnp.float32) / 255.0


def required_size(bounds: np.ndarray, starts: np.ndarray, scenes: np.ndarray, cfg: MapConfig) -> int:
    """Smallest even map size (cells) that holds, in each episode's start frame, the whole
    scene rectangle ``bounds[scene]`` (xmin, ymin, xmax, ymax) around ``starts`` (N, 3)."""
    bounds, starts, scenes = np.asarray(bounds, np.float64), np.asarray(starts, np.float64), np.asarray(scenes)
    reach = float(np.max(start_reach(bounds[scenes], starts))) if len(starts) else 0.0
    return 2 * (math.floor(reach / cfg.cell_size) + 1)


def check_map_covers(bounds, starts, scenes, cfg: MapConfig) -> None:
    """Raises ``ValueError`` when some episode's scene does not fit the map from its start."""
    need = required_size(bounds, starts, scenes, cfg)
    if cfg.size < need:
        raise ValueError(f"MapConfig.size={cfg.size}: too small for the scenes; with cell_size={cfg.cell_size} m "
                         f"the episodes need size >= {need} cells ({need * cfg.cell_size:.2f} m)")
