"""Generalised advantage estimation over time-major rollouts."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def compute_gae(truncation: jnp.ndarray, termination: jnp.ndarray, rewards: jnp.ndarray,
                values: jnp.ndarray, bootstrap_value: jnp.ndarray, lambda_: float = 0.95,
                discount: float = 0.99):
    """GAE(lambda) with brax's conventions for episode ends.

    Args:
      truncation: ``[T, B]`` 1 where the episode was cut by a time limit at step ``t`` (the next
        observation belongs to a new episode, so the step's delta and advantage are zeroed, as in
        brax: no target for the value there).
      termination: ``[T, B]`` 1 where the episode truly ended at step ``t`` (no bootstrap).
      rewards: ``[T, B]`` rewards ``r_t``.
      values: ``[T, B]`` ``V(s_t)``.
      bootstrap_value: ``[B]`` ``V(s_T)``.
      lambda_: GAE lambda; discount: gamma, or ``[T, B]`` the discount of each step's next
        value (gamma^k for a semi-MDP step that lasted k env steps).

    Returns:
      ``(returns, advantages)``, both ``[T, B]``, gradient-stopped: ``returns = A + V`` are the
      value targets (equal to brax's ``vs``) and ``A_t = sum_k (gamma lambda)^k delta_{t+k}`` is
      the standard GAE advantage. (brax's ``compute_gae`` returns ``r_t + gamma vs_{t+1} - V_t``
      instead, which equals this only for ``lambda = 1``.)
    """
    truncation_mask = 1.0 - truncation.astype(values.dtype)
    not_done = 1.0 - termination.astype(values.dtype)
    discounts = jnp.broadcast_to(jnp.asarray(discount, values.dtype), values.shape)
    next_values = jnp.concatenate([values[1:], bootstrap_value[None]], axis=0)
    deltas = (rewards + discounts * not_done * next_values - values) * truncation_mask

    def backward(acc, inputs):
        delta, nd, tm, gamma = inputs
        acc = delta + gamma * lambda_ * nd * tm * acc
        return acc, acc

    _, advantages = jax.lax.scan(backward, jnp.zeros_like(bootstrap_value),
                                 (deltas, not_done, truncation_mask, discounts), reverse=True)
    returns = advantages + values
    return jax.lax.stop_gradient(returns), jax.lax.stop_gradient(advantages)
