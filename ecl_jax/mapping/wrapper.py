"""An environment wrapper that carries M2D and M3D and updates them at every step.

    env = MappingWrapper(AutoResetWrapper(ObjectNavEnv(pool, episodes)), make_segmenter("noisy"))
    batched = VmapWrapper(env)                       # or wrap_for_training_with_maps(...)
    state = batched.step(state, actions)
    state.info["map2d"]    # Map2D, (B, S, S, K) uint8 grid ...
    state.info["map3d"]    # CloudWindow of the last h frames
    state.info["cloud"]    # fused PointCloud (CloudConfig.fuse_every_step)
    state.info["neighbours"]  # Neighbours (CloudConfig.neighbours_every_step)
    state.info["labels"]    # (B, H, W) uint8 the segmenter's most probable label of the latest frame

An agent that reads no 3-D map (the modular baselines: ``Agent.reads_cloud`` False) is played on
``wrapper.with_cloud(False)``, which keeps M2D and ``labels`` only: the frame sampling and
fusion of M3D are then not computed at all (``map3d``, ``cloud`` and ``neighbours`` are absent).

The maps use only what a policy may see: the observation's depth, pose (relative to
the episode start, so the map frame is the start frame) and the segmenter's output
on the semantic image; ``labels`` keeps the segmenter's most probable label of every pixel
of the latest frame (object classes, background last), so an agent can check its own
segmentation of what it sees now (the maps fuse every frame since the start). They
restart with every episode: a state whose ``info['steps']`` is 0 starts a fresh episode
(reset, or an auto-reset by :class:`~ecl_jax.sim.wrappers.AutoResetWrapper` underneath).
The segmenter's key is carried in ``info['map_key']``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State, Wrapper
from brax.envs.wrappers.training import VmapWrapper

from ecl_jax.mapping import cloud as cloud_lib
from ecl_jax.mapping import map2d as map2d_lib
from ecl_jax.mapping.config import CloudConfig, MapConfig
from ecl_jax.mapping.neighbours import knn_grid
from ecl_jax.perception.segmenter import Segmenter

_KEY_SALT = 0x6D6170  # "map"


class MappingWrapper(Wrapper):
    """Adds ``map2d``, ``map3d``, ``labels`` (and the fused ``cloud``, ``neighbours``) to
    ``state.info``.

    ``cloud``: keep M3D (``map3d``, and ``cloud``, ``neighbours`` as ``cloud_cfg`` says); without
    it only M2D and ``labels``.

    Raises ``ValueError`` at construction when the map cannot hold the environment's
    scenes from every episode start (needs ``env.pool`` and ``env.episodes``), or is
    smaller than the camera's view.
    """

    def __init__(self, env, segmenter: Segmenter, map_cfg: "MapConfig | None" = None,
                 cloud_cfg: "CloudConfig | None" = None, cloud: bool = True):
        super().__init__(env)
        if not isinstance(cloud, bool):
            raise ValueError(f"MappingWrapper cloud={cloud!r}: must be True or False")
        self.segmenter = segmenter
        self.map_cfg = map_cfg or MapConfig()
        self.cloud_cfg = cloud_cfg or CloudConfig()
        self.cloud = cloud
        self.camera = env.camera
        pool, episodes = getattr(env, "pool", None), getattr(env, "episodes", None)
        if pool is not None and episodes is not None:
            map2d_lib.check_map_covers(pool.navigation.bounds, episodes.start, episodes.scene, self.map_cfg)
        map2d_lib.check_map2d_fits(self.camera, self.map_cfg)

    def with_cloud(self, cloud: bool) -> "MappingWrapper":
        """This wrapper over the same env, segmenter and configs, keeping M3D or not (``cloud``)."""
        return MappingWrapper(self.env, self.segmenter, self.map_cfg, self.cloud_cfg, cloud=cloud)

    def init_maps(self) -> dict:
        """Empty maps (one environment)."""
        maps = {"map2d": map2d_lib.init_map2d(self.map_cfg)}
        if self.cloud:
            maps["map3d"] = cloud_lib.init_window(self.cloud_cfg)
        return maps

    def update_maps(self, maps: dict, obs: dict, key: jax.Array) -> dict:
        """Segments ``obs`` and adds it to the maps (one environment); returns the new
        ``map2d``, the frame's ``labels`` (H, W) uint8 and, with ``cloud``, ``map3d`` and as
        configured ``cloud`` and ``neighbours``."""
        k_seg, k_pts = jax.random.split(key)
        probs = self.segmenter(obs, k_seg)
        m2 = map2d_lib.update_map2d(maps["map2d"], obs["depth"], probs, obs["pose"], self.camera, self.map_cfg)
        labels = jnp.argmax(probs, axis=-1).astype(jnp.uint8)
        out = {"map2d": m2, "labels": labels}
        if not self.cloud:
            return out
        out["map3d"] = cloud_lib.update_window(maps["map3d"], obs["depth"], probs, obs["pose"], k_pts, self.camera,
                                               self.cloud_cfg)
        m3 = out["map3d"]
        cfg = self.cloud_cfg
        if cfg.fuse_every_step or cfg.neighbours_every_step:
            fused = cloud_lib.fused_cloud(m3, cfg)
            if cfg.fuse_every_step:
                out["cloud"] = fused
            if cfg.neighbours_every_step:
                out["neighbours"] = knn_grid(fused.xyz, fused.valid, cfg.neighbours, cell=cfg.knn_cell)
        return out

    def reset(self, rng: jax.Array) -> State:
        return self._with_maps(self.env.reset(rng), jax.random.fold_in(rng, _KEY_SALT))

    def reset_to(self, episode_index, rng: jax.Array) -> State:
        """Starts episode ``episode_index`` (environments with ``reset_to``), maps keyed by ``rng``."""
        return self._with_maps(self.env.reset_to(episode_index), jax.random.fold_in(rng, _KEY_SALT))

    def _with_maps(self, state: State, rng: jax.Array) -> State:
        key, sub = jax.random.split(rng)
        maps = self.update_maps(self.init_maps(), state.obs, sub)
        return state.replace(info=dict(state.info, map_key=key, **maps))

    def step(self, state: State, action: jax.Array) -> State:
        nstate = self.env.step(state, action)
        fresh = nstate.info["steps"] == 0
        maps = {"map2d": map2d_lib.reset_map2d(state.info["map2d"], fresh)}
        if self.cloud:
            maps["map3d"] = cloud_lib.reset_window(state.info["map3d"], fresh, self.cloud_cfg)
        key, sub = jax.random.split(state.info["map_key"])
        maps = self.update_maps(maps, nstate.obs, sub)
        info = dict(nstate.info, map_key=key, **maps)
        return nstate.replace(info=info)


def wrap_for_training_with_maps(env, segmenter: Segmenter, map_cfg: "MapConfig | None" = None,
                                cloud_cfg: "CloudConfig | None" = None, cloud: bool = True) -> Wrapper:
    """Fresh-episode auto-reset, then maps, then batching: ``reset(keys (B,))``, ``step(state, actions (B,))``."""
    from ecl_jax.sim.wrappers import AutoResetWrapper

    return VmapWrapper(MappingWrapper(AutoResetWrapper(env), segmenter, map_cfg, cloud_cfg, cloud))
