"""Scene pools: S scenes stacked into one on-device pytree for ``vmap``.

Every scene of a pool is compiled with the same geom-slot layout
(:func:`ecl_jax.scenes.mjcf.layout_of`), so the stacked ``mjx.Model`` has one set of
static fields and array fields with a leading scene axis. An environment picks
its scene with :meth:`ScenePool.scene`, which indexes every array leaf; under
``vmap`` over environments that index is a per-environment gather.

Grid convention (navigation ground truth, 5 cm cells by default): cell ``[i, j]``
(row i, column j) has its centre at
``x = grid_origin[0] + (j + 0.5) * cell_size``, ``y = grid_origin[1] + (i + 0.5) * cell_size``.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from ecl_jax.scenes.house import House
from ecl_jax.scenes.mjcf import compile_house, layout_of, slot_assignment


@struct.dataclass
class SceneGeometry:
    """World-frame geometry of one scene (or, with a leading axis, of many).

    Shapes for one scene with G geom slots: ``geom_xpos`` (G, 3) m, ``geom_xmat``
    (G, 3, 3) rotation (columns are the geom's local axes in world frame),
    ``geom_size`` (G, 3) m, ``geom_rgba`` (G, 4), ``geom_class`` / ``geom_instance``
    (G,) int32, ``geom_enabled`` (G,) bool. ``geom_type`` is static: a tuple of
    mjtGeom codes shared by every scene of a pool.
    """

    geom_xpos: jax.Array
    geom_xmat: jax.Array
    geom_size: jax.Array
    geom_rgba: jax.Array
    geom_class: jax.Array
    geom_instance: jax.Array
    geom_enabled: jax.Array
    geom_type: tuple = struct.field(pytree_node=False)

    @property
    def num_geoms(self) -> int:
        return len(self.geom_type)


@struct.dataclass
class SceneNavigation:
    """Privileged navigation ground truth of one scene (or many, leading axis S).

    ``navigable`` (H, W) bool: cells where the agent's centre may stand and that
    belong to the scene's main connected component. ``goal_distance``
    (NUM_GOAL_CATEGORIES, H, W) float32, metres: geodesic distance to the success
    region of each goal category (``inf`` where unreachable or the category is
    absent). ``goal_present`` (NUM_GOAL_CATEGORIES,) bool. ``grid_origin`` (2,) m.
    ``bounds`` (4,) m: xmin, ymin, xmax, ymax of the outer walls.
    """

    navigable: jax.Array
    goal_distance: jax.Array
    goal_present: jax.Array
    grid_origin: jax.Array
    bounds: jax.Array
    cell_size: float = struct.field(pytree_node=False, default=0.05)


@struct.dataclass
class ScenePool:
    """S scenes: a stacked ``mjx.Model`` plus geometry and navigation arrays."""

    model: mjx.Model
    geometry: SceneGeometry
    navigation: SceneNavigation
    # Identifies the scenes (their contents, layout and config): episode files check it.
    fingerprint: str = struct.field(pytree_node=False, default="")

    @property
    def num_scenes(self) -> int:
        return int(self.geometry.geom_class.shape[0])

    def scene(self, index) -> "ScenePool":
        """The scene at ``index`` (a traced int is fine), without the leading axis."""
        return jax.tree.map(lambda x: x[index], self)

    def check_index(self, index) -> None:
        """Raises ``ValueError`` for a concrete scene index outside the pool."""
        idx = np.asarray(index)
        if idx.size and (idx.min() < 0 or idx.max() >= self.num_scenes):
            raise ValueError(f"scene index {idx.tolist()} outside the pool of {self.num_scenes} scenes (0..{self.num_scenes - 1})")


def _put(model: mujoco.MjModel) -> mjx.Model:
    # On this process's device: MJX's default, jax.devices()[0], is another host's device on
    # every process but the first of a multi-host run.
    return mjx.put_model(model, device=jax.local_devices()[0])


def stack_models(models: Sequence[mjx.Model]) -> mjx.Model:
    """Stacks MJX models that share a geom layout into one with a leading axis.

    Two static fields depend on a scene's geom values: the hfield bounding radius
    (used by hfield collisions alone), replaced by its maximum over models, and
    the "geom frame equals body frame" shortcut flags, set to "no shortcut" (0),
    which is always correct.
    """
    rbound = np.max(np.stack([m._impl.geom_rbound_hfield for m in models]), axis=0)
    sameframe = np.zeros_like(models[0].geom_sameframe)
    models = [m.tree_replace({"_impl.geom_rbound_hfield": rbound, "geom_sameframe": sameframe}) for m in models]
    reference = jax.tree_util.tree_structure(models[0])
    for k, m in enumerate(models[1:], start=1):
        if jax.tree_util.tree_structure(m) != reference:
            raise ValueError(f"scene {k} does not share the static MJX fields of scene 0: compile every scene with the same layout")
    # Stacked on the host, then put on the device once: jnp.stack would compile a program per
    # leaf shape (some fifty, seconds on a CPU).
    device = jax.local_devices()[0]
    return jax.tree.map(lambda *xs: jax.device_put(np.stack([np.asarray(x) for x in xs]), device), *models)


def geometry_from_models(mj_models: Sequence[mujoco.MjModel], houses: Sequence[House], layout) -> tuple[mjx.Model, SceneGeometry]:
    """Stacked mjx.Model and world-frame geometry from MuJoCo's forward kinematics (the C
    library's ``mj_kinematics``, in float64 then rounded to float32: MJX's would trace and compile
    a program for each geom layout, seconds per pool)."""
    mx = stack_models([_put(m) for m in mj_models])
    geom_xpos, geom_xmat = [], []
    for m in mj_models:
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        geom_xpos.append(d.geom_xpos.copy())
        geom_xmat.append(d.geom_xmat.reshape(-1, 3, 3).copy())
    num_slots = mj_models[0].ngeom
    geom_class = np.zeros((len(houses), num_slots), np.int32)
    geom_instance = np.zeros((len(houses), num_slots), np.int32)
    geom_enabled = np.zeros((len(houses), num_slots), bool)
    for s, house in enumerate(houses):
        slots = slot_assignment(house, layout)
        geom_class[s, slots] = house.geom_class
        geom_instance[s, slots] = house.geom_instance
        geom_enabled[s, slots] = True
    geometry = SceneGeometry(
        geom_xpos=jnp.asarray(np.stack(geom_xpos), jnp.float32),
        geom_xmat=jnp.asarray(np.stack(geom_xmat), jnp.float32),
        geom_size=mx.geom_size.astype(jnp.float32),
        geom_rgba=mx.geom_rgba.astype(jnp.float32),
        geom_class=jnp.asarray(geom_class),
        geom_instance=jnp.asarray(geom_instance),
        geom_enabled=jnp.asarray(geom_enabled),
        geom_type=tuple(int(t) for t in mj_models[0].geom_type),
    )
    return mx, geometry


def make_pool(houses: Sequence[House], cfg, layout: "dict[str, int] | None" = None,
              navigation: "Sequence[dict] | None" = None) -> ScenePool:
    """Stacks ``houses`` into a :class:`ScenePool` on the default device.

    ``cfg`` is the :class:`~ecl_jax.scenes.config.HouseConfig` whose grid shape and
    agent size define the navigation ground truth; ``layout`` defaults to the
    smallest one holding every house; ``navigation`` (one dict per house, from
    :func:`~ecl_jax.scenes.navigation.navigation_ground_truth`) is computed when
    not given.
    """
    from ecl_jax.scenes.navigation import navigation_ground_truth

    if not houses:
        raise ValueError("make_pool needs at least one house")
    layout = layout_of(houses) if layout is None else layout
    mj_models = [compile_house(h, layout) for h in houses]
    model, geometry = geometry_from_models(mj_models, houses, layout)
    nav = list(navigation) if navigation is not None else [navigation_ground_truth(h, cfg) for h in houses]
    stacked = {k: jnp.asarray(np.stack([n[k] for n in nav])) for k in nav[0]}
    return ScenePool(model=model, geometry=geometry,
                     navigation=SceneNavigation(**stacked, cell_size=float(cfg.cell_size)),
                     fingerprint=pool_fingerprint(houses, cfg, layout, nav))


def pool_fingerprint(houses: Sequence[House], cfg, layout, navigation: Sequence[dict]) -> str:
    """A short hash of the scenes' contents (each scene's house arrays and navigation grid,
    :func:`~ecl_jax.scenes.io.scene_identity`), layout and config: an episode file made for
    one pool is refused by any pool whose houses, grids or config differ. The same scenes give
    the same fingerprint generated in memory or loaded from a directory."""
    import hashlib
    import json

    from ecl_jax.scenes.io import scene_identity

    payload = json.dumps({"scenes": [scene_identity(h, n, cfg) for h, n in zip(houses, navigation)],
                          "layout": layout, "config": cfg.to_dict()}, sort_keys=True)
    return hashlib.sha1(payload.encode()).hexdigest()[:16]
