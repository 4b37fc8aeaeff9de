"""Checkpoints of a ``TrainState`` and its config with orbax-checkpoint.

Each checkpoint ``<dir>/<update>/`` holds ``state`` (the full ``TrainState``: parameters,
optimiser state, PRNG keys as raw key data, counters and the per-env actor state, so a resumed
run continues bitwise) and ``config`` (JSON of the trainer config plus any extra config, e.g.
the environment's). Orbax writes to a temporary folder and renames it when complete, so a
checkpoint is either whole or absent; the last ``max_to_keep`` are kept.

:func:`read_latest` reads the latest checkpoint without a target (for tools), and
:func:`export_params` copies its params and config alone (in float32 or float16), to evaluate
a run elsewhere.

Restoring checks the saved tree (paths, shapes, dtypes) and config against the current ones
and raises ``ValueError`` listing every difference. ``ppo.num_updates`` may be raised (the run
continues to the new count) while the learning rate is constant; a decaying schedule spans
``num_updates``, so changing it would change the rate of every later update.

Zero-size arrays (a map's (0, 0) observation counts when nothing counts them, an agent's
(0, 0) kept plan when it replans every step) hold no values and orbax refuses to write them:
they are saved as empty nodes and restored from the target, whose own zero-size array is the
value; :func:`read_latest`, without a target, gives ``None`` in their place.

A checkpoint whose files cannot be read (a truncated or corrupt file) raises
:class:`UnreadableCheckpointError`; :meth:`Checkpointer.restore_latest` then sets it aside
(``<update>.corrupt``) with a warning and falls back to the previous one.
"""

from __future__ import annotations

import os
import warnings
from typing import Any, Callable, Mapping, Optional

import jax
import ml_collections
import orbax.checkpoint as ocp

from ecl_jax.files import STORED_DTYPES, stored_floats, widened_floats
from ecl_jax.rl.configs import RESUMABLE_FIELDS, config_diff
from ecl_jax.rl.distributed import assert_same_across_processes


class UnreadableCheckpointError(ValueError):
    """A checkpoint's config or state cannot be read (a truncated or corrupt file)."""


def _is_key(x: Any) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def keys_to_data(tree: Any) -> Any:
    """Replace typed PRNG keys by their raw ``uint32`` key data (``jax.random.key_data``)."""
    return jax.tree.map(lambda x: jax.random.key_data(x) if _is_key(x) else x, tree)


def data_to_keys(data: Any, like: Any) -> Any:
    """Inverse of ``keys_to_data``: wrap key data back where ``like`` holds typed keys."""

    def wrap(d, ref):
        if _is_key(ref):
            return jax.random.wrap_key_data(d, impl=jax.random.key_impl(ref))
        return d

    return jax.tree.map(wrap, data, like)


def _is_empty(x: Any) -> bool:
    return hasattr(x, "shape") and x.size == 0


def drop_empty(tree: Any) -> Any:
    """``tree`` with its zero-size array leaves replaced by ``None`` (an empty node): the tree
    orbax writes, as it refuses arrays of zero size."""
    return jax.tree.map(lambda x: None if _is_empty(x) else x, tree)


def restore_empty(restored: Any, target: Any) -> Any:
    """Inverse of :func:`drop_empty` against ``target``: its zero-size leaves, which hold no
    values, put back where ``restored`` (``drop_empty(target)``'s structure) has ``None``."""
    leaves, treedef = jax.tree.flatten(target)
    kept = iter(jax.tree.leaves(restored))
    return jax.tree.unflatten(treedef, [x if _is_empty(x) else next(kept) for x in leaves])


def _path_name(entry: Any) -> str:
    for attr in ("key", "name", "idx"):
        if hasattr(entry, attr):
            return str(getattr(entry, attr))
    return str(entry)


def _signature(tree: Any) -> dict:
    """``{"a/b/c": (shape, dtype)}`` of the array leaves of ``tree``."""
    out = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        name = "/".join(_path_name(p) for p in path)
        out[name] = (tuple(leaf.shape), str(jax.numpy.dtype(leaf.dtype)))
    return out


def tree_diff(saved: Any, target: Any, limit: int = 20) -> list[str]:
    """Differences between a saved tree's metadata and a target tree."""
    a, b = _signature(saved), _signature(target)
    diffs = [f"{k}: in checkpoint only" for k in sorted(set(a) - set(b))]
    diffs += [f"{k}: missing from checkpoint" for k in sorted(set(b) - set(a))]
    diffs += [f"{k}: checkpoint {a[k]} != expected {b[k]}" for k in sorted(set(a) & set(b))
              if a[k] != b[k]]
    return diffs[:limit] + ([f"... {len(diffs) - limit} more"] if len(diffs) > limit else [])


