"""Pretrained F_theta and F_phi on disk, for the later stages to load by path.

Layout of ``<dir>`` (written by :func:`save_encoders` at the end of a pretraining run, into
``<workdir>/encoders``)::

    <dir>/f_theta/module.json       {"module": "VisualEncoder", "fields": {...}}
    <dir>/f_theta/params.msgpack    the module's variables ({"params": ...}), flax msgpack
    <dir>/f_phi/...                 the same for PointEncoder
    <dir>/heads.msgpack             projection heads (e_v, e_g), BA head, action embedding
    <dir>/config.json               the experiment config of the run

The files are host-local (written by one process, numpy arrays), so a multi-host run writes
them from its main process only; the run's full ``TrainState`` checkpoints (orbax, under
``<workdir>/checkpoints``) stay the way to resume.

    module, variables = load_encoder("<workdir>/encoders/f_theta")
    features = module.apply(variables, rgb_float)          # [B, D]
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any

import jax
import numpy as np
from flax import serialization

from ecl_jax.pretrain.network import PointEncoder, VisualEncoder

MODULES = {"VisualEncoder": VisualEncoder, "PointEncoder": PointEncoder}
HEADS = ("ba_head", "action_embedding", "proj_v", "proj_g")


def _fields(module) -> dict:
    names = [f.name for f in dataclasses.fields(module) if f.name not in ("parent", "name")]
    out = {}
    for n in names:
        v = getattr(module, n)
        out[n] = list(v) if isinstance(v, tuple) else v
    return out


def _host(x):
    """A host numpy copy (of one addressable shard when ``x`` spans several processes)."""
    if hasattr(x, "addressable_data") and not getattr(x, "is_fully_addressable", True):
        x = x.addressable_data(0)
    return np.asarray(x)


def _save_tree(path: str, tree: Any) -> None:
    data = serialization.msgpack_serialize(serialization.to_state_dict(jax.tree.map(_host, tree)))
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)                    # whole or absent


def _restore_tree(path: str) -> Any:
    with open(path, "rb") as f:
        return serialization.msgpack_restore(f.read())



def save_encoder(path: str, module, variables: Any) -> None:
    """Writes one module (``VisualEncoder`` or ``PointEncoder``) and its variables."""
    name = type(module).__name__
    if name not in MODULES:
        raise ValueError(f"module {name!r}: must be one of {tuple(MODULES)}")
    os.makedirs(path, exist_ok=True)
    with open(os.path.join(path, "module.json"), "w", encoding="utf-8") as f:
        json.dump({"module": name, "fields": _fields(module)}, f, indent=1)
    _save_tree(os.path.join(path, "params.msgpack"), variables)


def load_encoder(path: str):
    """``(module, variables)`` saved by :func:`save_encoder` at ``path``."""
    spec_path = os.path.join(path, "module.json")
    if not os.path.exists(spec_path):
        raise FileNotFoundError(f"{spec_path}: no encoder saved at {path!r}")
    with open(spec_path, encoding="utf-8") as f:
        spec = json.load(f)
    if spec["module"] not in MODULES:
        raise ValueError(f"{spec_path}: module {spec['module']!r} is not one of {tuple(MODULES)}")
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in spec["fields"].items()}
    module = MODULES[spec["module"]](**fields)
    return module, _restore_tree(os.path.join(path, "params.msgpack"))


def save_encoders(directory: str, network, params: Any, config=None) -> None:
    """F_theta, F_phi and the heads of an :class:`~ecl_jax.pretrain.network.E2CLNetwork`'s
    ``params`` (the trainer's variables dict) under ``directory``."""
    p = params["params"]
    save_encoder(os.path.join(directory, "f_theta"), network.f_theta, {"params": p["f_theta"]})
    save_encoder(os.path.join(directory, "f_phi"), network.f_phi, {"params": p["f_phi"]})
    _save_tree(os.path.join(directory, "heads.msgpack"), {k: p[k] for k in HEADS if k in p})
    if config is not None:
        with open(os.path.join(directory, "config.json"), "w", encoding="utf-8") as f:
            json.dump(config.to_dict(), f, indent=1, default=list)


def load_encoders(directory: str) -> dict:
    """``{"f_theta": (module, variables), "f_phi": (module, variables)}`` of a run."""
    return {name: load_encoder(os.path.join(directory, name)) for name in ("f_theta", "f_phi")}
