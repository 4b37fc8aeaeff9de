"""PPO trainer: learning, invalid-action masking, compile count, data parallelism."""

import textwrap

import chex
import jax
import jax.numpy as jnp
import numpy as np

from ecl_jax.models import ActorCritic, FlatEncoder
from ecl_jax.rl import Trainer, default_config, losses
from ecl_jax.rl.toy_envs import TMaze


def tiny_config(**ppo):
    cfg = default_config()
    cfg.ppo.num_envs = 8
    cfg.ppo.rollout_length = 8
    cfg.ppo.num_minibatches = 2
    cfg.ppo.num_epochs = 2
    cfg.ppo.lr = 1e-3
    for k, v in ppo.items():
        cfg.ppo[k] = v
    return cfg


def tiny_net(core_size=8):
    return ActorCritic(TMaze.num_actions, FlatEncoder((16,)), core_size=core_size)


def test_masked_actions_never_sampled():
    k1, k2 = jax.random.split(jax.random.key(0))
    # Masked actions get the largest raw logits: masking must still exclude them.
    logits = jnp.array([[9.0, 0.0, 0.1, 20.0], [0.0, 50.0, -1.0, 0.0]])
    mask = jnp.array([[False, True, True, False], [True, False, True, True]])
    masked = losses.mask_logits(logits, mask)
    draws = jax.random.categorical(k1, masked, shape=(20_000, 2))
    assert not np.any(np.asarray(mask)[np.arange(2), np.asarray(draws)] == False)  # noqa: E712
    # Every valid action does get sampled.
    for row in range(2):
        seen = set(np.unique(np.asarray(draws[:, row])).tolist())
        assert seen == set(np.flatnonzero(np.asarray(mask[row])).tolist())


def test_masked_logits_get_zero_gradient():
    logits = jax.random.normal(jax.random.key(1), (5, 4))
    mask = jnp.array([[1, 1, 0, 0], [1, 0, 1, 0], [0, 1, 1, 1], [1, 1, 1, 1], [0, 0, 0, 1]], bool)
    actions = jnp.array([0, 2, 3, 1, 3])
    adv = jnp.array([1.0, -2.0, 0.5, 1.0, 3.0])

    def loss(lg):
        m = losses.mask_logits(lg, mask)
        lp = losses.log_prob(m, actions)
        pg, _ = losses.ppo_policy_loss(lp, jax.lax.stop_gradient(lp) - 0.1, adv, 0.2)
        return pg - 0.01 * jnp.mean(losses.entropy(m))

    grads = jax.grad(loss)(logits)
    np.testing.assert_array_equal(np.asarray(grads)[~np.asarray(mask)], 0.0)
    assert np.all(np.isfinite(grads))
    assert np.any(np.asarray(grads)[np.asarray(mask)] != 0.0)


def _train(cfg, net, updates, length=4):
    trainer = Trainer(cfg, TMaze(length), net)
    state = trainer.init(jax.random.key(cfg.seed))
    history = []
    for _ in range(updates):
        state, metrics = trainer.epoch(state)
        history.append({k: float(v) for k, v in metrics.items()})
    return history


def test_recurrent_ppo_learns_tmaze():
    # The cue is seen only at the first step and needed 4 steps later at the junction.
    cfg = tiny_config(num_envs=32, rollout_length=16, num_epochs=4, lr=3e-3)
    hist = _train(cfg, tiny_net(16), updates=40)
    first = hist[0]["episode/return"]
    last = np.mean([h["episode/return"] for h in hist[-5:]])
    assert first < 0.5
    assert last > 0.9, [round(h["episode/return"], 2) for h in hist]
    assert all(h["episode/invalid_action"] == 0.0 for h in hist)   # masking held throughout
    assert all(np.isfinite(list(h.values())).all() for h in hist)
    # Without memory the same budget cannot beat chance (expected return 0).
    ff = _train(cfg, tiny_net(None), updates=40)
    assert np.mean([h["episode/return"] for h in ff[-5:]]) < 0.5


