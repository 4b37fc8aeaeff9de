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
``<workdir>/checkpoints``) stay the way to resume. The encoders of any checkpoint (a run cut
short, an earlier update, or the params-only copy of :func:`ecl_jax.rl.checkpoint.export_params`)
are read with :func:`checkpoint_encoders` and written in this layout with :func:`export_encoders`.

    module, variables = load_encoder("<workdir>/encoders/f_theta")
    features = module.apply(variables, rgb_float)          # [B, H, W, 3] in [0, 1] -> [B, D]
    update, cfg, encoders = checkpoint_encoders("<workdir>/e2cl")   # its latest checkpoint
    update, cfg, encoders = read_encoders(path)     # either kind of directory

An F_theta trained with ``env.rgbd`` (see the run's ``config.json``) takes RGB-D
``[B, H, W, 4]``, :func:`~ecl_jax.pretrain.network.encoder_input` of an observation.
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any

import jax
import numpy as np
from flax import serialization

from ecl_jax.files import atomic_path, write_json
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
    with atomic_path(path) as tmp, open(tmp, "wb") as f:      # whole or absent
        f.write(data)


def _restore_tree(path: str) -> Any:
    with open(path, "rb") as f:
        return serialization.msgpack_restore(f.read())



def save_encoder(path: str, module, variables: Any) -> None:
    """Writes one module (``VisualEncoder`` or ``PointEncoder``) and its variables."""
    name = type(module).__name__
    if name not in MODULES:
        raise ValueError(f"module {name!r}: must be one of {tuple(MODULES)}")
    os.makedirs(path, exist_ok=True)
    write_json(os.path.join(path, "module.json"), {"module": name, "fields": _fields(module)})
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


def _split_encoders(network, params: Any) -> dict:
    """``{"f_theta": (module, variables), "f_phi": (module, variables)}`` of an
    :class:`~ecl_jax.pretrain.network.E2CLNetwork` and its variables dict."""
    p = params["params"]
    return {"f_theta": (network.f_theta, {"params": p["f_theta"]}),
            "f_phi": (network.f_phi, {"params": p["f_phi"]})}


def save_encoders(directory: str, network, params: Any, config=None) -> None:
    """F_theta, F_phi and the heads of an :class:`~ecl_jax.pretrain.network.E2CLNetwork`'s
    ``params`` (the trainer's variables dict) under ``directory``."""
    p = params["params"]
    for name, (module, variables) in _split_encoders(network, params).items():
        save_encoder(os.path.join(directory, name), module, variables)
    _save_tree(os.path.join(directory, "heads.msgpack"), {k: p[k] for k in HEADS if k in p})
    if config is not None:
        write_json(os.path.join(directory, "config.json"), config.to_dict(), default=list)


def load_encoders(directory: str) -> dict:
    """``{"f_theta": (module, variables), "f_phi": (module, variables)}`` of a run."""
    return {name: load_encoder(os.path.join(directory, name)) for name in ("f_theta", "f_phi")}


def config_from_saved(saved_trainer: dict, base=None):
    """The experiment config a checkpoint was trained with: ``base`` (default: the paper
    preset) with every field of the checkpoint's saved trainer config
    (``read_latest(...)[1]["trainer"]``); fields the checkpoint predates keep ``base``'s."""
    from ecl_jax.pretrain.config import default_config
    from ecl_jax.rl.configs import flatten, override_config

    base = default_config() if base is None else base
    fields = flatten(base.to_dict())
    return override_config(base, {k: tuple(v) if isinstance(fields[k], tuple) else v
                                  for k, v in flatten(saved_trainer).items() if k in fields})


def read_run(run_dir: str):
    """``(update, config, network, params)`` of the latest checkpoint of a run directory
    (``<workdir>/<run>``): the whole E2-CL network (pi_theta included) and its variables, in
    float32 (a half-precision export widened)."""
    from ecl_jax.pretrain.network import make_network
    from ecl_jax.rl.checkpoint import params_in_float32, read_latest

    update, saved, state = read_latest(os.path.join(os.fspath(run_dir), "checkpoints"))
    cfg = config_from_saved(saved["trainer"])
    network = make_network(cfg, (cfg.env.height, cfg.env.width))
    return update, cfg, network, params_in_float32(state["params"])


def checkpoint_encoders(run_dir: str):
    """``(update, config, {"f_theta": (module, variables), "f_phi": (module, variables)})`` of
    the latest checkpoint under ``<run_dir>/checkpoints`` (``run_dir`` is ``<workdir>/<run>``,
    e.g. ``runs/ecl/e2cl``): the encoders as :func:`load_encoders` gives them, for a run that
    did not finish or whose ``encoders`` directory did not travel.

    Raises ``ValueError`` if ``run_dir`` holds no checkpoint.
    """
    update, cfg, network, params = read_run(run_dir)
    return update, cfg, _split_encoders(network, params)


def export_encoders(run_dir: str, directory: str) -> int:
    """Writes the encoders, heads and config of ``run_dir``'s latest checkpoint under
    ``directory`` in the layout above (what :func:`save_encoders` writes at the end of a run).
    Returns the checkpoint's update."""
    update, cfg, network, params = read_run(run_dir)
    save_encoders(directory, network, params, cfg)
    return update


def read_encoders(path: str):
    """``(update, config, encoders)``, as :func:`checkpoint_encoders` gives them, of either kind
    of directory: an encoders directory in the layout above (``update`` is None) or a run
    directory with checkpoints (its latest one). ``encoders`` is ``{"f_theta": (module,
    variables), "f_phi": ...}``; ``config`` is the run's experiment config.

    Raises ``ValueError`` naming ``path`` if it is neither, or if an encoders directory has no
    ``config.json``.
    """
    path = os.fspath(path)
    if os.path.exists(os.path.join(path, "f_theta", "module.json")):
        config_path = os.path.join(path, "config.json")
        if not os.path.exists(config_path):
            raise ValueError(f"{config_path}: no config saved beside the encoders in {path!r}")
        with open(config_path, encoding="utf-8") as f:
            cfg = config_from_saved(json.load(f))
        return None, cfg, load_encoders(path)
    if os.path.isdir(os.path.join(path, "checkpoints")):
        return checkpoint_encoders(path)
    raise ValueError(f"{path!r}: neither an encoders directory (f_theta/module.json) nor a run "
                     "directory (checkpoints/)")
