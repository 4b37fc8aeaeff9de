"""The ObjectNav environment (brax ``Env`` API), episodes, wrappers, metrics and evaluation."""

from ecl_jax.sim.env import AgentState, EnvConfig, ObjectNavEnv
from ecl_jax.sim.episodes import EpisodeSet, generate_episodes, load_episodes, save_episodes
from ecl_jax.sim.metrics import aggregate, format_table
from ecl_jax.sim.motion import ACTION_NAMES, MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from ecl_jax.sim.wrappers import AutoResetWrapper, wrap_for_training

__all__ = [
    "ACTION_NAMES", "AgentState", "AutoResetWrapper", "EnvConfig", "EpisodeSet", "MOVE_FORWARD", "ObjectNavEnv",
    "STOP", "TURN_LEFT", "TURN_RIGHT", "aggregate", "format_table", "generate_episodes", "load_episodes",
    "save_episodes", "wrap_for_training",
]
