"""ECL pretraining: E2-CL exploration (R_V + alpha R_A by PPO), BA (L_CE) and GC (L_ECL) in one
data-parallel training step, with F_theta and F_phi exported for the later stages.

    from ecl_jax.pretrain import default_config, train, load_encoder
    result = train(default_config(), "runs/ecl")                  # 819,200 frames
    f_theta, variables = load_encoder("runs/ecl/encoders/f_theta")
"""

from ecl_jax.pretrain.augment import AugmentConfig, augment, augment_batch
from ecl_jax.pretrain.config import default_config, get_preset, tiny_config, validate
from ecl_jax.pretrain.encoders import (checkpoint_encoders, config_from_saved, export_encoders,
                                       load_encoder, load_encoders, read_encoders, save_encoder,
                                       save_encoders)
from ecl_jax.pretrain.env import ExplorationEnv, build_env
from ecl_jax.pretrain.network import E2CLNetwork, PointEncoder, VisualEncoder, make_network
from ecl_jax.pretrain.objectives import (make_aux_loss_fn, make_ecl_loss,
                                         make_intrinsic_reward_fn, masked_ecl_loss,
                                         window_actions, window_index, window_valid)
from ecl_jax.pretrain.report import load_metrics, plot_curves, summarize, summarize_runs
from ecl_jax.pretrain.train import (make_parts, make_trainer, random_walk_config, run_experiment,
                                    train)

__all__ = [
    "AugmentConfig", "E2CLNetwork", "ExplorationEnv", "PointEncoder", "VisualEncoder",
    "augment", "augment_batch", "build_env", "checkpoint_encoders", "config_from_saved",
    "default_config", "export_encoders", "get_preset", "load_encoder",
    "load_encoders", "load_metrics", "read_encoders", "make_aux_loss_fn", "make_ecl_loss",
    "make_intrinsic_reward_fn", "make_network", "make_parts", "make_trainer",
    "masked_ecl_loss", "plot_curves", "random_walk_config", "run_experiment", "save_encoder",
    "save_encoders", "summarize", "summarize_runs", "tiny_config", "train", "validate",
    "window_actions", "window_index", "window_valid",
]
