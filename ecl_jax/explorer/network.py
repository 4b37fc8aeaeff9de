"""The explorer's policy pi_phi (paper Section III-D, Fig. 4) as a Flax module following the PPO
trainer's network protocol (:mod:`ecl_jax.models.recurrent`).

Encoders: a UNet encoder (four downsampling blocks) over the M2D crop, F_phi (PointNet) over
the M3D points and, with ``visual``, F_theta (the ECL ResNet) over the RGB frame; with the goal
category's embedding they feed a GRU. Each of the N_E candidates is scored by an MLP over the
GRU's output and that candidate's own features (offset, distance, gain, mode), so a logit
belongs to its slot whatever order the slots come in; masked slots get -1e8 (Eq. 6, the
trainer's :func:`~ecl_jax.rl.losses.mask_logits` applies the same to every policy).

F_theta and F_phi come from ECL pretraining when ``NetworkConfig.pretrained`` names a run:
their modules and variables are read once (:func:`load_pretrained`) and become the initial
values of the ``f_theta`` / ``f_phi`` parameters; ``freeze_pretrained`` stops their gradients
(Table VI: with and without the pretrained encoders; fine-tuned with it off).
"""

from __future__ import annotations

from typing import Any, Optional

import flax.linen as nn
import jax
import jax.numpy as jnp

from ecl_jax.explorer.config import NetworkConfig
from ecl_jax.models.heads import MLP, ValueHead
from ecl_jax.models.recurrent import GRUCore
from ecl_jax.models.unet import UNetEncoder
from ecl_jax.pretrain.network import PointEncoder, VisualEncoder, rgb_to_float
from ecl_jax.scenes.classes import NUM_GOAL_CATEGORIES

MASK_VALUE = -1e8  # Eq. 6: V


class Pretrained:
    """ECL's encoders held by the network: ``{"f_theta": (module, variables), "f_phi": ...}``,
    compared by identity (a module field must not compare arrays)."""

    def __init__(self, encoders: dict):
        self.encoders = encoders

    def __getitem__(self, name):
        return self.encoders[name]


def load_pretrained(path: str) -> Pretrained:
    """F_theta and F_phi of an ECL run or encoders directory (``ecl_jax.pretrain.read_encoders``)."""
    from ecl_jax.pretrain.encoders import read_encoders

    _, _, encoders = read_encoders(path)
    return Pretrained(encoders)


def masked_logits(logits: jax.Array, mask: jax.Array) -> jax.Array:
    """Eq. 6: logits of invalid candidates replaced by V = -1e8."""
    return jnp.where(mask, logits, MASK_VALUE)


def encoder_features(owner: nn.Module, name: str, default: nn.Module, *inputs):
    """Features of ``owner``'s encoder ``name`` ('f_theta' or 'f_phi'): the pretrained one of
    ``owner.pretrained`` (its variables a parameter of ``owner`` initialised from the
    checkpoint, frozen with ``owner.config.freeze_pretrained``), else ``default``'s."""
    if owner.pretrained is None:
        return default(*inputs)
    module, variables = owner.pretrained[name]
    params = owner.param(name, lambda _: jax.tree.map(jnp.asarray, variables["params"]))
    if owner.config.freeze_pretrained:
        params = jax.lax.stop_gradient(params)
    return module.apply({"params": params}, *inputs)


class ExplorerNetwork(nn.Module):
    """``apply(params, carry [B, core], obs, reset [B]) -> (carry, (logits [B, N_E], value [B],
    aux))``; ``obs`` as :func:`ecl_jax.explorer.env.explorer_view` gives it, batched. The
    logits come masked (Eq. 6)."""

    num_goals: int
    config: NetworkConfig = NetworkConfig()
    pretrained: Optional[Pretrained] = None

    @nn.nowrap
    def initialize_carry(self, batch_size: int):
        return GRUCore(self.config.core_size, parent=None).initialize_carry(batch_size)

    def _encoder(self, name: str, default: nn.Module, *inputs):
        return encoder_features(self, name, default, *inputs)

    @nn.compact
    def __call__(self, carry, obs: Any, reset):
        cfg = self.config
        maps = obs["map"].astype(jnp.float32) / 255.0
        features = [UNetEncoder(cfg.unet_features, output="flatten", out_features=cfg.core_size, name="map")(maps),
                    self._encoder("f_phi", PointEncoder(cfg.point_features, name="f_phi"), obs["points"],
                                  obs["points_valid"]),
                    nn.Embed(NUM_GOAL_CATEGORIES, 32, name="goal")(obs["goal"].astype(jnp.int32))]
        if cfg.visual:
            visual = VisualEncoder(width=cfg.visual_width, name="f_theta")
            features.append(self._encoder("f_theta", visual, rgb_to_float(obs["rgb"])))
        x = nn.relu(nn.Dense(cfg.core_size, name="fuse")(jnp.concatenate(features, axis=-1)))
        carry, h = GRUCore(cfg.core_size, name="core")(carry, x, reset)
        candidates = nn.relu(nn.Dense(64, name="candidate")(obs["candidates"].astype(jnp.float32)))
        joint = jnp.concatenate([jnp.broadcast_to(h[:, None, :], h.shape[:1] + (self.num_goals, h.shape[-1])),
                                 candidates], axis=-1)
        logits = MLP((cfg.head_hidden, 1), name="policy")(joint)[..., 0]
        value = ValueHead((cfg.head_hidden,), name="value")(h)
        return carry, (masked_logits(logits, obs["action_mask"]), value, {})
