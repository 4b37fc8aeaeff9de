"""Small heads: MLP, policy and value heads, projection heads, action embedding.

All heads act on the last axis, so any leading batch axes (``[B]``, ``[T, B]``) pass through.
"""

from __future__ import annotations

from typing import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np


class MLP(nn.Module):
    """Dense layers with an activation between them (none after the last).

    Attributes:
      features: layer widths; the last one is the output width.
      activation: nonlinearity between layers.
      activate_final: apply the activation after the last layer too.
      layer_norm: LayerNorm before each hidden activation.
    """

    features: Sequence[int]
    activation: Callable[[jnp.ndarray], jnp.ndarray] = nn.relu
    activate_final: bool = False
    layer_norm: bool = False
    kernel_init: Callable = nn.initializers.orthogonal(np.sqrt(2.0))

    @nn.compact
    def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
        """``x: [..., F]`` -> ``[..., features[-1]]``."""
        for i, width in enumerate(self.features):
            x = nn.Dense(width, kernel_init=self.kernel_init, name=f"dense_{i}")(x)
            if i < len(self.features) - 1 or self.activate_final:
                if self.layer_norm:
                    x = nn.LayerNorm(name=f"norm_{i}")(x)
                x = self.activation(x)
        return x


class PolicyHead(nn.Module):
    """Categorical policy logits ``[..., num_actions]`` (small init: near-uniform at start)."""

    num_actions: int
    hidden: Sequence[int] = ()
    init_scale: float = 0.01

    @nn.compact
    def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
        if self.hidden:
            x = MLP(tuple(self.hidden), activate_final=True, name="mlp")(x)
        return nn.Dense(self.num_actions, kernel_init=nn.initializers.orthogonal(self.init_scale),
                        name="logits")(x)


class ValueHead(nn.Module):
    """State value ``[...]`` (the trailing size-1 axis is squeezed)."""

    hidden: Sequence[int] = ()

    @nn.compact
    def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
        if self.hidden:
            x = MLP(tuple(self.hidden), activate_final=True, name="mlp")(x)
        v = nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0), name="value")(x)
        return jnp.squeeze(v, -1)


def l2_normalize(x: jnp.ndarray, axis: int = -1, eps: float = 1e-8) -> jnp.ndarray:
    """``x / max(||x||, eps)`` along ``axis`` (the paper's ``Normalize``)."""
    norm = jnp.sqrt(jnp.sum(jnp.square(x), axis=axis, keepdims=True))
    return x / jnp.maximum(norm, eps)


class ProjectionHead(nn.Module):
    """MLP projection into a contrastive embedding space, L2-normalised by default.

    Used for ``z = Normalize(F_theta(o))`` (Eq. 1) and for the 2-D/3-D embeddings ``e^v, e^g``
    (Eq. 4-5). ``[..., F] -> [..., features[-1]]``.
    """

    features: Sequence[int] = (256, 128)
    normalize: bool = True

    @nn.compact
    def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
        z = MLP(tuple(self.features), name="mlp")(x)
        return l2_normalize(z) if self.normalize else z


class ActionEmbedding(nn.Module):
    """``a_hat = MLP(a)`` of Eq. 2: integer actions ``[...]`` -> embeddings ``[..., D]``.

    The action enters as a one-hot vector of ``num_actions``.
    """

    num_actions: int
    features: Sequence[int] = (32, 32)
    normalize: bool = False

    @nn.compact
    def __call__(self, actions: jnp.ndarray) -> jnp.ndarray:
        one_hot = jax.nn.one_hot(actions, self.num_actions)
        e = MLP(tuple(self.features), name="mlp")(one_hot)
        return l2_normalize(e) if self.normalize else e
