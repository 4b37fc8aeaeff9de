"""The Python loop around ``Trainer.epoch``: resume, checkpoints, logs, NaN guard.

``run(config, workdir, env, network)`` trains for ``config.ppo.num_updates`` updates. If
``<workdir>/checkpoints`` holds a checkpoint, the run resumes from the latest one (its config
and tree must match, see ``checkpoint.Checkpointer``); stopping at update ``N`` and resuming
gives, at every later update, the parameters of an uninterrupted run (bitwise on CPU). The
config is checked against the checkpoint before any work (:func:`check_resume`). A finished
run says so and trains nothing; raising ``ppo.num_updates`` (constant learning rate) continues
it. A checkpoint that cannot be read is set aside with a warning and the one before it used.
``metrics.jsonl`` is cut back to the update resumed from (so rows of updates run again after
the last checkpoint, or of another run in the same workdir, never mix in), and tensorboard
hides the events past it.

A non-finite loss, reward term or gradient norm stops the run with ``NonFiniteError`` naming
the update and the terms; nothing from that update is saved, so the latest checkpoint on disk
is the last good one.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from typing import Any, Callable, Mapping, Optional

import jax
import ml_collections
import numpy as np
import optax

from ecl_jax.rl.checkpoint import Checkpointer
from ecl_jax.rl.distributed import any_across_processes, assert_same_config, is_main_process
from ecl_jax.rl.logger import MetricLogger
from ecl_jax.rl.ppo import TrainState, Trainer

# Metrics whose non-finite value stops a run.
GUARDED_PREFIXES = ("loss/", "aux/", "reward/", "grad_norm")


class NonFiniteError(FloatingPointError):
    """A loss, reward or gradient became NaN or Inf."""


def check_finite(metrics: Mapping[str, float], update: int,
                 last_checkpoint: Optional[int] = None) -> None:
    """Raise ``NonFiniteError`` naming ``update`` and every non-finite guarded metric."""
    bad = [f"{k}={v}" for k, v in sorted(metrics.items())
           if k.startswith(GUARDED_PREFIXES) and not math.isfinite(v)]
    if bad:
        where = ("no checkpoint was written" if last_checkpoint is None
                 else f"last good checkpoint: update {last_checkpoint}")
        raise NonFiniteError(f"update {update}: non-finite {', '.join(bad)} ({where})")


def host_scalars(metrics: Mapping[str, jax.Array]) -> dict[str, float]:
    """Replicated device scalars -> Python floats (works on every host of a multi-host run)."""
    return {k: float(np.asarray(v.addressable_data(0))) for k, v in metrics.items()}


def check_resume(config: ml_collections.ConfigDict, workdir: str | os.PathLike,
                 extra_config: Optional[Mapping[str, Any]] = None) -> Optional[int]:
    """The update a run in ``workdir`` would resume from (``None``: it starts afresh), after
    checking the latest checkpoint's config against ``config`` and ``extra_config``: a
    ``ValueError`` lists the differences, or says that the checkpoint is already past
    ``ppo.num_updates``. Reads configs only (cheap: call it before building anything)."""
    directory = os.path.join(os.fspath(workdir), "checkpoints")
    # Every process takes the same branch (the Checkpointer below runs collectives): one that
    # looks after process 0 has created the folder would otherwise take the other.
    if not any_across_processes(os.path.isdir(directory)):
        return None
    ckpt = Checkpointer(directory, config, extra_config, max_to_keep=config.run.max_to_keep)
    try:
        step = ckpt.resume_step()
    finally:
        ckpt.close()
    if step is not None and step > config.ppo.num_updates:
        raise ValueError(f"{directory}/{step}: the run has trained {step} updates, more than "
                         f"ppo.num_updates={config.ppo.num_updates}; raise it to continue the run, or "
                         "train in a new workdir")
    return step


@dataclasses.dataclass
class RunResult:
    """``state`` after the last update run; ``metrics`` of that update (host floats);
    ``update``: updates done in total."""

    state: TrainState
    metrics: dict
    update: int


def run(config: ml_collections.ConfigDict, workdir: str | os.PathLike, env: Any, network: Any,
        *, aux_loss_fn: Optional[Callable] = None,
        intrinsic_reward_fn: Optional[Callable] = None,
        optimizer: Optional[optax.GradientTransformation] = None,
        mesh: Optional[jax.sharding.Mesh] = None,
        extra_config: Optional[Mapping[str, Any]] = None,
        stop_at_update: Optional[int] = None,
        on_update: Optional[Callable[[int, TrainState, dict], None]] = None) -> RunResult:
    """Train (or resume training) in ``workdir``.

    Args:
      config: trainer config (``ecl_jax.rl.configs.default_config``), validated.
      workdir: output folder: ``checkpoints/``, ``metrics.jsonl``, ``tb/``.
      env, network, aux_loss_fn, intrinsic_reward_fn, optimizer, mesh: see ``Trainer``.
      extra_config: more config saved with (and checked against) each checkpoint.
      stop_at_update: stop (with a checkpoint) after this many updates in total, as if the job
        were killed there; a later call resumes.
      on_update: called on every process after each update (logged and checkpointed) with
        ``(update, state, metrics)``; the next update donates ``state``, so copy what is kept.

    Every process of a multi-host run calls ``run`` with the same arguments; it stops with a
    ``ValueError`` naming the fields, before any work, if their configs differ.
    """
    assert_same_config({"trainer": config.to_dict(), **dict(extra_config or {})})
    workdir = os.fspath(workdir)
    check_resume(config, workdir, extra_config)
    trainer = Trainer(config, env, network, aux_loss_fn=aux_loss_fn,
                      intrinsic_reward_fn=intrinsic_reward_fn, optimizer=optimizer, mesh=mesh)
    total = config.ppo.num_updates
    end = total if stop_at_update is None else min(total, stop_at_update)
    ckpt = Checkpointer(os.path.join(workdir, "checkpoints"), config, extra_config,
                        max_to_keep=config.run.max_to_keep)
    state = trainer.init(jax.random.key(config.seed))
    logger = None
    metrics: dict = {}
    try:
        start, state = ckpt.restore_latest(state)
        start = start or 0
        last_saved = start if start else None
        if start >= total and is_main_process():
            print(f"{workdir}: the run is finished (update {start} of ppo.num_updates={total}); nothing to "
                  "train (raise ppo.num_updates to continue it)", flush=True)
        logger = MetricLogger(workdir, total, start, initial_env_steps=start * trainer.env_steps_per_update,
                              tensorboard=config.run.tensorboard,
                              progress_bar=config.run.progress_bar, enabled=is_main_process())
        for update in range(start + 1, end + 1):
            t0 = time.perf_counter()
            state, device_metrics = trainer.epoch(state)
            metrics = host_scalars(device_metrics)       # waits for the update to finish
            seconds = time.perf_counter() - t0
            try:
                check_finite(metrics, update, last_saved)
            except NonFiniteError:
                ckpt.wait()
                raise
            if update % config.run.log_every == 0 or update == end:
                logger.log(update, update * trainer.env_steps_per_update, metrics,
                           trainer.env_steps_per_update / max(seconds, 1e-9))
            if update % config.run.checkpoint_every == 0 or update == end:
                ckpt.save(update, state)
                last_saved = update
            logger.advance()
            if on_update is not None:
                on_update(update, state, metrics)
    finally:
        ckpt.close()
        if logger is not None:
            logger.close()
    return RunResult(state=state, metrics=metrics, update=max(start, end))


def main(argv: Optional[list[str]] = None) -> None:
    """Command line: ``python -m ecl_jax.rl.train_loop WORKDIR [field=value ...]`` trains the
    recurrent PPO agent on the toy ``TMaze`` (a smoke test of the whole loop). On several hosts:
    the same command on each, see :mod:`ecl_jax.rl.distributed`."""
    import argparse

    from ecl_jax.models import ActorCritic, FlatEncoder
    from ecl_jax.rl.configs import override_config, default_config
    from ecl_jax.rl.distributed import maybe_initialize_distributed
    from ecl_jax.rl.toy_envs import TMaze

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("workdir")
    parser.add_argument("overrides", nargs="*", help="config overrides, e.g. ppo.lr=3e-3")
    args = parser.parse_args(argv)
    maybe_initialize_distributed()
    base = default_config()
    base.ppo.num_envs, base.ppo.rollout_length, base.ppo.num_updates = 32, 16, 50
    base.ppo.lr = 3e-3
    cfg = override_config(base, args.overrides)
    env = TMaze(4)
    result = run(cfg, args.workdir, env, ActorCritic(env.num_actions, FlatEncoder((16,)), 16),
                 extra_config={"env": {"name": "TMaze", "length": env.length}})
    if is_main_process():
        print(json.dumps(result.metrics, indent=1, sort_keys=True))


if __name__ == "__main__":
    main()
