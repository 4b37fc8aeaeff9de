"""PPO, losses, GAE, the data-parallel trainer, checkpoints, logging and configs."""

from ecl_jax.rl import losses
from ecl_jax.rl.checkpoint import Checkpointer
from ecl_jax.rl.configs import default_config, override_config, validate_config
from ecl_jax.rl.distributed import AXIS, make_mesh, maybe_initialize_distributed
from ecl_jax.rl.gae import compute_gae
from ecl_jax.rl.logger import MetricLogger
from ecl_jax.rl.ppo import ActorState, TrainState, Trainer, Transition, make_train
from ecl_jax.rl.train_loop import NonFiniteError, RunResult, run

__all__ = [
    "AXIS", "ActorState", "Checkpointer", "MetricLogger", "NonFiniteError", "RunResult",
    "TrainState", "Trainer", "Transition", "compute_gae", "default_config", "losses",
    "make_mesh", "make_train", "maybe_initialize_distributed", "override_config", "run",
    "validate_config",
]