def _item_handlers() -> dict:
    """The two items of every checkpoint: the state tree and the JSON config."""
    return {"state": ocp.StandardCheckpointHandler(), "config": ocp.JsonCheckpointHandler()}


class Checkpointer:
    """Save and restore ``TrainState`` checkpoints in ``directory``.

    Args:
      directory: folder of the checkpoints (created).
      config: the trainer config; saved with every checkpoint and compared on restore
        (fields in ``configs.RESUMABLE_FIELDS`` may differ).
      extra_config: more config to save and compare (e.g. ``{"env": env_cfg.to_dict()}``).
      max_to_keep: number of most recent checkpoints kept.
    """

    def __init__(self, directory: str | os.PathLike, config: ml_collections.ConfigDict,
                 extra_config: Optional[Mapping[str, Any]] = None, max_to_keep: int = 3):
        self.directory = os.path.abspath(os.fspath(directory))
        self.config_dict = {"trainer": config.to_dict(), **dict(extra_config or {})}
        options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)
        self.manager = ocp.CheckpointManager(self.directory, options=options,
                                             item_handlers=_item_handlers())

    def latest_step(self) -> Optional[int]:
        """The latest checkpoint's step (None if none), the same on every process: each
        process of a multi-host run writes its shards into ``directory``, which must be one
        folder that all of them see (``ValueError`` otherwise)."""
        step = self.manager.latest_step()
        assert_same_across_processes(-1 if step is None else step,
                                     f"the latest checkpoint step in {self.directory} (-1: none)",
                                     "the checkpoints must be on a filesystem every process shares")
        return step

    def all_steps(self) -> list[int]:
        return list(self.manager.all_steps())

    def save(self, step: int, state: Any) -> None:
        """Write ``state`` as checkpoint ``step`` (asynchronously; see ``wait``)."""
        self.manager.save(step, args=ocp.args.Composite(
            state=ocp.args.StandardSave(drop_empty(keys_to_data(state))),
            config=ocp.args.JsonSave(self.config_dict)))

    def wait(self) -> None:
        """Block until pending writes are on disk."""
        self.manager.wait_until_finished()

    def _read(self, step: int, what: str, read: Callable[[], Any]) -> Any:
        try:
            return read()
        except Exception as err:           # orbax and tensorstore raise bare Exceptions
            reason = (str(err).strip().splitlines() or [""])[0][:200]
            raise UnreadableCheckpointError(f"checkpoint {self.directory}/{step}: its {what} cannot be read "
                                            f"({type(err).__name__}: {reason})") from err

    def _check_config(self, step: int) -> None:
        saved = self._read(step, "config", lambda: self.manager.restore(
            step, args=ocp.args.Composite(config=ocp.args.JsonRestore()))["config"])
        ignore = {f"trainer.{f}" for f in RESUMABLE_FIELDS}
        if self.config_dict["trainer"]["ppo"]["lr_schedule"] == "constant":
            ignore.add("trainer.ppo.num_updates")           # a constant rate: the run may go on
        diffs = config_diff(saved, self.config_dict, ignore=ignore)
        if any(d.startswith("trainer.ppo.num_updates:") for d in diffs):
            diffs.append(f"(ppo.lr_schedule={self.config_dict['trainer']['ppo']['lr_schedule']!r} decays over "
                         "ppo.num_updates, so a run cannot be extended; train it in a new workdir)")
        if diffs:
            raise ValueError(f"checkpoint {self.directory}/{step}: config does not match the "
                             "current config:\n  " + "\n  ".join(diffs))

    def resume_step(self) -> Optional[int]:
        """The latest checkpoint whose config reads (``None`` when there is none), checked
        against the current config: a ``ValueError`` lists the differences. Its state is not
        read (see :meth:`restore_latest`)."""
        for step in sorted(self.all_steps(), reverse=True):
            try:
                self._check_config(step)
            except UnreadableCheckpointError:
                continue
            return step
        return None

    def restore(self, step: int, target: Any) -> Any:
        """Checkpoint ``step`` restored into the structure and shardings of ``target``.

        Raises ``ValueError`` if its config or tree differs from the current ones, and
        :class:`UnreadableCheckpointError` if its files cannot be read.
        """
        self._check_config(step)
        target_data = drop_empty(keys_to_data(target))
        metadata = self._read(step, "state metadata", lambda: self.manager.item_metadata(step)["state"])
        diffs = tree_diff(metadata, target_data)
        if diffs:
            raise ValueError(f"checkpoint {self.directory}/{step}: state tree does not match "
                             "the trainer's:\n  " + "\n  ".join(diffs))
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, target_data)
        restored = self._read(step, "state", lambda: self.manager.restore(
            step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract)))["state"])
        return data_to_keys(restore_empty(restored, keys_to_data(target)), target)

    def restore_latest(self, target: Any) -> tuple[Optional[int], Any]:
        """``(step, state)`` of the latest checkpoint that reads, restored into ``target``;
        ``(None, target)`` when none does. An unreadable checkpoint is renamed
        ``<step>.corrupt`` (kept for a look, ignored from then on) with a warning, and the one
        before it is tried."""
        for step in sorted(self.all_steps(), reverse=True):
            try:
                return step, self.restore(step, target)
            except UnreadableCheckpointError as err:
                older = [s for s in self.all_steps() if s < step]
                aside = self._set_aside(step)
                warnings.warn(f"{err}; moved to {aside}; " + (f"falling back to update {max(older)}" if older
                              else "no older checkpoint: training starts from update 0"), stacklevel=2)
        return None, target

    def _set_aside(self, step: int) -> str:
        """Renames checkpoint ``step`` to ``<step>.corrupt`` (the main process does; every
        process then rereads the list of checkpoints)."""
        source = os.path.join(self.directory, str(step))
        aside, n = source + ".corrupt", 1
        while os.path.exists(aside):
            n += 1
            aside = f"{source}.corrupt{n}"
        if jax.process_index() == 0:
            os.rename(source, aside)
        if jax.process_count() > 1:
            from jax.experimental import multihost_utils

            multihost_utils.sync_global_devices(f"checkpoint {step} set aside")
        self.manager.reload()
        return aside

    def close(self) -> None:
        self.manager.wait_until_finished()
        self.manager.close()


