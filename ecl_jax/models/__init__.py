"""Flax modules: visual, point-cloud and map encoders, recurrent core, heads, actor-critics."""

from ecl_jax.models.heads import (MLP, ActionEmbedding, PolicyHead, ProjectionHead, ValueHead,
                                  l2_normalize)
from ecl_jax.models.pointnet import PointNet
from ecl_jax.models.recurrent import (ACTION_MASK_KEY, ActorCritic, FlatEncoder, GRUCore,
                                      unroll)
from ecl_jax.models.resnet import (BasicBlock, BottleneckBlock, ResNet, ResNet18, ResNet50,
                                   make_resnet)
from ecl_jax.models.unet import DownBlock, UNetEncoder

__all__ = [
    "ACTION_MASK_KEY", "ActionEmbedding", "ActorCritic", "BasicBlock", "BottleneckBlock",
    "DownBlock", "FlatEncoder", "GRUCore", "MLP", "PointNet", "PolicyHead", "ProjectionHead",
    "ResNet", "ResNet18", "ResNet50", "UNetEncoder", "ValueHead", "l2_normalize", "make_resnet",
    "unroll",
]
