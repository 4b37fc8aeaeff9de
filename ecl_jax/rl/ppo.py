"""Data-parallel PPO for categorical actions with invalid-action masking and recurrent policies.

One call of ``Trainer.epoch`` is one update ("training epoch"): a ``lax.scan`` rollout of
``T = ppo.rollout_length`` steps over the vmapped environments of every device, intrinsic
rewards, GAE, then ``ppo.num_epochs`` passes of ``ppo.num_minibatches`` minibatch steps (nested
``lax.scan``), all in one jitted ``shard_map`` over the mesh axis ``AXIS``; gradients and
metrics are averaged with ``lax.pmean``. It compiles once.

Environment: brax style, written for one instance: ``env.reset(key) -> State`` and
``env.step(state, action) -> State`` with fields ``obs, reward, done, metrics, info`` (brax's
``State``). The trainer vmaps it. Invalid-action masks come from ``obs["action_mask"]`` or
``state.info["action_mask"]`` (``[A]`` bool per env) when present. With
``ppo.autoreset="fresh"`` the trainer replaces finished envs by ``env.reset`` with a new key
(envs must keep the pytree structure of their state); with ``"env"`` the env (e.g. brax's
``AutoResetWrapper``) does it. ``state.info["truncation"]`` marks time-limit ends. A semi-MDP env (one step = one decision
that lasts several env steps, e.g. the explorer's) puts the env steps a decision took in
``state.info["elapsed_steps"]``: the next state's value is then discounted by
``ppo.discount ** k`` (GAE's lambda stays per decision), and the env's reward should be the
decision's rewards summed with the per-step discount.

Network: see ``ecl_jax.models.recurrent`` for the protocol (``initialize_carry`` and
``apply(params, carry, obs, reset) -> (carry, (logits, value, aux))``).

Hooks (both run inside the ``shard_map``, on one device's data; use ``AXIS`` for collectives):

* ``intrinsic_reward_fn(params, rollout) -> rewards`` with ``rollout`` a ``Transition`` of
  ``[T, B_local]`` arrays; returns ``[T, B_local]`` or a dict of named ``[T, B_local]`` terms.
  They are added to the scaled env reward before GAE and logged as ``reward/<name>``.
* ``aux_loss_fn(params, batch) -> (loss, metrics)``: added to the PPO loss of every minibatch;
  ``batch`` holds ``rollout`` (the minibatch's ``Transition``, ``[T, b]``), ``net_aux`` (the
  network's ``aux`` recomputed with the current parameters, differentiable), ``returns``,
  ``advantages`` and ``update`` (int). Metrics are logged as ``aux/<name>``.

Minibatches are split over environments (whole ``T``-step sequences, so the GRU is replayed
from the carry saved at the start of the rollout). The split is a stratified shuffle: the
environments are grouped in blocks of ``num_minibatches`` consecutive global indices and each
block deals one environment to every minibatch, so a minibatch does not depend on how the
blocks are spread over devices; with the per-environment RNG folded from global env indices,
a run on ``n`` devices matches a run on one device with the same global batch.
"""

from __future__ import annotations

from typing import Any, Callable, Optional

import flax.struct
import jax
import jax.numpy as jnp
import ml_collections
import optax
from jax.sharding import NamedSharding, PartitionSpec as P

from ecl_jax.models.recurrent import ACTION_MASK_KEY
from ecl_jax.rl import losses
from ecl_jax.rl.configs import validate_config
from ecl_jax.rl.distributed import AXIS, make_mesh
from ecl_jax.rl.gae import compute_gae


