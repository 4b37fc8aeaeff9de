"""Depth back-projection in the map frame, with the conventions of :mod:`ecl_jax.render.camera`.

The **map frame** is the episode-start frame in which the observation pose
``(x, y, theta)`` is given (x forward at the start, y left, z up from the floor,
metres). The camera sits at ``(x, y, mount_height)`` turned by ``theta`` about z;
pixel ``(i, j)`` looks along camera-frame ``(1, u_j, v_i)`` and its z-depth ``d``
puts the hit at ``d (1, u_j, v_i)`` in the camera frame.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ecl_jax.render.camera import Camera


def as_depth(depth: jax.Array, camera: Camera) -> jax.Array:
    """(H, W) float32 z-depth from (H, W) or (H, W, 1); checks the shape against ``camera``."""
    depth = jnp.asarray(depth, jnp.float32)
    if depth.ndim == 3 and depth.shape[-1] == 1:
        depth = depth[..., 0]
    if depth.shape != camera.shape:
        raise ValueError(f"depth.shape={tuple(depth.shape)}: must be (H, W) or (H, W, 1) with (H, W) = {camera.shape} "
                         "(the camera's resolution)")
    return depth


def check_probs(probs: jax.Array, camera: Camera, num_classes: int) -> jax.Array:
    """(H, W, C + 1) float32 class probabilities; raises ``ValueError`` on a wrong shape."""
    probs = jnp.asarray(probs)
    if probs.ndim != 3 or probs.shape[-1] != num_classes + 1:
        raise ValueError(f"probs.shape[-1]={probs.shape[-1] if probs.ndim else None} (shape {tuple(probs.shape)}): "
                         f"must be C + 1 = {num_classes + 1} ({num_classes} object classes, then background)")
    if probs.shape[:2] != camera.shape:
        raise ValueError(f"probs.shape={tuple(probs.shape)}: must be (H, W, C + 1) with (H, W) = {camera.shape}")
    return probs.astype(jnp.float32)


def check_pose(pose: jax.Array) -> jax.Array:
    pose = jnp.asarray(pose, jnp.float32)
    if pose.shape != (3,):
        raise ValueError(f"pose.shape={tuple(pose.shape)}: must be (3,) = (x m, y m, theta rad) in the map frame")
    return pose


def camera_points(depth: jax.Array, camera: Camera) -> jax.Array:
    """(H, W, 3) camera-frame points ``d (1, u, v)`` (forward, left, up from the camera)."""
    u, v = camera.pixel_tangents()
    d = as_depth(depth, camera)
    return jnp.stack([d, d * jnp.asarray(u, jnp.float32), d * jnp.asarray(v, jnp.float32)], axis=-1)


def map_points(depth: jax.Array, pose: jax.Array, camera: Camera) -> jax.Array:
    """(H, W, 3) points in the map frame: x, y from the pose, z the height above the floor."""
    p = camera_points(depth, camera)
    pose = check_pose(pose)
    c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
    x = pose[0] + c * p[..., 0] - s * p[..., 1]
    y = pose[1] + s * p[..., 0] + c * p[..., 1]
    z = camera.mount_height + p[..., 2]
    return jnp.stack([x, y, z], axis=-1)


def hit_mask(depth: jax.Array, camera: Camera) -> jax.Array:
    """(H, W) bool: pixels that hit a surface (depth below ``max_depth``; no hit reads ``max_depth``)."""
    return as_depth(depth, camera) < camera.max_depth - 1e-4