def read_latest(directory: str | os.PathLike) -> tuple[int, dict, Any]:
    """``(step, config, state)`` of the latest checkpoint in ``directory``, read without a
    target (for tools that never build a ``TrainState``): ``config`` as saved (``{"trainer":
    ..., **extra}``), ``state`` as a tree of arrays on the default device (PRNG keys as raw
    key data; ``None`` where the saved state held a zero-size array).

    Raises ``ValueError`` if ``directory`` holds no checkpoint.
    """
    directory = os.path.abspath(os.fspath(directory))
    step = None
    if os.path.isdir(directory):
        options = ocp.CheckpointManagerOptions(read_only=True)
        with ocp.CheckpointManager(directory, options=options,
                                   item_handlers=_item_handlers()) as manager:
            step = manager.latest_step()
            if step is not None:
                saved = manager.restore(step, args=ocp.args.Composite(
                    state=ocp.args.StandardRestore(), config=ocp.args.JsonRestore()))
    if step is None:
        raise ValueError(f"no checkpoint in {directory}")
    return step, dict(saved["config"]), saved["state"]


EXPORT_DTYPES = STORED_DTYPES


def export_params(directory: str | os.PathLike, destination: str | os.PathLike, dtype: str = "float32") -> int:
    """Copy the params and config of the latest checkpoint in ``directory`` into a new
    checkpoint in ``destination`` that holds nothing else (no optimiser or actor state), so
    that a run trained on one machine can be evaluated on another (a ResNet-18's Adam state
    triples what travels). ``dtype="float16"`` stores the float32 params rounded to half
    precision (half the bytes, for a checkpoint kept in the repository); :func:`params_in_float32`
    widens them again for the networks, which compute in float32. :func:`read_latest` reads
    the copy, whose state is ``{"params": ...}``; :meth:`Checkpointer.restore` cannot resume
    from it. Returns the step.

    Raises ``ValueError`` if ``directory`` holds no checkpoint, ``destination`` already does,
    or ``dtype`` is not one of :data:`EXPORT_DTYPES`.
    """
    if dtype not in EXPORT_DTYPES:
        raise ValueError(f"dtype={dtype!r}: must be one of {', '.join(EXPORT_DTYPES)}")
    step, config, state = read_latest(directory)
    params = stored_floats(state["params"], dtype)
    destination = os.path.abspath(os.fspath(destination))
    with ocp.CheckpointManager(destination, item_handlers=_item_handlers()) as manager:
        if manager.latest_step() is not None:
            raise ValueError(f"{destination} already holds a checkpoint")
        manager.save(step, args=ocp.args.Composite(
            state=ocp.args.StandardSave({"params": params}),
            config=ocp.args.JsonSave(config)))
        manager.wait_until_finished()
    return step


def params_in_float32(params: Any) -> Any:
    """``params`` with every float16 leaf (a half-precision :func:`export_params` copy) widened
    to float32; other leaves as they are."""
    return widened_floats(params)