@flax.struct.dataclass
class Transition:
    """One rollout, time-major ``[T, B]`` (``B`` environments of one device).

    obs: observation pytree seen at step ``t`` (``[T, B, ...]``).
    action: int32 action taken. log_prob: its log-probability under the masked behaviour policy.
    value: ``V(s_t)``. reward: environment reward (unscaled). done: 1.0 where the episode ended
    at this step. truncation: 1.0 where it ended by a time limit. action_mask: ``[T, B, A]``
    bool, valid actions at ``s_t``. reset: bool, the recurrent carry was reset before step
    ``t`` (``obs`` opens an episode). aux: the network's aux output at step ``t``. discount:
    gamma^k, the discount of the next state's value (k = 1 but in a semi-MDP env, see the
    module docstring).
    """

    obs: Any
    action: jnp.ndarray
    log_prob: jnp.ndarray
    value: jnp.ndarray
    reward: jnp.ndarray
    done: jnp.ndarray
    truncation: jnp.ndarray
    action_mask: jnp.ndarray
    reset: jnp.ndarray
    aux: Any
    discount: Optional[jnp.ndarray] = None


@flax.struct.dataclass
class ActorState:
    """Per-environment state carried from one update to the next (leading axis ``[B]``).

    env_state: the vmapped env ``State``. carry: the policy's recurrent state. reset: bool,
    the next observation opens an episode. episode_return / episode_length: running sums of
    the unscaled env reward and the step count. episode_metrics: running sums of
    ``env_state.metrics`` (brax's convention: reported summed over the episode).
    """

    env_state: Any
    carry: Any
    reset: jnp.ndarray
    episode_return: jnp.ndarray
    episode_length: jnp.ndarray
    episode_metrics: Any


@flax.struct.dataclass
class TrainState:
    """Everything a run needs to continue bitwise (and what a checkpoint holds).

    params, opt_state, key (typed PRNG key), update (int32, updates done) are replicated over
    devices; actor is split over devices along its leading env axis.
    """

    params: Any
    opt_state: Any
    key: jnp.ndarray
    update: jnp.ndarray
    actor: ActorState


STATE_SPECS = TrainState(params=P(), opt_state=P(), key=P(), update=P(), actor=P(AXIS))


def make_lr_schedule(cfg: ml_collections.ConfigDict) -> optax.Schedule:
    """Learning rate per optimiser step (``num_updates * num_epochs * num_minibatches`` steps)."""
    p = cfg.ppo
    total = p.num_updates * p.num_epochs * p.num_minibatches
    if p.lr_schedule == "constant":
        return optax.constant_schedule(p.lr)
    if p.lr_schedule == "linear":
        return optax.linear_schedule(p.lr, p.lr * p.lr_final_fraction, total)
    if p.lr_schedule == "cosine":
        return optax.cosine_decay_schedule(p.lr, total, alpha=p.lr_final_fraction)
    raise ValueError(f"ppo.lr_schedule={p.lr_schedule!r}: must be one of "
                     "('constant', 'linear', 'cosine')")


def make_optimizer(cfg: ml_collections.ConfigDict) -> optax.GradientTransformation:
    """Global-norm clipping then Adam with the configured schedule."""
    return optax.chain(
        optax.clip_by_global_norm(cfg.ppo.max_grad_norm),
        optax.adam(make_lr_schedule(cfg), eps=cfg.ppo.adam_eps),
    )


def get_action_mask(env_state: Any) -> Optional[jnp.ndarray]:
    """``obs["action_mask"]`` or ``info["action_mask"]`` of a (batched) env state, else None."""
    obs = env_state.obs
    if isinstance(obs, dict) and ACTION_MASK_KEY in obs:
        return obs[ACTION_MASK_KEY]
    info = getattr(env_state, "info", None)
    if isinstance(info, dict) and ACTION_MASK_KEY in info:
        return info[ACTION_MASK_KEY]
    return None


def _select(done: jnp.ndarray, on_true: Any, on_false: Any) -> Any:
    """Per-env ``where(done, a, b)`` over two pytrees with leading ``[B]``."""

    def sel(a, b):
        cond = jnp.reshape(done, done.shape + (1,) * (a.ndim - done.ndim))
        return jax.lax.select(jnp.broadcast_to(cond, a.shape), a, b)

    return jax.tree.map(sel, on_true, on_false)


