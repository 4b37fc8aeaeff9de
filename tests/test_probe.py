"""The linear probe of ecl_jax.pretrain.probe: AP against hand-computed values, the probe
against features that do and do not carry the labels, and the random-walk frames it reads."""

from __future__ import annotations

import chex
import jax
import numpy as np
import pytest

from ecl_jax.perception.segmenter import NUM_OBJECT_CLASSES
from ecl_jax.pretrain import build_env, tiny_config
from ecl_jax.pretrain.probe import average_precision, collect_probe_frames, encode_frames, probe


def test_average_precision_hand_computed():
    # Ranked: + - + -  -> precisions at the positives 1/1 and 2/3.
    assert average_precision(np.array([0.9, 0.8, 0.7, 0.6]), np.array([1, 0, 1, 0], bool)) == pytest.approx(5 / 6)
    # Ranked: - + + -> 1/2 and 2/3; the order of the inputs does not matter.
    assert average_precision(np.array([0.2, 0.9, 0.5]), np.array([1, 0, 1], bool)) == pytest.approx((1 / 2 + 2 / 3) / 2)
    assert average_precision(np.arange(5.0), np.arange(5) >= 3) == 1.0
    assert np.isnan(average_precision(np.arange(3.0), np.zeros(3, bool)))
    with pytest.raises(ValueError, match="scores"):
        average_precision(np.arange(3.0), np.zeros(4, bool))


def test_probe_finds_labels_that_features_carry():
    rng = np.random.default_rng(0)
    labels = rng.random((600, 5)) < 0.3
    carried = labels @ rng.normal(size=(5, 16)) + 0.1 * rng.normal(size=(600, 16))
    unrelated = rng.normal(size=(600, 16))
    train, test = slice(0, 400), slice(400, 600)
    good = probe(carried[train], labels[train], carried[test], labels[test])
    bad = probe(unrelated[train], labels[train], unrelated[test], labels[test])
    assert good["map"] > 0.95, good
    assert abs(bad["map"] - bad["prevalence"]) < 0.12 and good["map"] > bad["map"] + 0.4, bad
    np.testing.assert_array_equal(good["positives"], labels[test].sum(0))


def test_encode_frames_pads_the_last_batch_and_compiles_once_per_module():
    """Frames in batches of 3 (the last one padded) give the features of one unbatched call, and
    a second set of variables reuses the program: they are an argument, not its constants."""
    import flax.linen as nn

    from ecl_jax.pretrain.probe import _encode_fn

    module = nn.Dense(4, name="probe_test_dense")
    rgb = np.random.default_rng(0).integers(0, 256, (7, 2, 2, 3), np.uint8)
    for seed in (0, 1):
        variables = module.init(jax.random.key(seed), np.zeros((1, 2, 2, 3), np.float32))
        got = encode_frames(module, variables, rgb, batch=3)
        assert got.shape == (7, 2, 2, 4) and got.dtype == np.float32
        want = module.apply(variables, rgb.astype(np.float32) / 255.0)
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)
    assert _encode_fn(module)._cache_size() == 1


@pytest.fixture(scope="module")
def tiny_env():
    """The tiny preset's exploration env, shared so that compiled rollouts are reused."""
    return build_env(tiny_config())


def test_collect_probe_frames_shapes_counts_and_determinism(tiny_env):
    cfg, env = tiny_config(), tiny_env
    key = jax.random.key(3)
    rgb, counts = collect_probe_frames(env, num_envs=2, steps=12, stride=3, key=key)
    h, w = cfg.env.height, cfg.env.width
    assert rgb.shape == (2 * 4, h, w, 3) and rgb.dtype == np.uint8
    assert counts.shape == (8, NUM_OBJECT_CLASSES)
    assert (counts >= 0).all() and (counts.sum(1) <= h * w).all() and counts.sum() > 0
    again = collect_probe_frames(env, num_envs=2, steps=12, stride=3, key=key)
    np.testing.assert_array_equal(again[0], rgb)
    np.testing.assert_array_equal(again[1], counts)
    with pytest.raises(ValueError, match="stride"):
        collect_probe_frames(env, num_envs=2, steps=2, stride=3, key=key)
    with pytest.raises(ValueError, match="num_envs"):
        collect_probe_frames(env, num_envs=0, steps=2, stride=1, key=key)


