"""The 3-D semantic point cloud M3D: per-frame samples, a sliding window, voxel max-fusion.

Pieces (one environment; ``vmap`` batches them; all shapes fixed, with masks):

* :func:`frame_points` samples ``P = points_per_frame`` pixels uniformly (without
  replacement) among those that hit something and whose most probable label is an
  object, so floor, wall and ceiling points (background for the segmenter) are
  removed using the segmenter's output, not the ground truth. Each point carries its
  map-frame xyz (m, z above the floor) and its C object-class probabilities.
* :class:`CloudWindow` is a ring buffer of the last ``h = window`` frames:
  :func:`push_frame` overwrites the oldest one. ``Q = P h`` points. A slot whose ``stamp``
  is -1 is empty, whatever its arrays hold (:func:`reset_window` only marks the slots).
* :func:`fuse` max-fuses points that fall in the same ``voxel_size`` cube: one point
  per occupied voxel at the mean position of its members, with the element-wise
  maximum of their class probabilities (the paper's max fusion). The fused value of
  class c is the strongest evidence any member frame gave for c, each class on its own
  scale: the values need not sum to 1 (two frames voting chair 0.9 and couch 0.9 leave
  0.9 for both), so a threshold such as the discriminator's eta reads each class's own
  confidence. Output is sorted by voxel key, valid points first.
* :func:`local_cloud` fuses the last ``n`` frames of a window (``n = l + 1`` for the
  contrastive loss; all ``h`` for the discriminator's map).

Voxel keys pack (x, y, z) voxel indices into 31 bits (11, 11, 9 bits, i.e. about
+-51 m in x, y and +-12.8 m in z at 5 cm voxels); points outside that box are clipped
to its faces.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from ecl_jax.mapping.config import CloudConfig
from ecl_jax.mapping.projection import as_depth, check_pose, check_probs, hit_mask, map_points
from ecl_jax.render.camera import Camera

_BITS = (11, 11, 9)
SENTINEL = jnp.iinfo(jnp.int32).max  # key of invalid points: sorts last


@struct.dataclass
class FramePoints:
    """One frame's samples: ``xyz`` (P, 3) m, ``probs`` (P, C), ``valid`` (P,) bool."""

    xyz: jax.Array
    probs: jax.Array
    valid: jax.Array


@struct.dataclass
class CloudWindow:
    """Ring buffer of the last h frames: ``xyz`` (h, P, 3) f32, ``probs`` (h, P, C) f32,
    ``valid`` (h, P) bool, ``stamp`` (h,) int32 frame number of each slot (-1: empty),
    ``head`` () the slot written next, ``frames`` () frames pushed since the reset."""

    xyz: jax.Array
    probs: jax.Array
    valid: jax.Array
    stamp: jax.Array
    head: jax.Array
    frames: jax.Array


@struct.dataclass
class PointCloud:
    """A fused cloud of Q slots: ``xyz`` (Q, 3) m, ``probs`` (Q, C) in [0, 1], per class
    the largest probability any fused point gave it (not renormalised; 0 on invalid
    slots), ``valid`` (Q,) bool (valid points first), ``count`` (Q,) int32
    raw points fused into each."""

    xyz: jax.Array
    probs: jax.Array
    valid: jax.Array
    count: jax.Array

    @property
    def num_valid(self) -> jax.Array:
        return jnp.sum(self.valid.astype(jnp.int32), axis=-1)


def frame_points(depth: jax.Array, probs: jax.Array, pose: jax.Array, key: jax.Array, camera: Camera,
                 cfg: CloudConfig) -> FramePoints:
    """Samples one frame: ``depth`` (H, W[, 1]) m, ``probs`` (H, W, C + 1) (background
    last), ``pose`` (3,) map-frame (x, y, theta); uniform without replacement."""
    d = as_depth(depth, camera)
    probs = check_probs(probs, camera, cfg.num_classes)
    pose = check_pose(pose)
    c = cfg.num_classes
    eligible = hit_mask(d, camera) & (jnp.argmax(probs, axis=-1) != c)
    score = jnp.where(eligible, jax.random.uniform(key, eligible.shape), -1.0).reshape(-1)
    p = min(cfg.points_per_frame, score.size)
    top, index = jax.lax.top_k(score, p)
    pts = map_points(d, pose, camera).reshape(-1, 3)[index]
    cls = probs.reshape(-1, c + 1)[index, :c]
    valid = top >= 0.0
    if p < cfg.points_per_frame:  # fewer pixels than points: pad
        pad = cfg.points_per_frame - p
        pts, cls = jnp.pad(pts, ((0, pad), (0, 0))), jnp.pad(cls, ((0, pad), (0, 0)))
        valid = jnp.pad(valid, (0, pad))
    return FramePoints(xyz=jnp.where(valid[:, None], pts, 0.0), probs=jnp.where(valid[:, None], cls, 0.0), valid=valid)


