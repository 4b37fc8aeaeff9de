"""The coarse-to-fine discriminator (paper Section III-E): Proposal-2D and Recog-3D as pure
functions, the threshold policy trained by PPO on its semi-MDP, and the full ``ecl`` agent."""

from ecl_jax.discriminator.config import DiscriminatorConfig
from ecl_jax.discriminator.env import DiscriminatorEnv, discriminator_view
from ecl_jax.discriminator.network import DiscriminatorNetwork
from ecl_jax.discriminator.recognition import (
    decision_reward,
    level_accepts,
    nearest_confirmed,
    points_in_cells,
    proposal_points,
    recognise,
    reject_disc,
    threshold,
    zero_points,
    zero_semantics,
)

__all__ = ["DiscriminatorConfig", "DiscriminatorEnv", "DiscriminatorNetwork", "decision_reward",
           "discriminator_view", "level_accepts", "nearest_confirmed", "points_in_cells", "proposal_points",
           "recognise", "reject_disc", "threshold", "zero_points", "zero_semantics"]
