"""The mapping wrapper under jit and vmap (with auto-reset), and map export."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ecl_jax.mapping import (
    CloudConfig,
    MapConfig,
    MappingWrapper,
    fused_cloud,
    init_map2d,
    knn_brute,
    map2d_image,
    save_cloud_ply,
    save_map2d_png,
    update_map2d,
)
from ecl_jax.perception import make_segmenter, oracle
from ecl_jax.perception.segmenter import BACKGROUND, label_table
from ecl_jax.sim import motion

MAP = MapConfig(size=272, cell_size=0.05, explored_range=3.0)
CLOUD = CloudConfig(points_per_frame=32, window=4, neighbours_every_step=True)


@pytest.fixture(scope="module")
def env():
    from test_env import CFG, tiny_room

    from ecl_jax.scenes.classes import goal_index
    from ecl_jax.scenes.pool import make_pool
    from ecl_jax.sim.env import EnvConfig, ObjectNavEnv
    from ecl_jax.sim.episodes import EpisodeSet

    pool = make_pool([tiny_room()], CFG)
    episodes = EpisodeSet(scene=jnp.zeros(2, jnp.int32),
                          start=jnp.asarray([[0.6, 1.5, 0.0], [3.0, 1.2, np.pi / 2]], jnp.float32),
                          goal=jnp.full(2, goal_index("bed"), jnp.int32),
                          optimal_length=jnp.asarray([2.0, 0.1], jnp.float32), pool_fingerprint=pool.fingerprint)
    return ObjectNavEnv(pool, episodes, EnvConfig(height=16, width=16, max_steps=5, min_visible_pixels=4))


@pytest.fixture(scope="module")
def rollout(env):
    """Four batched environments, oracle segmenter, through auto-reset."""
    from brax.envs.wrappers.training import VmapWrapper

    from ecl_jax.sim.wrappers import AutoResetWrapper

    mapper = MappingWrapper(AutoResetWrapper(env), oracle, MAP, CLOUD)
    batched = VmapWrapper(mapper)
    step = jax.jit(chex.assert_max_traces(batched.step, n=1))
    states = [jax.jit(batched.reset)(jax.random.split(jax.random.PRNGKey(0), 4))]
    for action in [motion.MOVE_FORWARD, motion.TURN_LEFT, motion.MOVE_FORWARD, motion.TURN_RIGHT, motion.STOP,
                   motion.MOVE_FORWARD]:
        states.append(step(states[-1], jnp.full((4,), action, jnp.int32)))
    chex.clear_trace_counter()
    return mapper, states


def test_wrapper_updates_both_maps_every_step(rollout):
    mapper, states = rollout
    s = states[4]
    for key in ("map2d", "map3d", "cloud", "neighbours", "map_key", "labels"):
        assert key in s.info
    # The latest frame's labels: the oracle's are the truth's, through the class table in numpy.
    expected = label_table()[np.asarray(s.obs["semantic"])]
    np.testing.assert_array_equal(np.asarray(s.info["labels"]), expected)
    assert s.info["labels"].dtype == jnp.uint8 and (expected != BACKGROUND).any()  # some object is in view
    chex.assert_shape(s.info["map2d"].grid, (4, MAP.size, MAP.size, MAP.num_channels))
    assert s.info["map2d"].grid.dtype == jnp.uint8
    chex.assert_shape(s.info["cloud"].xyz, (4, CLOUD.num_points, 3))
    np.testing.assert_array_equal(np.asarray(s.info["map2d"].steps), [5] * 4)
    np.testing.assert_array_equal(np.asarray(s.info["map3d"].frames), [4 + 1] * 4)
    explored = [int(jnp.sum(st.info["map2d"].grid[0, ..., 1] > 0)) for st in states[:5]]
    assert all(b >= a for a, b in zip(explored, explored[1:])) and explored[-1] > explored[0]
    # The neighbours in the state are the exact k-NN of the fused cloud.
    one = jax.tree.map(lambda x: x[0], s.info["cloud"])
    ref = knn_brute(one.xyz, one.valid, CLOUD.neighbours)
    got = jax.tree.map(lambda x: x[0], s.info["neighbours"])
    np.testing.assert_array_equal(np.asarray(got.valid), np.asarray(ref.valid))
    np.testing.assert_allclose(np.where(ref.valid, got.distance, 0), np.where(ref.valid, ref.distance, 0), atol=1e-6)
    # The fused cloud is the window's.
    again = fused_cloud(jax.tree.map(lambda x: x[0], s.info["map3d"]), CLOUD)
    np.testing.assert_allclose(np.asarray(again.xyz), np.asarray(one.xyz))


def test_without_the_cloud_the_2d_map_and_labels_are_the_same_and_m3d_is_skipped(rollout, env):
    from ecl_jax.agents import get_agent
    from ecl_jax.agents.modular import ModularConfig
    from ecl_jax.discriminator.agent import make_ecl_agent
    from ecl_jax.discriminator.config import DiscriminatorConfig

    mapper, states = rollout
    flat = mapper.with_cloud(False)
    assert (flat.cloud, mapper.cloud) == (False, True) and flat.map_cfg == mapper.map_cfg
    assert set(flat.init_maps()) == {"map2d"}
    # The rollout's step 3 -> 4 (no episode starts there) redone for env 0 by the wrapper without M3D.
    before, after = (jax.tree.map(lambda x: x[0], st) for st in (states[3], states[4]))
    out = jax.jit(flat.update_maps)({"map2d": before.info["map2d"]}, after.obs, jax.random.PRNGKey(0))
    assert set(out) == {"map2d", "labels"}
    np.testing.assert_array_equal(np.asarray(out["map2d"].grid), np.asarray(after.info["map2d"].grid))
    np.testing.assert_array_equal(np.asarray(out["labels"]), np.asarray(after.info["labels"]))
    assert get_agent("fbe", flat).reads_cloud is False and get_agent("random", flat).reads_cloud is False
    with pytest.raises(ValueError, match="cloud=True"):
        make_ecl_agent(flat, DiscriminatorConfig(), ModularConfig())
    with pytest.raises(ValueError, match="cloud="):
        MappingWrapper(env, oracle, MAP, CLOUD, cloud=1)


def test_maps_restart_with_each_auto_reset_episode(rollout, env):
    mapper, states = rollout
    s = states[5]  # everyone called STOP at the previous step: fresh episodes
    assert np.all(np.asarray(s.done) == 1.0) and np.all(np.asarray(s.info["steps"]) == 0)
    np.testing.assert_array_equal(np.asarray(s.info["map2d"].steps), [1] * 4)
    np.testing.assert_array_equal(np.asarray(s.info["map3d"].frames), [1] * 4)
    for b in range(4):
        obs = jax.tree.map(lambda x: x[b], s.obs)
        fresh = update_map2d(init_map2d(MAP), obs["depth"], oracle({"semantic": obs["semantic"], "depth": obs["depth"]}), obs["pose"],
                             env.camera, MAP)
        np.testing.assert_array_equal(np.asarray(s.info["map2d"].grid[b]), np.asarray(fresh.grid))
    nxt = states[6]
    np.testing.assert_array_equal(np.asarray(nxt.info["map2d"].steps), [2] * 4)


def test_update_maps_compiles_once_and_noisy_segmenter_runs(env):
    mapper = MappingWrapper(env, make_segmenter("noisy"), MAP, CloudConfig(points_per_frame=16, window=2))
    update = jax.jit(chex.assert_max_traces(mapper.update_maps, n=1))
    state = jax.jit(env.reset_to)(0)
    maps = mapper.init_maps()
    for t in range(3):
        maps = update(maps, state.obs, jax.random.PRNGKey(t))
        maps = {"map2d": maps["map2d"], "map3d": maps["map3d"]}
    chex.clear_trace_counter()
    assert int(maps["map2d"].steps) == 3 and int(maps["map3d"].frames) == 3


def test_map_too_small_for_the_scene_raises(env):
    with pytest.raises(ValueError, match=r"MapConfig.size=64: too small for the scenes.*size >= \d+ cells"):
        MappingWrapper(env, oracle, MapConfig(size=64, explored_range=1.0))
    with pytest.raises(ValueError, match="MapConfig.size=160: must be at least"):
        MappingWrapper(env, oracle, MapConfig(size=160, explored_range=5.0))


def test_export_ply_and_png(rollout, tmp_path):
    import trimesh
    from PIL import Image

    from ecl_jax.scenes.classes import CLASS_COLORS, OBJECT_CATEGORIES

    _, states = rollout
    s = jax.tree.map(lambda x: x[0], states[4].info)
    cloud = s["cloud"]
    path = save_cloud_ply(cloud, str(tmp_path / "m3d.ply"))
    loaded = trimesh.load(path)
    n = int(cloud.num_valid)
    assert n > 0 and len(loaded.vertices) == n
    np.testing.assert_allclose(np.asarray(loaded.vertices), np.asarray(cloud.xyz)[:n], atol=1e-6)
    label = np.asarray(cloud.probs)[:n].argmax(1)
    np.testing.assert_array_equal(np.asarray(loaded.colors)[:, :3], [CLASS_COLORS[OBJECT_CATEGORIES[k]] for k in label])
    png = save_map2d_png(s["map2d"], MAP, str(tmp_path / "m2d.png"))
    img = np.asarray(Image.open(png))
    assert img.ndim == 3 and img.shape[2] == 3 and 10 < img.shape[0] < MAP.size
    full = map2d_image(s["map2d"], MAP, crop=False)
    assert full.shape == (MAP.size, MAP.size, 3)
    with pytest.raises(ValueError, match="pass one environment"):
        map2d_image(states[4].info["map2d"], MAP)
