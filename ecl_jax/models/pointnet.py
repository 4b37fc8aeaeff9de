"""PointNet encoder for the 3-D semantic point cloud M3D.

A shared MLP is applied to every point independently and a max-pool over points gives an
order-invariant global feature (Qi et al., 2017). Points are ``xyz`` (metres) followed by
per-class probabilities, as the GC branch of ECL feeds them (paper Sec. III-C: ``Q x (C + 3)``).

Shapes: ``points [B, Q, F]`` and optional ``mask [B, Q]`` (True for real points; padded slots
are ignored by the max-pool) -> ``[B, D]`` with ``D = features[-1]``.
"""

from __future__ import annotations

from typing import Optional, Sequence

import flax.linen as nn
import jax.numpy as jnp


class PointNet(nn.Module):
    """Shared per-point MLP followed by masked max pooling.

    Attributes:
      features: widths of the shared MLP layers (the last one is the output width).
      use_norm: LayerNorm after each hidden layer (per point, so independent of batch and Q).
    """

    features: Sequence[int] = (64, 128, 256)
    use_norm: bool = True

    @nn.compact
    def __call__(self, points: jnp.ndarray, mask: Optional[jnp.ndarray] = None) -> jnp.ndarray:
        """``points: [B, Q, F]``, ``mask: [B, Q]`` bool -> global feature ``[B, D]``.

        A cloud with no valid point pools to zeros.
        """
        x = points.astype(jnp.float32)
        for i, width in enumerate(self.features):
            x = nn.Dense(width, name=f"mlp_{i}")(x)
            if i < len(self.features) - 1:
                if self.use_norm:
                    x = nn.LayerNorm(name=f"norm_{i}")(x)
                x = nn.relu(x)
        if mask is None:
            return jnp.max(x, axis=-2)
        x = jnp.where(mask[..., None], x, -jnp.inf)
        pooled = jnp.max(x, axis=-2)
        return jnp.where(jnp.any(mask, axis=-1, keepdims=True), pooled, 0.0)
