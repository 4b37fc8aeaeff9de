"""PPO, losses, GAE, the data-parallel trainer, checkpoints, logging and configs."""

from ecl_jax.rl.configs import default_config, override_config, validate_config
from ecl_jax.rl.distributed import AXIS, make_mesh, maybe_initialize_distributed
from ecl_jax.rl.gae import compute_gae
from ecl_jax.rl.ppo import ActorState, TrainState, Trainer, Transition, make_train

__all__ = [
    "AXIS", "ActorState", "TrainState", "Trainer", "Transition", "compute_gae",
    "default_config", "make_mesh", "make_train", "maybe_initialize_distributed",
    "override_config", "validate_config",
]
