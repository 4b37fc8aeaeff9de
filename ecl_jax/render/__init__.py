"""Cameras and the JAX raycaster (depth, semantic, instance, RGB).

    camera = Camera(height=128, width=128)              # HFOV 79 deg, 0.88 m, depth 0.5-5 m
    render = make_renderer(camera, pool.geometry.geom_type)
    frames = jax.jit(jax.vmap(render))(geometry_batch, poses)   # poses (B, 3): x, y, yaw

Conventions (axes, pixel centres, z-depth) are in :mod:`ecl_jax.render.camera`,
the algorithm in :mod:`ecl_jax.render.raycast`.
"""

from ecl_jax.render.camera import Camera, camera_json, camera_pose
from ecl_jax.render.geometry import geometry_from_mjx
from ecl_jax.render.raycast import SUPPORTED_GEOM_TYPES, Frame, RenderConfig, check_geom_types, make_renderer

__all__ = [
    "Camera",
    "Frame",
    "RenderConfig",
    "SUPPORTED_GEOM_TYPES",
    "camera_json",
    "camera_pose",
    "check_geom_types",
    "geometry_from_mjx",
    "make_renderer",
]
