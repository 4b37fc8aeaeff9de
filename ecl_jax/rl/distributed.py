"""Devices, the data-parallel mesh and multi-host start-up."""

from __future__ import annotations

import os
from typing import Optional, Sequence

import jax
import numpy as np
from jax.sharding import Mesh

# Name of the data-parallel mesh axis; collectives (``lax.pmean``) use it.
AXIS = "data"

# Environment variables that mean "this process is one of several".
_MULTI_PROCESS_VARS = ("SLURM_NTASKS", "OMPI_COMM_WORLD_SIZE", "PMI_SIZE")


def maybe_initialize_distributed() -> bool:
    """Call ``jax.distributed.initialize`` when the environment describes a multi-host job.

    Explicit: ``JAX_COORDINATOR_ADDRESS`` (``host:port``) with ``JAX_NUM_PROCESSES`` and
    ``JAX_PROCESS_ID``. Cluster launchers: SLURM, Open MPI or PMI with more than one task, for
    which JAX finds the coordinator itself. Otherwise nothing happens (single host). Must be
    called before any other JAX call. Returns whether JAX runs distributed.
    """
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
