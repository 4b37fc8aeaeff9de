"""Devices, the data-parallel mesh and multi-host start-up.

A multi-host run is one process per host (or per GPU), each started with the same command and
config; :func:`maybe_initialize_distributed` connects them, the mesh of :func:`make_mesh` spans
the devices of every process, and the trainers run the same jitted programs on all of them.
Process 0 alone writes logs and the host-local files (``metrics.jsonl``, ``tb/``, the
encoders); every process takes part in saving and restoring the orbax checkpoints (each writes
the shards of the per-environment state it holds, process 0 the metadata), so the run's
working directory must be one folder that every process sees (a shared filesystem).
:func:`assert_same_config` stops processes started with different configs before training.
"""

from __future__ import annotations

import hashlib
import json
import os
from typing import Any, Mapping, Optional, Sequence

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh

from ecl_jax.rl.configs import config_diff

# Name of the data-parallel mesh axis; collectives (``lax.pmean``) use it.
AXIS = "data"

# Environment variables that mean "this process is one of several".
_MULTI_PROCESS_VARS = ("SLURM_NTASKS", "OMPI_COMM_WORLD_SIZE", "PMI_SIZE")


def maybe_initialize_distributed() -> bool:
    """Call ``jax.distributed.initialize`` when the environment describes a multi-host job.

    Explicit: ``JAX_COORDINATOR_ADDRESS`` (``host:port``) with ``JAX_NUM_PROCESSES`` and
    ``JAX_PROCESS_ID``. Cluster launchers: SLURM, Open MPI or PMI with more than one task, for
    which JAX finds the coordinator itself. Otherwise nothing happens (single host). Must be
    called before any other JAX call; a second call finds JAX distributed already and does
    nothing. Returns whether JAX runs distributed.
    """
    if jax.distributed.is_initialized():
        return True
    env = os.environ
    coordinator = env.get("JAX_COORDINATOR_ADDRESS")
    if coordinator:
        missing = [v for v in ("JAX_NUM_PROCESSES", "JAX_PROCESS_ID") if v not in env]
        if missing:
            raise ValueError(f"JAX_COORDINATOR_ADDRESS={coordinator!r} is set: {missing} must "
                             "be set too")
        jax.distributed.initialize(coordinator_address=coordinator,
                                   num_processes=int(env["JAX_NUM_PROCESSES"]),
                                   process_id=int(env["JAX_PROCESS_ID"]))
        return True
    for var in _MULTI_PROCESS_VARS:
        if int(env.get(var, "1") or "1") > 1:
            jax.distributed.initialize()
            return True
    return False


def make_mesh(devices: Optional[Sequence[jax.Device]] = None) -> Mesh:
    """1-D mesh over ``devices`` (default: all devices of all hosts) with axis ``AXIS``."""
    devices = list(jax.devices() if devices is None else devices)
    return Mesh(np.asarray(devices), (AXIS,))


def is_main_process() -> bool:
    """True on the process that logs and shows progress (process 0)."""
    return jax.process_index() == 0


def _allgather_bytes(data: bytes) -> list[bytes]:
    """``data`` of every process, in process order (a collective: every process calls it)."""
    sizes = multihost_utils.process_allgather(np.int32(len(data)))
    padded = np.zeros(int(np.max(sizes)), np.uint8)
    padded[:len(data)] = np.frombuffer(data, np.uint8)
    rows = multihost_utils.process_allgather(padded)
    return [bytes(row[:n]) for row, n in zip(np.asarray(rows), np.asarray(sizes))]


def assert_same_config(config: Mapping[str, Any], what: str = "config") -> None:
    """Raise ``ValueError`` on every process unless all processes hold the same ``config``.

    ``config``: a JSON-able nested mapping (e.g. ``cfg.to_dict()``). A collective: every
    process must call it at the same point, before any other collective that depends on the
    config (processes with different configs would otherwise deadlock or silently train
    different models). The message names each field that differs from process 0's and both
    values. Nothing happens in a single-process run.
    """
    if jax.process_count() == 1:
        return
    text = json.dumps(config, sort_keys=True, default=str).encode()
    digests = multihost_utils.process_allgather(
        np.frombuffer(hashlib.sha256(text).digest(), np.uint8))
    if np.all(digests == digests[0]):
        return
    configs = [json.loads(t) for t in _allgather_bytes(text)]
    lines = []
    for process, other in enumerate(configs[1:], start=1):
        lines += [f"process {process}: {d}" for d in
                  config_diff(configs[0], other, labels=("process 0", f"process {process}"))]
    raise ValueError(f"the processes of this run were started with different {what}s "
                     "(every process needs the same command line):\n  " + "\n  ".join(lines))


def any_across_processes(flag: bool) -> bool:
    """True on every process if ``flag`` is True on any (a collective; ``flag`` itself in a
    single-process run). For a decision every process must take the same way, such as
    whether a run's checkpoint folder exists while process 0 may be creating it."""
    if jax.process_count() == 1:
        return bool(flag)
    return bool(np.any(np.asarray(multihost_utils.process_allgather(np.int32(bool(flag))))))


def assert_same_across_processes(value: int, what: str, hint: str = "") -> None:
    """Raise ``ValueError`` on every process unless all processes pass the same int ``value``
    (a collective; nothing happens in a single-process run). The message lists each process's
    ``what`` and then ``hint``."""
    if jax.process_count() == 1:
        return
    values = np.asarray(multihost_utils.process_allgather(np.int32(value))).tolist()
    if len(set(values)) > 1:
        raise ValueError(f"{what} differs between processes: "
                         + ", ".join(f"process {i}: {v}" for i, v in enumerate(values))
                         + (f"; {hint}" if hint else ""))
