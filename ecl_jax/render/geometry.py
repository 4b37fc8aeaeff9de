"""Scene geometry for the renderer straight from MJX: poses from ``mjx.Data``,
sizes, colours and types from ``mjx.Model``."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from ecl_jax.scenes.pool import SceneGeometry


def geometry_from_mjx(model: mjx.Model, data: mjx.Data, geom_class=None, geom_instance=None,
                      geom_enabled=None) -> SceneGeometry:
    """A :class:`SceneGeometry` of the geoms of ``model`` posed by ``data`` (after kinematics).

    ``geom_class`` / ``geom_instance`` (G,) default to zeros (mjx.Model drops
    ``geom_user``; read labels with :func:`ecl_jax.scenes.mjcf.labels_from_model`).
    ``geom_enabled`` defaults to "alpha > 0", the visibility rule of ``mj_ray``.
    """
    num = int(model.ngeom)
    zeros = jnp.zeros((num,), jnp.int32)
    rgba = jnp.asarray(model.geom_rgba, jnp.float32)
    return SceneGeometry(
        geom_xpos=jnp.asarray(data.geom_xpos, jnp.float32),
        geom_xmat=jnp.asarray(data.geom_xmat, jnp.float32).reshape(num, 3, 3),
        geom_size=jnp.asarray(model.geom_size, jnp.float32),
        geom_rgba=rgba,
        geom_class=zeros if geom_class is None else jnp.asarray(geom_class, jnp.int32),
        geom_instance=zeros if geom_instance is None else jnp.asarray(geom_instance, jnp.int32),
        geom_enabled=(rgba[:, 3] > 0) if geom_enabled is None else jnp.asarray(geom_enabled, bool),
        geom_type=tuple(int(t) for t in np.asarray(model.geom_type)),
    )