def test_scripted_policies_do_what_they_say(tiny_env):
    from ecl_jax.pretrain.env import EXPLORE_ACTIONS
    from ecl_jax.pretrain.scripted import POLICIES, scripted_step
    from ecl_jax.sim.motion import MOVE_FORWARD, TURN_LEFT

    env = tiny_env
    num_envs, steps = 3, 60

    def rollout(key, policy):
        state = jax.vmap(env.reset)(jax.random.split(key, num_envs))

        def step(carry, k):
            state, turns, action, collided = scripted_step(env, policy, *carry, k)
            return (state, turns), (action, collided, state.obs["pose"][:, :2])

        carry = (state, jax.numpy.zeros(num_envs, jax.numpy.int32))
        return jax.lax.scan(step, carry, jax.random.split(jax.random.key(1), steps))[1]

    named = jax.jit(rollout, static_argnums=1)
    runs = {p: [np.asarray(x) for x in named(jax.random.key(0), p)] for p in POLICIES}
    # A traced index into POLICIES takes the same actions, with one compile for all four.
    by_index = jax.jit(chex.assert_max_traces(rollout, n=1))
    for i, p in enumerate(POLICIES):
        action, collided, _ = by_index(jax.random.key(0), jax.numpy.int32(i))
        np.testing.assert_array_equal(action, runs[p][0], err_msg=p)
        np.testing.assert_array_equal(collided, runs[p][1], err_msg=p)
    action, collided, _ = runs["walk"]
    assert set(np.unique(action)) == set(np.asarray(EXPLORE_ACTIONS).tolist())
    action, collided, xy = runs["spin"]
    assert (action == TURN_LEFT).all() and not collided.any() and np.ptp(xy, axis=0).max() < 1e-5
    action, collided, _ = runs["forward"]
    assert 0.6 < (action == MOVE_FORWARD).mean() < 0.95
    # The bouncer goes forward until a step collides, then turns 1-6 times one way.
    action, collided, _ = runs["bounce"]
    assert collided.any(0).all(), "every bouncer should meet a wall in 60 steps of a small house"
    np.testing.assert_array_equal(collided, collided & (action == MOVE_FORWARD))
    for b in range(num_envs):
        t = 0
        while t < steps:
            assert action[t, b] == MOVE_FORWARD, (t, b, action[:, b])
            if collided[t, b]:
                n = 0
                while t + 1 + n < steps and action[t + 1 + n, b] != MOVE_FORWARD:
                    assert action[t + 1 + n, b] == action[t + 1, b], (t, b, action[:, b])
                    n += 1
                assert 1 <= n <= 6 or t + 1 + n == steps, (t, b, n, action[:, b])
                t += n
            t += 1
    with pytest.raises(ValueError, match="policy"):
        scripted_step(env, "fly", None, None, None)


def test_collect_probe_frames_of_the_bouncer(tiny_env):
    env = tiny_env
    key = jax.random.key(3)
    walk = collect_probe_frames(env, num_envs=2, steps=12, stride=3, key=key)
    bounce = collect_probe_frames(env, num_envs=2, steps=12, stride=3, key=key, policy="bounce")
    assert bounce[0].shape == walk[0].shape and bounce[1].shape == walk[1].shape
    assert not np.array_equal(bounce[0], walk[0])     # same starts, other moves
    with pytest.raises(ValueError, match="policy"):
        collect_probe_frames(env, num_envs=2, steps=12, stride=3, key=key, policy="fly")
