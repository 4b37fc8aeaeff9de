"""The dual-thinking explorer (paper Section III-D): frontier and compass candidates, its
network, the semi-MDP it is trained in with PPO, and the ``explorer`` agent."""

from ecl_jax.explorer.config import ExplorerConfig, NetworkConfig
from ecl_jax.explorer.env import ExplorerEnv, explorer_view, select_candidates, step_rewards
from ecl_jax.explorer.network import ExplorerNetwork, load_pretrained, masked_logits

__all__ = ["ExplorerConfig", "ExplorerEnv", "ExplorerNetwork", "NetworkConfig", "explorer_view", "load_pretrained",
           "masked_logits", "select_candidates", "step_rewards"]
