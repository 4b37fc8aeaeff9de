"""UNet-style encoder for the 2-D semantic map M2D (paper Sec. III-D).

The explorer's map encoder is the contracting half of a UNet: four downsampling blocks, each two
3x3 convolutions with GroupNorm and ReLU followed by a 2x2 max-pool.

Shapes: ``maps [B, X, X, K]`` (channels last, K = C + 2 map channels) -> ``(feature [B, D],
skips)`` where ``skips`` holds the pre-pool feature map of every block (``[B, X / 2^i, X / 2^i,
c_i]``) for a decoder, if one is ever wanted, and ``feature`` is the flattened (or pooled)
output of the last block.
"""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax.numpy as jnp

from ecl_jax.models.resnet import _group_norm, conv_without_bias


class DownBlock(nn.Module):
    """Two (conv 3x3 -> GroupNorm -> ReLU) layers, returned before the 2x2 max-pool."""

    features: int
    num_groups: int = 8
    conv: str = "auto"

    @nn.compact
    def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
        for _ in range(2):
            x = conv_without_bias(impl=self.conv)(self.features, (3, 3))(x)
            x = nn.relu(_group_norm(self.features, self.num_groups)(x))
        return x


class UNetEncoder(nn.Module):
    """Four (by default) downsampling blocks; output ``[B, D]``.

    Attributes:
      features: channels of each block; its length is the number of downsamplings (4 in the
        paper).
      num_groups: GroupNorm groups.
      output: ``"flatten"`` keeps the spatial layout of the last map (``D = (X/16)^2 c_4``),
        ``"mean"`` averages it away (``D = c_4``).
      out_features: if set, a final Dense layer maps the feature to this width.
      conv: how the convolutions are computed, ``"auto"``, ``"xla"`` or ``"explicit_grad"``
        (:func:`ecl_jax.models.conv.conv_function`).
    """

    features: Sequence[int] = (32, 64, 128, 256)
    num_groups: int = 8
    output: str = "flatten"
    out_features: int | None = None
    conv: str = "auto"

    @nn.compact
    def __call__(self, maps: jnp.ndarray, return_skips: bool = False):
        """``maps: [B, X, X, K]`` -> ``[B, D]`` (and the list of skips if ``return_skips``)."""
        if self.output not in ("flatten", "mean"):
            raise ValueError(f"UNetEncoder.output={self.output!r}: must be one of "
                             "('flatten', 'mean')")
        x = maps.astype(jnp.float32)
        skips = []
        for i, width in enumerate(self.features):
            x = DownBlock(width, self.num_groups, self.conv, name=f"down_{i}")(x)
            skips.append(x)
            x = nn.max_pool(x, (2, 2), strides=(2, 2))
        if self.output == "mean":
            feature = jnp.mean(x, axis=(-3, -2))
        else:
            feature = x.reshape(x.shape[:-3] + (-1,))
        if self.out_features is not None:
            feature = nn.relu(nn.Dense(self.out_features, name="out")(feature))
        return (feature, skips) if return_skips else feature