def test_one_compile_per_epoch_with_hooks_and_info_mask():
    cfg = tiny_config(autoreset="fresh")

    def bonus(params, rollout):
        return {"bonus": 0.1 * jnp.ones_like(rollout.reward)}

    def aux_loss(params, batch):
        value = jnp.mean(jnp.square(batch["rollout"].value))
        return 0.0 * value, {"value_sq": value, "update": batch["update"].astype(jnp.float32)}

    trainer = Trainer(cfg, TMaze(3, mask_in_info=True), tiny_net(),
                      intrinsic_reward_fn=bonus, aux_loss_fn=aux_loss)
    epoch = jax.jit(trainer.epoch_fn(wrap=chex.assert_max_traces(n=1)))
    state = trainer.init(jax.random.key(0))
    for update in range(3):
        state, metrics = epoch(state)
        np.testing.assert_allclose(metrics["reward/bonus"], 0.1, rtol=1e-6)
        assert float(metrics["aux/update"]) == update
        assert float(metrics["episode/invalid_action"]) == 0.0
        assert float(metrics["episode/count"]) == 8 * 8 / 4          # 4-step episodes
        # Only the junction, one step in four, leaves a choice (of two turns); the corridor's
        # forced FORWARDs have entropy 0, so the choices' entropy is 4x the mean.
        assert float(metrics["ppo/choice_fraction"]) == 0.25
        np.testing.assert_allclose(metrics["loss/entropy_at_choices"], 4 * metrics["loss/entropy"], rtol=1e-5)
        assert 0.0 < float(metrics["loss/entropy_at_choices"]) <= np.log(2) + 1e-6
    assert int(state.update) == 3
    assert "aux/value_sq" in metrics and "loss/aux" in metrics


def test_value_targets_stop_at_the_end_of_each_episode():
    """The returns and advantages the trainer computes for its own rollout, against hand-
    computed ones. With masking, every TMaze(3) episode is 4 steps (three FORWARDs, then a turn
    rewarded +-1 that ends it), so an 8-step rollout from a fresh start holds two whole
    episodes per env. With lambda = 1 the value target of step k of an episode is its
    discounted reward to the episode's end, gamma^(3 - k) r_end reward_scale, whatever the
    values; had the trainer not told GAE where episodes terminate, the targets would add the
    next episode's rewards and the values after each end."""
    gamma, scale, length = 0.9, 2.0, 4
    cfg = tiny_config(discount=gamma, gae_lambda=1.0, reward_scale=scale, normalize_advantages=False,
                      num_epochs=1)

    def check(params, batch):
        rollout, steps = batch["rollout"], cfg.ppo.rollout_length
        step_in_episode = jnp.arange(steps) % length
        last = (step_in_episode == length - 1)[:, None]
        end_reward = jnp.repeat(rollout.reward[length - 1::length], length, axis=0)   # [T, b]
        want = gamma ** (length - 1 - step_in_episode)[:, None] * end_reward * scale
        errors = {"done_pattern": jnp.max(jnp.abs(rollout.done - last)),
                  "end_reward": jnp.max(jnp.abs(jnp.abs(end_reward) - 1.0)),
                  "returns": jnp.max(jnp.abs(batch["returns"] - want)),
                  "advantages": jnp.max(jnp.abs(batch["advantages"] - (want - rollout.value)))}
        return 0.0 * errors["returns"], errors

    trainer = Trainer(cfg, TMaze(length - 1), tiny_net(), aux_loss_fn=check)
    _, metrics = trainer.epoch(trainer.init(jax.random.key(0)))
    for name in ("done_pattern", "end_reward"):            # the episodes are as described
        assert float(metrics[f"aux/{name}"]) == 0.0, name
    for name in ("returns", "advantages"):
        assert float(metrics[f"aux/{name}"]) < 1e-5, (name, float(metrics[f"aux/{name}"]))