class Trainer:
    """PPO trainer over all devices of ``mesh``.

    Args:
      config: a config from ``ecl_jax.rl.configs.default_config`` (validated here).
      env: brax-style single-instance environment (see module docstring).
      network: flax module following the network protocol.
      aux_loss_fn, intrinsic_reward_fn: optional hooks (see module docstring).
      optimizer: replaces ``make_optimizer(config)`` (e.g. ``optax.multi_transform`` to give
        parts of the network their own rates); its schedule should count optimiser steps.
      mesh: a 1-D mesh with axis ``AXIS`` (default: all devices).

    Attributes:
      init(key) -> TrainState, jitted.
      epoch(state) -> (state, metrics), jitted; donates ``state``. ``metrics`` are scalars:
        ``loss/*`` (``loss/entropy`` is the mean policy entropy in nats over all transitions,
        ``loss/entropy_at_choices`` over those whose mask leaves more than one action, the share
        of which is ``ppo/choice_fraction``), ``ppo/approx_kl``, ``ppo/clip_fraction``,
        ``grad_norm`` (before clipping), ``reward/*`` (mean per step and env), ``episode/*``
        (return, length and each env metric summed over an episode, averaged over the episodes
        that ended in this update; 0 if none did) with ``episode/count``, and ``lr``. Means over
        all minibatch steps and devices.
    """

    def __init__(self, config: ml_collections.ConfigDict, env: Any, network: Any, *,
                 aux_loss_fn: Optional[Callable] = None,
                 intrinsic_reward_fn: Optional[Callable] = None,
                 optimizer: Optional[optax.GradientTransformation] = None,
                 mesh: Optional[jax.sharding.Mesh] = None):
        self.mesh = make_mesh() if mesh is None else mesh
        self.num_devices = self.mesh.devices.size
        validate_config(config, num_devices=self.num_devices)
        self.config = config
        self.env = env
        self.network = network
        self.aux_loss_fn = aux_loss_fn
        self.intrinsic_reward_fn = intrinsic_reward_fn
        self.optimizer = make_optimizer(config) if optimizer is None else optimizer
        self.lr_schedule = make_lr_schedule(config)
        p = config.ppo
        self.local_envs = p.num_envs // self.num_devices
        self.env_steps_per_update = p.num_envs * p.rollout_length
        self.recurrent = bool(jax.tree.leaves(network.initialize_carry(1)))
        self.state_sharding = jax.tree.map(lambda s: NamedSharding(self.mesh, s), STATE_SPECS,
                                           is_leaf=lambda x: isinstance(x, P))
        self.init = jax.jit(jax.shard_map(self._init_local, mesh=self.mesh, in_specs=P(),
                                          out_specs=STATE_SPECS, check_vma=False))
        self.epoch = jax.jit(self.epoch_fn(), donate_argnums=0)

    def epoch_fn(self, wrap: Optional[Callable[[Callable], Callable]] = None) -> Callable:
        """The un-jitted ``shard_map``'ed epoch; ``wrap`` decorates the per-device function
        first (e.g. ``chex.assert_max_traces(n=1)`` to prove one compile per epoch)."""
        local = self._epoch_local if wrap is None else wrap(self._epoch_local)
        # check_vma=False: env code (e.g. a scan over constants inside a brax wrapper) need
        # not track which values vary over devices. Replicated outputs are replicated by
        # construction (pmean'ed gradients and metrics, shared keys).
        return jax.shard_map(local, mesh=self.mesh, in_specs=(STATE_SPECS,),
                             out_specs=(STATE_SPECS, P()), check_vma=False)

    # ----------------------------------------------------------------------------------------
    # Per-device pieces (run inside shard_map).

    def _global_env_ids(self) -> jnp.ndarray:
        device = jax.lax.axis_index(AXIS)
        return device * self.local_envs + jnp.arange(self.local_envs)

    def _env_keys(self, key: jnp.ndarray) -> jnp.ndarray:
        """One key per local env, folded from its global index: ``[B_local]``."""
        return jax.vmap(jax.random.fold_in, in_axes=(None, 0))(key, self._global_env_ids())

    def _init_local(self, key: jnp.ndarray) -> TrainState:
        k_params, k_env, k_state = jax.random.split(key, 3)
        env_state = jax.vmap(self.env.reset)(self._env_keys(k_env))
        carry = self.network.initialize_carry(self.local_envs)
        reset = jnp.ones((self.local_envs,), bool)
        first_obs = jax.tree.map(lambda x: x[:1], env_state.obs)
        params = self.network.init(k_params, self.network.initialize_carry(1), first_obs,
                                   reset[:1])
        actor = ActorState(
            env_state=env_state, carry=carry, reset=reset,
            episode_return=jnp.zeros((self.local_envs,), jnp.float32),
            episode_length=jnp.zeros((self.local_envs,), jnp.int32),
            episode_metrics=jax.tree.map(lambda m: jnp.zeros(m.shape, jnp.float32),
                                         env_state.metrics))
        return TrainState(params=params, opt_state=self.optimizer.init(params), key=k_state,
                          update=jnp.zeros((), jnp.int32), actor=actor)

    def _policy_step(self, params, carry, obs, reset, mask):
        carry, (logits, value, aux) = self.network.apply(params, carry, obs, reset)
        return carry, losses.mask_logits(logits, mask), value, aux

    def _rollout(self, params, actor: ActorState, key: jnp.ndarray):
        cfg = self.config.ppo

        def step(actor: ActorState, step_key):
            env_state = actor.env_state
            mask = get_action_mask(env_state)
            carry, logits, value, aux = self._policy_step(params, actor.carry, env_state.obs,
                                                          actor.reset, mask)
            keys = jax.vmap(jax.random.split)(self._env_keys(step_key))
            action = jax.vmap(jax.random.categorical)(keys[:, 0], logits).astype(jnp.int32)
            next_state = jax.vmap(self.env.step)(env_state, action)
            done = next_state.done.astype(jnp.float32)
            truncation = next_state.info.get("truncation", jnp.zeros_like(done))
            truncation = truncation.astype(jnp.float32) * done
            elapsed = next_state.info.get("elapsed_steps")
            discount = (jnp.full_like(done, cfg.discount) if elapsed is None
                        else jnp.power(cfg.discount, elapsed.astype(jnp.float32)))
            if cfg.autoreset == "fresh":
                fresh = jax.vmap(self.env.reset)(keys[:, 1])
                new_env_state = _select(done.astype(bool), fresh, next_state)
            else:
                new_env_state = next_state
            if mask is None:
                mask = jnp.ones(logits.shape, bool)
            ep_return = actor.episode_return + next_state.reward.astype(jnp.float32)
            ep_length = actor.episode_length + 1
            ep_metrics = jax.tree.map(lambda a, m: a + m.astype(jnp.float32),
                                      actor.episode_metrics, next_state.metrics)
            keep = 1.0 - done
            per_env = lambda x, m: x * jnp.reshape(m, m.shape + (1,) * (x.ndim - m.ndim))
            finished = {
                "return": ep_return * done,
                "length": ep_length.astype(jnp.float32) * done,
                "metrics": jax.tree.map(lambda m: per_env(m, done), ep_metrics),
            }
            new_actor = ActorState(
                env_state=new_env_state, carry=carry, reset=done.astype(bool),
                episode_return=ep_return * keep,
                episode_length=(ep_length * keep.astype(jnp.int32)),
                episode_metrics=jax.tree.map(lambda m: per_env(m, keep), ep_metrics))
            transition = Transition(
                obs=env_state.obs, action=action, log_prob=losses.log_prob(logits, action),
                value=value, reward=next_state.reward.astype(jnp.float32), done=done,
                truncation=truncation, action_mask=mask.astype(bool), reset=actor.reset,
                aux=aux, discount=discount)
            return new_actor, (transition, finished)

        keys = jax.random.split(key, cfg.rollout_length)
        actor, (traj, finished) = jax.lax.scan(step, actor, keys)
        count = jax.lax.psum(jnp.sum(traj.done), AXIS)
        denom = jnp.maximum(count, 1.0)
        episode = {"episode/count": count,
                   "episode/return": jax.lax.psum(jnp.sum(finished["return"]), AXIS) / denom,
                   "episode/length": jax.lax.psum(jnp.sum(finished["length"]), AXIS) / denom}
        for name, value in finished["metrics"].items():
            episode[f"episode/{name}"] = jax.lax.psum(jnp.sum(value), AXIS) / denom
        return actor, traj, episode

    def _rewards(self, params, traj: Transition):
        """Total reward ``[T, B]`` and the named terms."""
        terms = {"env": traj.reward * self.config.ppo.reward_scale}
        if self.intrinsic_reward_fn is not None:
            extra = self.intrinsic_reward_fn(params, traj)
            if not isinstance(extra, dict):
                extra = {"intrinsic": extra}
            for name, value in extra.items():
                if name in terms:
                    raise ValueError(f"intrinsic reward term {name!r}: name is reserved")
                terms[name] = jax.lax.stop_gradient(value.astype(jnp.float32))
        total = sum(terms.values())
        return total, terms

    def _forward_sequence(self, params, carry0, traj: Transition):
        """Replay the policy over ``[T, b]``: masked logits ``[T, b, A]``, values, aux."""
        if self.recurrent:
            def step(carry, inputs):
                obs, reset, mask = inputs
                carry, logits, value, aux = self._policy_step(params, carry, obs, reset, mask)
                return carry, (logits, value, aux)

            _, out = jax.lax.scan(step, carry0, (traj.obs, traj.reset, traj.action_mask))
            return out
        t, b = traj.action.shape
        flat = lambda x: jnp.reshape(x, (t * b,) + x.shape[2:])
        unflat = lambda x: jnp.reshape(x, (t, b) + x.shape[1:])
        _, logits, value, aux = self._policy_step(
            params, carry0, jax.tree.map(flat, traj.obs), flat(traj.reset),
            flat(traj.action_mask))
        return jax.tree.map(unflat, (logits, value, aux))

    def _loss(self, params, batch, update):
        cfg = self.config.ppo
        traj = batch["rollout"]
        logits, values, net_aux = self._forward_sequence(params, batch["carry0"], traj)
        new_log_prob = losses.log_prob(logits, traj.action)
        pg_loss, pg_metrics = losses.ppo_policy_loss(new_log_prob, traj.log_prob,
                                                     batch["advantages"], cfg.clip_eps)
        v_loss = losses.value_loss(values, traj.value, batch["returns"],
                                   cfg.value_clip_eps if cfg.clip_value else None)
        entropies = losses.entropy(logits)
        ent = jnp.mean(entropies)
        total = pg_loss + cfg.vf_coef * v_loss - cfg.ent_coef * ent
        # Where the mask leaves one action the entropy is 0 and dilutes the mean: an agent that
        # decides on a few of its transitions (the discriminator) shows its choices' entropy here.
        choice = jnp.sum(traj.action_mask, axis=-1) > 1
        choice_entropy = jnp.sum(jnp.where(choice, entropies, 0.0)) / jnp.maximum(jnp.sum(choice), 1)
        metrics = {"loss/policy": pg_loss, "loss/value": v_loss, "loss/entropy": ent,
                   "loss/entropy_at_choices": choice_entropy, "ppo/choice_fraction": jnp.mean(choice),
                   "ppo/approx_kl": pg_metrics["approx_kl"],
                   "ppo/clip_fraction": pg_metrics["clip_fraction"]}
        if self.aux_loss_fn is not None:
            aux_batch = {"rollout": traj, "net_aux": net_aux, "returns": batch["returns"],
                         "advantages": batch["advantages"], "update": update}
            aux_loss, aux_metrics = self.aux_loss_fn(params, aux_batch)
            total = total + aux_loss
            metrics["loss/aux"] = aux_loss
            metrics.update({f"aux/{k}": v for k, v in aux_metrics.items()})
        metrics["loss/total"] = total
        return total, metrics

    def _minibatch_ids(self, key: jnp.ndarray) -> jnp.ndarray:
        """``[M, B_local / M]`` local env indices of each minibatch (stratified shuffle)."""
        m = self.config.ppo.num_minibatches
        blocks = self.local_envs // m
        device = jax.lax.axis_index(AXIS)
        block_ids = device * blocks + jnp.arange(blocks)
        perms = jax.vmap(lambda b: jax.random.permutation(jax.random.fold_in(key, b), m))(
            block_ids)                                             # [blocks, M]
        return (jnp.arange(blocks)[:, None] * m + perms).T        # [M, blocks]

    def _optimise(self, params, opt_state, data, key, update):
        cfg = self.config.ppo
        grad_fn = jax.value_and_grad(self._loss, has_aux=True)

        def minibatch_step(carry, ids):
            params, opt_state = carry
            take_t = lambda x: jnp.take(x, ids, axis=1)
            batch = {
                "rollout": jax.tree.map(take_t, data["rollout"]),
                "returns": take_t(data["returns"]),
                "advantages": take_t(data["advantages"]),
                "carry0": jax.tree.map(lambda x: jnp.take(x, ids, axis=0), data["carry0"]),
            }
            if cfg.normalize_advantages:
                batch["advantages"] = losses.normalize_advantages(batch["advantages"], AXIS)
            # Per-device gradients (shard_map runs with check_vma=False, so the backward pass
            # inserts no reduction), averaged explicitly over devices.
            (_, metrics), grads = grad_fn(params, batch, update)
            grads = jax.lax.pmean(grads, AXIS)
            metrics = jax.lax.pmean(metrics, AXIS)
            metrics["grad_norm"] = optax.tree.norm(grads)
            updates, opt_state = self.optimizer.update(grads, opt_state, params)
            params = optax.apply_updates(params, updates)
            return (params, opt_state), metrics

        def pass_step(carry, pass_key):
            return jax.lax.scan(minibatch_step, carry, self._minibatch_ids(pass_key))

        keys = jax.random.split(key, cfg.num_epochs)
        (params, opt_state), metrics = jax.lax.scan(pass_step, (params, opt_state), keys)
        return params, opt_state, jax.tree.map(jnp.mean, metrics)

    def _epoch_local(self, state: TrainState):
        cfg = self.config.ppo
        key, k_rollout, k_shuffle = jax.random.split(state.key, 3)
        params = state.params
        actor0 = state.actor
        actor, traj, episode = self._rollout(params, actor0, k_rollout)
        _, _, bootstrap, _ = self._policy_step(params, actor.carry, actor.env_state.obs,
                                               actor.reset, get_action_mask(actor.env_state))
        rewards, terms = self._rewards(params, traj)
        termination = traj.done * (1.0 - traj.truncation)
        returns, advantages = compute_gae(traj.truncation, termination, rewards, traj.value,
                                          bootstrap, cfg.gae_lambda, traj.discount)
        data = {"rollout": traj, "returns": returns, "advantages": advantages,
                "carry0": actor0.carry}
        params, opt_state, metrics = self._optimise(params, state.opt_state, data, k_shuffle,
                                                    state.update)
        for name, value in terms.items():
            metrics[f"reward/{name}"] = jax.lax.pmean(jnp.mean(value), AXIS)
        metrics.update(episode)
        steps_done = state.update * cfg.num_epochs * cfg.num_minibatches
        metrics["lr"] = jnp.asarray(self.lr_schedule(steps_done), jnp.float32)
        new_state = TrainState(params=params, opt_state=opt_state, key=key,
                               update=state.update + 1, actor=actor)
        return new_state, metrics


def make_train(config: ml_collections.ConfigDict, env: Any, network: Any, **kwargs):
    """``(init_fn, epoch_fn)`` of a ``Trainer``: ``init_fn(key) -> TrainState`` and
    ``epoch_fn(state) -> (state, metrics)``, both jitted (``kwargs`` go to ``Trainer``)."""
    trainer = Trainer(config, env, network, **kwargs)
    return trainer.init, trainer.epoch
