"""A learned instance segmenter: CenterNet boxes, CondInst masks and a semantic head on F_theta.

The model (:class:`Detector`) is a GroupNorm ResNet trunk (the same modules and parameter tree
as the pretraining's F_theta, :class:`~ecl_jax.pretrain.network.VisualEncoder`, so an F_theta
export loads into it), a small top-down feature pyramid to one map at ``out_stride`` (4 by
default: 32 x 32 cells for a 128 x 128 frame), and four heads on that map:

* **Boxes** (CenterNet, Zhou et al. 2019, "Objects as Points"): a per-class centre heatmap
  (logits ``[B, h, w, K]``, ``K`` = the six goal categories of the paper's Table I), the box
  size ``(w, h)`` and the sub-cell offset of the centre, both in grid cells. A detection is a
  peak of the heatmap (a 3 x 3 max-pool stands in for NMS); the top ``top_k`` peaks of a
  frame are its detections, so every shape is static.
* **Masks** (CondInst, Tian et al. 2020, "Conditional Convolutions for Instance
  Segmentation"): the *controller* head predicts, at every cell, the weights of a tiny
  three-layer 1x1-convolution network; an instance's mask is that network, with the weights
  read at the instance's centre cell, applied to shared ``mask_features`` concatenated with the
  cells' coordinates relative to that centre (:func:`dynamic_masks`).
* **Semantics**: per-pixel logits over the segmenter's C + 1 labels
  (:data:`~ecl_jax.perception.segmenter.NUM_LABELS`: the 13 object classes, then background),
  bilinearly upsampled to the frame: the learned segmenter of :mod:`ecl_jax.perception.learned`.

Input: ``[B, H, W, C]`` float in ``[0, 1]`` (RGB, or RGB-D with the depth channel as the
pretraining env stores it: z-depth over ``[0, depth_max]``), normalised as F_theta normalises
its input; ``H`` and ``W`` multiples of ``out_stride``. :func:`decode` turns the raw outputs
into boxes ``(x0, y0, x1, y1)`` in pixels (edges: a box over the whole frame is ``(0, 0, W,
H)``), scores, classes and binary masks ``[B, top_k, H, W]``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from ecl_jax.files import stored_floats, widened_floats
from ecl_jax.models.conv import CONV_IMPLS, conv_function
from ecl_jax.models.resnet import DTYPES, RESNETS, _group_norm, compute_dtype, make_resnet
from ecl_jax.perception.segmenter import NUM_LABELS
from ecl_jax.scenes.classes import GOAL_CATEGORIES

DETECTION_CLASSES: tuple[str, ...] = GOAL_CATEGORIES   # the paper's six (Table I)
NUM_DETECTION_CLASSES: int = len(DETECTION_CLASSES)
HEATMAP_PRIOR = 0.1         # initial centre probability (CenterNet's -2.19 logit bias)
REL_COORD_SCALE = 4.0       # relative coordinates span [-4, 4] over the map (CondInst's are O(1))


@dataclasses.dataclass(frozen=True)
class DetectorConfig:
    """Architecture of :class:`Detector`.

    The backbone fields are :class:`~ecl_jax.pretrain.network.VisualEncoder`'s (``resnet``,
    ``width``, ``num_groups``, ``small_stem``, ``stage_sizes``, ``dtype``, ``conv``) and must
    equal an F_theta export's to load it; ``in_channels`` is 3 (RGB) or 4 (RGB-D).
    ``depth_max``: metres of depth 1.0 (the camera's far clip; the pretraining env's uint8
    depth scale). ``top_k``: detections per frame.
    """

    resnet: str = "resnet18"
    width: int = 32
    num_groups: int = 32
    small_stem: bool = False
    stage_sizes: tuple[int, ...] = ()
    dtype: str = "float32"
    conv: str = "auto"
    in_channels: int = 3
    neck_width: int = 64
    head_width: int = 64
    out_stride: int = 4
    mask_channels: int = 8
    mask_hidden: int = 8
    top_k: int = 32
    depth_max: float = 5.0

    def __post_init__(self) -> None:
        def fail(field, allowed):
            raise ValueError(f"DetectorConfig.{field}={getattr(self, field)!r}: {allowed}")

        if self.resnet not in RESNETS:
            fail("resnet", f"must be one of {tuple(RESNETS)}")
        if self.dtype not in DTYPES:
            fail("dtype", f"must be one of {tuple(DTYPES)}")
        if self.conv not in CONV_IMPLS:
            fail("conv", f"must be one of {CONV_IMPLS}")
        for field in ("width", "num_groups", "neck_width", "head_width", "mask_channels", "mask_hidden", "top_k"):
            v = getattr(self, field)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                fail(field, "must be an int >= 1")
        if not isinstance(self.small_stem, bool):
            fail("small_stem", "must be True or False")
        if not all(isinstance(s, int) and s > 0 for s in self.stage_sizes):
            fail("stage_sizes", "must be a tuple of ints > 0 (empty: the named ResNet's)")
        if self.in_channels not in (3, 4):
            fail("in_channels", "must be 3 (RGB) or 4 (RGB-D)")
        if self.out_stride not in (1, 2, 4, 8, 16):
            fail("out_stride", "must be one of 1, 2, 4, 8, 16 (pixels per output cell)")
        if not 0.0 < self.depth_max <= 100.0:
            fail("depth_max", "must be in (0, 100] m")

    @property
    def rgbd(self) -> bool:
        return self.in_channels == 4

    @property
    def num_controller_params(self) -> int:
        """Weights and biases of the dynamic mask network (:func:`dynamic_masks`)."""
        c, k = self.mask_channels + 2, self.mask_hidden
        return c * k + k + k * k + k + k + 1

    def to_dict(self) -> dict:
        return {f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v
                for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, values: dict) -> "DetectorConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"DetectorConfig has no field(s) {unknown}; valid fields are {sorted(names)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


BACKBONE_FIELDS = ("resnet", "width", "num_groups", "small_stem", "stage_sizes", "dtype")


def _conv(dtype: Any, impl: str, **kwargs):
    return functools.partial(nn.Conv, dtype=dtype, conv_general_dilated=conv_function(impl), **kwargs)


class Backbone(nn.Module):
    """F_theta's trunk: the ResNet of :class:`~ecl_jax.pretrain.network.VisualEncoder` under the
    same name (``trunk``), so its parameters are an F_theta export's. ``[B, H, W, C]`` in
    ``[0, 1]`` -> every stage's last map (shallow to deep)."""

    resnet: str = "resnet18"
    width: int = 32
    num_groups: int = 32
    small_stem: bool = False
    stage_sizes: Sequence[int] = ()
    dtype: str = "float32"
    conv: str = "auto"

    def setup(self):
        extra = {"stage_sizes": tuple(self.stage_sizes)} if self.stage_sizes else {}
        self.trunk = make_resnet(self.resnet, width=self.width, num_groups=self.num_groups,
                                 small_stem=self.small_stem, pool=False, dtype=self.dtype, conv=self.conv,
                                 **extra)

    def __call__(self, image: jnp.ndarray) -> list:
        return self.trunk((image.astype(jnp.float32) - 0.5) / 0.25, return_stages=True)   # F_theta's normalisation


