"""Recurrent core and the actor-critic networks the PPO trainer drives.

Network protocol (what ``ecl_jax.rl.ppo`` expects of a policy network):

* ``network.initialize_carry(batch_size) -> carry``: the recurrent state for ``batch_size``
  environments (a pytree with leading axis ``[B]``; ``()`` for a feed-forward network). It must
  not need parameters (a ``@nn.nowrap`` method).
* ``network.apply(params, carry, obs, reset) -> (carry, (logits, value, aux))`` for one time
  step: ``obs`` is a pytree with leading axis ``[B]``, ``reset [B]`` bool says that ``obs`` is
  the first observation of an episode (the carry is re-initialised before it is used),
  ``logits [B, A]`` are unmasked, ``value [B]``, ``aux`` any pytree with leading ``[B]`` (handed
  to the trainer's auxiliary-loss and intrinsic-reward hooks).
"""

from __future__ import annotations

from typing import Any, Optional, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from ecl_jax.models.heads import MLP, PolicyHead, ValueHead

ACTION_MASK_KEY = "action_mask"


class GRUCore(nn.Module):
    """GRU cell whose state is reset to zeros where ``reset`` is True.

    ``carry [B, H]``, ``x [B, F]``, ``reset [B]`` -> ``(carry [B, H], y [B, H])``.
    """

    hidden_size: int

    @nn.nowrap
    def initialize_carry(self, batch_size: int) -> jnp.ndarray:
        return jnp.zeros((batch_size, self.hidden_size), jnp.float32)

    @nn.compact
    def __call__(self, carry: jnp.ndarray, x: jnp.ndarray, reset: jnp.ndarray):
        carry = jnp.where(reset[:, None], jnp.zeros_like(carry), carry)
        return nn.GRUCell(self.hidden_size, name="cell")(carry, x)


def unroll(core: GRUCore, params, carry: jnp.ndarray, xs: jnp.ndarray, resets: jnp.ndarray):
    """Run ``core`` over time: ``xs [T, B, F]``, ``resets [T, B]`` -> ``(carry, ys [T, B, H])``."""

    def step(c, inputs):
        x, r = inputs
        return core.apply(params, c, x, r)

    return jax.lax.scan(step, carry, (xs, resets))


class FlatEncoder(nn.Module):
    """Flattens and concatenates observation leaves, then applies an MLP.

    ``obs`` is an array ``[B, ...]`` or a dict of them; with a dict, ``keys`` picks the entries
    (default: all but ``action_mask``, in sorted order). Output ``[B, features[-1]]``.
    """

    features: Sequence[int] = (64, 64)
    keys: Optional[Sequence[str]] = None

    @nn.compact
    def __call__(self, obs: Any) -> jnp.ndarray:
        if isinstance(obs, dict):
            keys = self.keys if self.keys is not None else sorted(
                k for k in obs if k != ACTION_MASK_KEY)
            leaves = [obs[k] for k in keys]
        else:
            leaves = [obs]
        batch = leaves[0].shape[0]
        x = jnp.concatenate(
            [jnp.reshape(leaf, (batch, -1)).astype(jnp.float32) for leaf in leaves], axis=-1)
        return MLP(tuple(self.features), activate_final=True, name="mlp")(x)


class ActorCritic(nn.Module):
    """Encoder -> (optional GRU) -> policy and value heads.

    Attributes:
      num_actions: size of the categorical action space.
      encoder: module mapping the observation pytree ``[B, ...]`` to ``[B, F]``.
      core_size: GRU width; ``None`` makes a feed-forward policy (carry ``()``).
      head_hidden: hidden widths of the policy and value heads.
    """

    num_actions: int
    encoder: nn.Module
    core_size: Optional[int] = 64
    head_hidden: Sequence[int] = ()

    @nn.nowrap
    def initialize_carry(self, batch_size: int):
        if self.core_size is None:
            return ()
        return GRUCore(self.core_size, parent=None).initialize_carry(batch_size)

    @nn.compact
    def __call__(self, carry, obs, reset):
        """One step; see the module docstring for shapes."""
        x = self.encoder(obs)
        if self.core_size is not None:
            carry, x = GRUCore(self.core_size, name="core")(carry, x, reset)
        logits = PolicyHead(self.num_actions, tuple(self.head_hidden), name="policy")(x)
        value = ValueHead(tuple(self.head_hidden), name="value")(x)
        return carry, (logits, value, {})