def test_env_side_autoreset_with_brax_wrappers():
    from brax.envs.wrappers.training import AutoResetWrapper, EpisodeWrapper
    # Masking off: the policy may walk into walls, so episodes end by the time limit too.
    env = AutoResetWrapper(EpisodeWrapper(TMaze(3, mask_in_info=True), 6, 1))

    class NoMask:
        def reset(self, rng):
            s = env.reset(rng)
            return s.replace(info={k: v for k, v in s.info.items() if k != "action_mask"})

        def step(self, state, action):
            s = env.step(state.replace(info=dict(state.info, action_mask=jnp.ones(3, bool))),
                         action)
            return s.replace(info={k: v for k, v in s.info.items() if k != "action_mask"})

    cfg = tiny_config(autoreset="env", rollout_length=12)
    trainer = Trainer(cfg, NoMask(), tiny_net())
    state = trainer.init(jax.random.key(0))
    state, metrics = trainer.epoch(state)
    assert float(metrics["episode/count"]) >= 8
    assert 4.0 <= float(metrics["episode/length"]) <= 6.0
    assert float(metrics["episode/invalid_action"]) > 0.0
    assert np.isfinite(float(metrics["loss/total"]))


def test_minibatches_partition_the_envs():
    cfg = tiny_config(num_envs=12, num_minibatches=3)
    trainer = Trainer(cfg, TMaze(2), tiny_net())
    ids = jax.jit(jax.shard_map(trainer._minibatch_ids, mesh=trainer.mesh,
                                in_specs=jax.sharding.PartitionSpec(),
                                out_specs=jax.sharding.PartitionSpec()))(jax.random.key(3))
    assert ids.shape == (3, 4)
    assert sorted(np.asarray(ids).ravel().tolist()) == list(range(12))
    # Stratified: each block of 3 consecutive envs gives one env to every minibatch.
    np.testing.assert_array_equal(np.sort(np.asarray(ids) // 3, axis=1), [[0, 1, 2, 3]] * 3)


TWO_DEVICE_SCRIPT = textwrap.dedent("""
    import os
    assert "--xla_force_host_platform_device_count=2" in os.environ["XLA_FLAGS"]
    import jax, numpy as np
    from ecl_jax.models import ActorCritic, FlatEncoder
    from ecl_jax.rl import Trainer, default_config, make_mesh
    from ecl_jax.rl.toy_envs import TMaze
    assert jax.device_count() == 2
    cfg = default_config()
    cfg.ppo.num_envs = 8; cfg.ppo.rollout_length = 8; cfg.ppo.num_minibatches = 2
    cfg.ppo.num_epochs = 2; cfg.ppo.lr = 1e-3
    net = ActorCritic(3, FlatEncoder((16,)), core_size=8)
    out = {}
    for n in (1, 2):
        trainer = Trainer(cfg, TMaze(3), net, mesh=make_mesh(jax.devices()[:n]))
        state = trainer.init(jax.random.key(0))
        for _ in range(3):
            state, metrics = trainer.epoch(state)
        for leaf in jax.tree.leaves(state.params):
            shards = [np.asarray(s.data) for s in leaf.addressable_shards]
            assert len(shards) == n
            for s in shards[1:]:
                np.testing.assert_array_equal(s, shards[0])   # identical on every device
        out[n] = (jax.tree.map(np.asarray, state.params),
                  {k: float(v) for k, v in metrics.items()})
    for a, b in zip(jax.tree.leaves(out[1][0]), jax.tree.leaves(out[2][0])):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    for k, v in out[1][1].items():
        np.testing.assert_allclose(out[2][1][k], v, rtol=1e-4, atol=1e-6, err_msg=k)
    # The scaling benchmark's replica check: true of these parameters, false of shards that differ.
    import sys
    sys.path.insert(0, "experiments/benchmarks")
    from benchmark_scaling import _replicas_identical
    from jax.sharding import Mesh, NamedSharding, PartitionSpec
    assert _replicas_identical(state.params)
    split = jax.device_put(np.arange(4.0), NamedSharding(Mesh(np.array(jax.devices()), ("d",)), PartitionSpec("d")))
    assert not _replicas_identical(split)
    print("OK")
""")


def test_two_devices_match_one_device(run_on_two_cpu_devices):
    """PPO on two devices trains as on one with the same global batch; the parameters stay
    identical on both (also by experiments/benchmarks/benchmark_scaling.py's check)."""
    assert run_on_two_cpu_devices(["-c", TWO_DEVICE_SCRIPT]).strip().endswith("OK")