def init_window(cfg: CloudConfig) -> CloudWindow:
    h, p, c = cfg.window, cfg.points_per_frame, cfg.num_classes
    return CloudWindow(xyz=jnp.zeros((h, p, 3), jnp.float32), probs=jnp.zeros((h, p, c), jnp.float32),
                       valid=jnp.zeros((h, p), bool), stamp=jnp.full((h,), -1, jnp.int32),
                       head=jnp.zeros((), jnp.int32), frames=jnp.zeros((), jnp.int32))


def reset_window(w: CloudWindow, reset: jax.Array, cfg: CloudConfig) -> CloudWindow:
    """``w`` emptied where the boolean ``reset`` is set: every slot marked empty (``stamp`` -1),
    the points left as they are (:func:`last_frames` reads an empty slot's points as invalid
    zeros), so a reset costs O(h) instead of a pass over the window's h P points."""
    return w.replace(stamp=jnp.where(reset, -1, w.stamp), head=jnp.where(reset, 0, w.head),
                     frames=jnp.where(reset, 0, w.frames))


def push_frame(w: CloudWindow, f: FramePoints) -> CloudWindow:
    """Writes ``f`` over the oldest frame (slot ``head``)."""
    h = w.stamp.shape[0]
    put = lambda buf, x: jax.lax.dynamic_update_index_in_dim(buf, x, w.head, 0)
    return CloudWindow(xyz=put(w.xyz, f.xyz), probs=put(w.probs, f.probs), valid=put(w.valid, f.valid),
                       stamp=w.stamp.at[w.head].set(w.frames), head=(w.head + 1) % h, frames=w.frames + 1)


def last_frames(w: CloudWindow, n: int) -> FramePoints:
    """The last ``n`` frames, newest first, flattened: (n P, ...) (empty slots invalid)."""
    h = w.stamp.shape[0]
    if not isinstance(n, int) or not 1 <= n <= h:
        raise ValueError(f"last_frames n={n!r}: must be an integer in [1, window={h}]")
    slots = (w.head - 1 - jnp.arange(n)) % h
    ok = ((w.stamp[slots] >= 0)[:, None] & w.valid[slots]).reshape(-1)
    xyz = w.xyz[slots].reshape(-1, 3)
    probs = w.probs[slots].reshape(ok.shape[0], -1)
    return FramePoints(xyz=jnp.where(ok[:, None], xyz, 0.0), probs=jnp.where(ok[:, None], probs, 0.0), valid=ok)


def voxel_keys(xyz: jax.Array, valid: jax.Array, voxel_size: float) -> jax.Array:
    """(Q,) int32 packed voxel keys, ``SENTINEL`` for invalid points."""
    v = jnp.floor(xyz / voxel_size).astype(jnp.int32)
    parts = []
    for axis, bits in enumerate(_BITS):
        half = 1 << (bits - 1)
        parts.append(jnp.clip(v[..., axis] + half, 0, (1 << bits) - 1))
    key = (parts[0] << (_BITS[1] + _BITS[2])) | (parts[1] << _BITS[2]) | parts[2]
    return jnp.where(valid, key, SENTINEL)


def fuse(points: FramePoints, voxel_size: float) -> PointCloud:
    """Max-fusion of (Q, ...) points per voxel (see the module docstring); output Q slots."""
    q = points.valid.shape[0]
    key = voxel_keys(points.xyz, points.valid, voxel_size)
    order = jnp.argsort(key)
    ks = key[order]
    xs, ps = points.xyz[order], points.probs[order]
    ok = ks != SENTINEL
    first = jnp.concatenate([jnp.ones((1,), bool), ks[1:] != ks[:-1]]) & ok
    seg = jnp.where(ok, jnp.cumsum(first) - 1, q)  # invalid points go to segment q: dropped
    # The members' count and position sums in one scatter (a scatter's cost on the GPU is its
    # indices' atomics, hardly its width); counts up to Q are exact in float32.
    sums = jax.ops.segment_sum(jnp.concatenate([ok.astype(jnp.float32)[:, None], xs], axis=1), seg, q,
                               indices_are_sorted=True)
    count = sums[:, 0].astype(jnp.int32)
    pmax = jax.ops.segment_max(ps, seg, q, indices_are_sorted=True)
    valid = count > 0
    probs = jnp.where(valid[:, None], pmax, 0.0)  # per-class maxima, not renormalised
    xyz = sums[:, 1:] / jnp.maximum(count, 1)[:, None].astype(jnp.float32)
    return PointCloud(xyz=xyz, probs=probs, valid=valid, count=count)


def local_cloud(w: CloudWindow, n: int, cfg: CloudConfig) -> PointCloud:
    """The fused cloud of the last ``n`` frames of the window: Q' = n P slots."""
    return fuse(last_frames(w, n), cfg.voxel_size)


def fused_cloud(w: CloudWindow, cfg: CloudConfig) -> PointCloud:
    """The fused cloud of the whole window (M3D): Q = h P slots."""
    return local_cloud(w, cfg.window, cfg)


def update_window(w: CloudWindow, depth: jax.Array, probs: jax.Array, pose: jax.Array, key: jax.Array,
                  camera: Camera, cfg: CloudConfig) -> CloudWindow:
    """Samples a frame and pushes it (the oldest frame drops out)."""
    return push_frame(w, frame_points(depth, probs, pose, key, camera, cfg))
