"""The dual-thinking explorer: masked candidates (Eq. 6), its rewards, the semi-MDP discount,
learning on a toy corridor, and the semi-MDP env and agent on a tiny scene."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ecl_jax.explorer import ExplorerConfig, ExplorerNetwork, NetworkConfig, step_rewards
from ecl_jax.explorer.network import MASK_VALUE
from ecl_jax.explorer.toy import Corridor
from ecl_jax.rl.gae import compute_gae

TINY_NET = NetworkConfig(unet_features=(4, 4, 8, 8), point_features=(8, 8), visual=False, core_size=16,
                         head_hidden=16)


def _obs(key, batch, mask):
    toy = Corridor()
    obs, _ = jax.vmap(toy._obs)(jnp.full((batch,), 5), jax.random.split(key, batch))
    obs["candidates"] = jax.random.normal(key, obs["candidates"].shape)
    obs["action_mask"] = mask
    return obs


def test_a_masked_candidate_is_never_chosen():
    key = jax.random.PRNGKey(0)
    batch = 64
    mask = jax.random.bernoulli(key, 0.5, (batch, 4)).at[:, 0].set(True)   # at least one valid slot
    mask = jax.vmap(jax.random.permutation)(jax.random.split(key, batch), mask)
    net = ExplorerNetwork(4, TINY_NET)
    obs = jax.jit(_obs, static_argnums=1)(key, batch, mask)
    carry = net.initialize_carry(batch)
    params = jax.jit(net.init)(key, carry, obs, jnp.ones(batch, bool))
    _, (logits, value, _) = jax.jit(net.apply)(params, carry, obs, jnp.ones(batch, bool))
    assert logits.shape == (batch, 4) and value.shape == (batch,)
    np.testing.assert_array_equal(np.asarray(logits)[~np.asarray(mask)], MASK_VALUE)     # Eq. 6
    draws = jax.vmap(lambda k: jax.random.categorical(k, logits))(jax.random.split(key, 2000))   # (2000, B)
    chosen = np.take_along_axis(np.asarray(mask), np.asarray(draws).T, axis=1)
    assert chosen.all()
    assert np.isfinite(np.asarray(jax.nn.log_softmax(logits))[np.asarray(mask)]).all()


def test_semi_mdp_discount_over_a_decisions_steps():
    """Three decisions that took k = 2, 3, 1 env steps: the value targets discount the next
    decision by gamma^k (lambda = 1: the whole return; lambda = 0: one decision)."""
    g, k = 0.9, np.asarray([2.0, 3.0, 1.0])
    rewards, values, boot = np.asarray([1.0, -0.5, 2.0]), np.asarray([0.3, 0.2, 0.7]), np.asarray([4.0])
    col = lambda x: jnp.asarray(x, jnp.float32)[:, None]
    zeros = col(np.zeros(3))
    discount = col(g ** k)
    full, _ = compute_gae(zeros, zeros, col(rewards), col(values), jnp.asarray(boot), 1.0, discount)
    want0 = rewards[0] + g ** 2 * rewards[1] + g ** 5 * rewards[2] + g ** 6 * boot[0]
    np.testing.assert_allclose(float(full[0, 0]), want0, rtol=1e-6)
    one, _ = compute_gae(zeros, zeros, col(rewards), col(values), jnp.asarray(boot), 0.0, discount)
    np.testing.assert_allclose(np.asarray(one)[:, 0], rewards + g ** k * np.append(values[1:], boot), rtol=1e-6, atol=1e-6)
    # A scalar gamma is the k = 1 case.
    plain, _ = compute_gae(zeros, zeros, col(rewards), col(values), jnp.asarray(boot), 0.5, g)
    same, _ = compute_gae(zeros, zeros, col(rewards), col(values), jnp.asarray(boot), 0.5, col(np.full(3, g)))
    np.testing.assert_allclose(np.asarray(plain), np.asarray(same), rtol=1e-6)


class _Maps:
    def __init__(self, novelty):
        self.novelty = jnp.float32(novelty)


def _state(distance, novelty, success=False):
    from brax.envs.base import State

    info = {"privileged_goal_distance": jnp.float32(distance), "map2d": _Maps(novelty),
            "success": jnp.asarray(success)}
    return State(pipeline_state=None, obs={}, reward=jnp.zeros(()), done=jnp.zeros(()), metrics={}, info=info)


def test_reward_terms_and_their_switches():
    cfg = ExplorerConfig(novelty_scale=0.5, success_reward=2.0)
    terms = step_rewards(cfg, _state(4.0, 1.0), _state(3.75, 1.6, success=True))
    np.testing.assert_allclose([float(terms[k]) for k in ("reward/slack", "reward/progress", "reward/novelty",
                                                          "reward/success")], [-0.001, 0.25, 0.3, 2.0], rtol=1e-6)
    assert float(step_rewards(cfg, _state(np.inf, 1.0), _state(3.0, 1.0))["reward/progress"]) == 0.0
    off = step_rewards(ExplorerConfig(use_progress=False, use_novelty=False), _state(4.0, 1.0), _state(3.0, 2.0))
    assert float(off["reward/progress"]) == 0.0 and float(off["reward/novelty"]) == 0.0
    with pytest.raises(ValueError, match="ExplorerConfig.slack=0.1: must be a number <= 0"):
        ExplorerConfig(slack=0.1)
    with pytest.raises(ValueError, match="ExplorerConfig.use_guides=False: must be True when use_frontiers"):
        ExplorerConfig(use_frontiers=False, use_guides=False)


def test_the_explorer_learns_to_pick_the_candidate_that_leads_to_the_goal():
    from ecl_jax.rl.configs import default_config
    from ecl_jax.rl.ppo import Trainer

    cfg = default_config()
    cfg.ppo.update(num_envs=16, rollout_length=8, num_updates=20, num_epochs=2, num_minibatches=2, lr=5e-3,
                   ent_coef=0.01)
    env = Corridor(length=12, decide_every=3, max_steps=24)
    trainer = Trainer(cfg, env, ExplorerNetwork(4, TINY_NET))
    state = trainer.init(jax.random.PRNGKey(0))
    right, success = [], []
    for _ in range(cfg.ppo.num_updates):
        state, metrics = trainer.epoch(state)
        success.append(float(metrics["episode/success"]))
        right.append(float(metrics["episode/right"]) / max(float(metrics["episode/count"]), 1.0))
    assert np.mean(success[-5:]) > 0.95, success
    # The right candidate is picked on most decisions (a random pick among three valid: 1/3).
    # Jitted: one program each, not one per op.
    obs, targets = jax.jit(jax.vmap(env._obs))(jnp.full((256,), 4), jax.random.split(jax.random.PRNGKey(1), 256))
    net = trainer.network
    _, (logits, _, _) = jax.jit(net.apply)(state.params, net.initialize_carry(256), obs, jnp.ones(256, bool))
    picked = np.asarray(targets)[np.arange(256), np.asarray(jnp.argmax(logits, -1))]
    assert np.mean(picked == env.length - 1) > 0.9
