"""The discriminator's threshold policy (paper Section III-E, Fig. 4) as a Flax module following
the PPO trainer's network protocol (:mod:`ecl_jax.models.recurrent`).

F_theta (the ECL ResNet, with ``visual``) over the frame and F_phi (PointNet) over the
proposal's points, with the goal's embedding, Recog-3D's answer at every level and the pending
flag, feed a GRU; an MLP head gives the N_D logits (masked by ``obs['action_mask']``, Eq. 6) and
another the value. The widths are the explorer's :class:`~ecl_jax.explorer.config.NetworkConfig`
(``unet_features`` unused); ``pretrained`` names an ECL run whose F_theta and F_phi initialise
the encoders (frozen with ``freeze_pretrained``), as in the explorer (Table VI's rows).
"""

from __future__ import annotations

from typing import Any, Optional

import flax.linen as nn
import jax.numpy as jnp

from ecl_jax.explorer.config import NetworkConfig
from ecl_jax.explorer.network import Pretrained, encoder_features, masked_logits
from ecl_jax.models.heads import MLP, ValueHead
from ecl_jax.models.recurrent import GRUCore
from ecl_jax.pretrain.network import PointEncoder, VisualEncoder, rgb_to_float
from ecl_jax.scenes.classes import NUM_GOAL_CATEGORIES


class DiscriminatorNetwork(nn.Module):
    """``apply(params, carry [B, core], obs, reset [B]) -> (carry, (logits [B, N_D], value [B],
    aux))``; ``obs`` as :func:`ecl_jax.discriminator.env.discriminator_view` gives it, batched."""

    num_levels: int
    config: NetworkConfig = NetworkConfig()
    pretrained: Optional[Pretrained] = None

    @nn.nowrap
    def initialize_carry(self, batch_size: int):
        return GRUCore(self.config.core_size, parent=None).initialize_carry(batch_size)

    @nn.compact
    def __call__(self, carry, obs: Any, reset):
        cfg = self.config
        levels = obs["levels"].astype(jnp.float32).reshape(obs["levels"].shape[0], -1)
        features = [encoder_features(self, "f_phi", PointEncoder(cfg.point_features, name="f_phi"), obs["points"],
                                     obs["points_valid"]),
                    nn.Embed(NUM_GOAL_CATEGORIES, 32, name="goal")(obs["goal"].astype(jnp.int32)),
                    nn.relu(nn.Dense(64, name="levels")(levels)), obs["pending"].astype(jnp.float32)[:, None]]
        if cfg.visual:
            visual = VisualEncoder(width=cfg.visual_width, name="f_theta")
            features.append(encoder_features(self, "f_theta", visual, rgb_to_float(obs["rgb"])))
        x = nn.relu(nn.Dense(cfg.core_size, name="fuse")(jnp.concatenate(features, axis=-1)))
        carry, h = GRUCore(cfg.core_size, name="core")(carry, x, reset)
        logits = MLP((cfg.head_hidden, self.num_levels), name="policy")(h)
        value = ValueHead((cfg.head_hidden,), name="value")(h)
        return carry, (masked_logits(logits, obs["action_mask"]), value, {})