def _resize(x: jnp.ndarray, hw: tuple[int, int]) -> jnp.ndarray:
    if tuple(x.shape[1:3]) == tuple(hw):
        return x
    return jax.image.resize(x, (x.shape[0], *hw, x.shape[3]), "bilinear")


class Detector(nn.Module):
    """See the module docstring. ``__call__(image [B, H, W, C]) -> outputs`` (float32):
    ``heatmap [B, h, w, K]`` logits, ``size [B, h, w, 2]`` and ``offset [B, h, w, 2]`` (x then
    y, grid cells), ``controller [B, h, w, P]``, ``mask_features [B, h, w, C_m]`` and
    ``semantic [B, h, w, C + 1]`` logits, with ``h = H / out_stride``."""

    config: DetectorConfig

    @nn.compact
    def __call__(self, image: jnp.ndarray) -> dict:
        c = self.config
        dtype = compute_dtype(c.dtype)
        Conv = _conv(dtype, c.conv)
        b, height, width = image.shape[:3]
        if height % c.out_stride or width % c.out_stride:
            raise ValueError(f"image {height}x{width}: both sides must be multiples of out_stride={c.out_stride}")
        grid = (height // c.out_stride, width // c.out_stride)
        stages = Backbone(c.resnet, c.width, c.num_groups, c.small_stem, tuple(c.stage_sizes), c.dtype, c.conv,
                          name="backbone")(image)
        # Top-down pyramid over the stages no finer than the output grid (at least the deepest).
        used = [s for s in stages if s.shape[1] <= grid[0]] or stages[-1:]
        p = None
        for i, stage in enumerate(reversed(used)):
            lateral = Conv(c.neck_width, (1, 1), name=f"lateral_{i}")(stage.astype(dtype))
            p = lateral if p is None else lateral + _resize(p, lateral.shape[1:3]).astype(dtype)
        p = _resize(p, grid).astype(dtype)
        p = nn.relu(_group_norm(c.neck_width, c.num_groups, dtype=dtype)(Conv(c.neck_width, (3, 3), name="smooth")(p)))

        def head(name: str, out: int, bias_init=nn.initializers.zeros, kernel_init=nn.linear.default_kernel_init):
            y = nn.relu(Conv(c.head_width, (3, 3), name=f"{name}_conv")(p))
            return Conv(out, (1, 1), name=f"{name}_out", bias_init=bias_init,
                        kernel_init=kernel_init)(y).astype(jnp.float32)

        prior = float(np.log(HEATMAP_PRIOR / (1.0 - HEATMAP_PRIOR)))
        m = p
        for i in range(2):
            m = nn.relu(_group_norm(c.neck_width, c.num_groups, dtype=dtype)(
                Conv(c.neck_width, (3, 3), name=f"mask_branch_{i}")(m)))
        return {
            "heatmap": head("heatmap", NUM_DETECTION_CLASSES, nn.initializers.constant(prior)),
            "size": head("size", 2),
            "offset": head("offset", 2),
            "controller": head("controller", c.num_controller_params, kernel_init=nn.initializers.normal(0.01)),
            "mask_features": Conv(c.mask_channels, (1, 1), name="mask_features")(m).astype(jnp.float32),
            "semantic": head("semantic", NUM_LABELS),
        }


def dynamic_masks(params: jnp.ndarray, mask_features: jnp.ndarray, cells: jnp.ndarray,
                  config: DetectorConfig) -> jnp.ndarray:
    """CondInst's dynamic mask head for one frame: ``params [M, P]`` (the controller's output
    at each instance's centre cell), ``mask_features [h, w, C_m]``, ``cells [M, 2]`` int (row,
    column of each centre) -> mask logits ``[M, h, w]``.

    Each instance's network is three 1x1 convolutions ``C_m + 2 -> k -> k -> 1`` (ReLU between)
    over the features and the cells' coordinates relative to its centre, times
    ``REL_COORD_SCALE / max(h, w)``; ``params`` holds each layer's weights then bias, in order.
    """
    h, w, cm = mask_features.shape
    k = config.mask_hidden
    m = params.shape[0]
    ys = jnp.arange(h, dtype=jnp.float32)[None, :, None]
    xs = jnp.arange(w, dtype=jnp.float32)[None, None, :]
    scale = REL_COORD_SCALE / max(h, w)
    rel_y = (ys - cells[:, 0, None, None].astype(jnp.float32)) * scale
    rel_x = (xs - cells[:, 1, None, None].astype(jnp.float32)) * scale
    x = jnp.concatenate([jnp.broadcast_to(mask_features[None], (m, h, w, cm)),
                         jnp.broadcast_to(rel_y, (m, h, w))[..., None],
                         jnp.broadcast_to(rel_x, (m, h, w))[..., None]], axis=-1)
    shapes = [(cm + 2, k), (k,), (k, k), (k,), (k, 1), (1,)]
    pieces, start = [], 0
    for shape in shapes:
        size = int(np.prod(shape))
        pieces.append(params[:, start:start + size].reshape((m,) + shape))
        start += size
    w1, b1, w2, b2, w3, b3 = pieces
    x = nn.relu(jnp.einsum("mhwc,mcd->mhwd", x, w1) + b1[:, None, None])
    x = nn.relu(jnp.einsum("mhwc,mcd->mhwd", x, w2) + b2[:, None, None])
    return (jnp.einsum("mhwc,mcd->mhwd", x, w3) + b3[:, None, None])[..., 0]


def gather_cells(x: jnp.ndarray, cells: jnp.ndarray) -> jnp.ndarray:
    """``x [h, w, F]`` at ``cells [M, 2]`` (row, column) -> ``[M, F]``."""
    return x[cells[:, 0], cells[:, 1]]


def upsample(x: jnp.ndarray, hw: tuple[int, int]) -> jnp.ndarray:
    """Bilinear resize of the two axes before the last of ``x [..., h, w, F]`` to ``hw``."""
    return jax.image.resize(x, x.shape[:-3] + tuple(hw) + x.shape[-1:], "bilinear")


def semantic_probs(semantic_logits: jnp.ndarray, hw: tuple[int, int]) -> jnp.ndarray:
    """``[..., h, w, C + 1]`` logits -> ``[..., H, W, C + 1]`` probabilities (rows sum to 1)."""
    return jax.nn.softmax(upsample(semantic_logits, hw), axis=-1)


def decode(outputs: dict, image_hw: tuple[int, int], config: DetectorConfig) -> dict:
    """Top-``top_k`` detections of a batch: ``boxes [B, k, 4]`` (x0, y0, x1, y1 pixels, clipped
    to the frame), ``scores [B, k]`` (centre probabilities, descending), ``classes [B, k]`` int32
    (index into :data:`DETECTION_CLASSES`), ``masks [B, k, H, W]`` bool and ``cells [B, k, 2]``."""
    heat = jax.nn.sigmoid(outputs["heatmap"])
    b, h, w, k_cls = heat.shape
    peaks = nn.max_pool(heat, (3, 3), strides=(1, 1), padding="SAME")
    heat = jnp.where(heat >= peaks, heat, 0.0)
    scores, index = jax.lax.top_k(heat.reshape(b, -1), config.top_k)
    classes = (index % k_cls).astype(jnp.int32)
    cell = index // k_cls
    cells = jnp.stack([cell // w, cell % w], axis=-1).astype(jnp.int32)       # [B, k, 2]
    at = jax.vmap(gather_cells)
    size = jnp.maximum(at(outputs["size"], cells), 0.0)
    offset = at(outputs["offset"], cells)
    stride_y, stride_x = image_hw[0] / h, image_hw[1] / w
    cx = (cells[..., 1] + offset[..., 0]) * stride_x
    cy = (cells[..., 0] + offset[..., 1]) * stride_y
    bw, bh = size[..., 0] * stride_x, size[..., 1] * stride_y
    boxes = jnp.stack([jnp.clip(cx - bw / 2, 0, image_hw[1]), jnp.clip(cy - bh / 2, 0, image_hw[0]),
                       jnp.clip(cx + bw / 2, 0, image_hw[1]), jnp.clip(cy + bh / 2, 0, image_hw[0])], axis=-1)
    logits = jax.vmap(lambda p, f, c: dynamic_masks(p, f, c, config))(
        at(outputs["controller"], cells), outputs["mask_features"], cells)        # [B, k, h, w]
    masks = upsample(logits[..., None], image_hw)[..., 0] > 0.0
    return {"boxes": boxes, "scores": scores, "classes": classes, "masks": masks, "cells": cells}


def image_input(frame: dict, config: DetectorConfig) -> jnp.ndarray:
    """The detector's input ``[..., H, W, C]`` float in [0, 1] of a frame mapping: ``rgb``
    ``[..., H, W, 3]`` uint8, and with ``in_channels = 4`` its ``depth`` ``[..., H, W, 1]``:
    uint8 (the pretraining env's and the frame files' scale) or float metres (the ObjectNav
    observation), quantised to the same 0-255 steps over ``[0, depth_max]``."""
    rgb = jnp.asarray(frame["rgb"])
    x = rgb.astype(jnp.float32) / 255.0 if rgb.dtype == jnp.uint8 else rgb.astype(jnp.float32)
    if not config.rgbd:
        return x
    if "depth" not in frame:
        raise ValueError(f"the detector takes RGB-D (in_channels=4) but the frame has no depth (it has {sorted(frame)})")
    depth = jnp.asarray(frame["depth"])
    if depth.ndim == x.ndim - 1:
        depth = depth[..., None]
    if depth.dtype == jnp.uint8:
        d = depth.astype(jnp.float32) / 255.0
    else:
        d = jnp.round(jnp.clip(depth.astype(jnp.float32) / config.depth_max, 0.0, 1.0) * 255.0) / 255.0
    return jnp.concatenate([x, d], axis=-1)


# --------------------------------------------------------------------------------------------
# On disk: <dir>/detector.json (DetectorConfig) and <dir>/params.msgpack ({"params": ...}).


def save_detector(directory: str, config: DetectorConfig, variables: Any, extra: "dict | None" = None,
                  dtype: str = "float32") -> None:
    """Writes a trained detector (``extra``: more JSON, e.g. the training config).
    ``dtype="float16"`` stores its float32 weights rounded to half precision (half the bytes,
    for a detector that must travel); :func:`load_detector` widens them again."""
    stored = stored_floats(jax.tree.map(np.asarray, variables), dtype)
    os.makedirs(directory, exist_ok=True)
    with open(os.path.join(directory, "detector.json"), "w", encoding="utf-8") as f:
        json.dump({"config": config.to_dict(), **(extra or {}), "stored_dtype": dtype}, f, indent=1)
    data = serialization.msgpack_serialize(serialization.to_state_dict(stored))
    tmp = os.path.join(directory, "params.msgpack.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, os.path.join(directory, "params.msgpack"))


def load_detector(directory: str) -> tuple[DetectorConfig, Any]:
    """``(config, variables)`` written by :func:`save_detector`, half-precision weights widened
    to float32 (the model computes in its config's dtype); ``ValueError`` names a directory that
    holds none."""
    spec = os.path.join(os.fspath(directory), "detector.json")
    if not os.path.exists(spec):
        raise ValueError(f"{spec}: no detector saved in {directory!r} (finetune_recognition.py writes "
                         "<out>/detector/)")
    with open(spec, encoding="utf-8") as f:
        config = DetectorConfig.from_dict(json.load(f)["config"])
    with open(os.path.join(directory, "params.msgpack"), "rb") as f:
        variables = serialization.msgpack_restore(f.read())
    return config, jax.tree.map(jnp.asarray, widened_floats(variables))
