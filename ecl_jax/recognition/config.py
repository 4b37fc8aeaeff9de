"""Config of the recognition fine-tuning (the paper's Tables I and V), presets and validation.

``default_config()`` (preset ``paper``) fine-tunes the detector of
:mod:`ecl_jax.perception.detector` at the pretraining's frame size (128 x 128) on the F_theta
architecture of the pretraining's paper preset (ResNet-18, width 32, GroupNorm 32, RGB), so
an ECL or SimCLR export of that preset loads into it; a checkpoint of another architecture
is refused, naming the fields that differ (set ``backbone.*`` to the checkpoint's). Sections:

* ``backbone``: F_theta's architecture (:class:`~ecl_jax.pretrain.network.VisualEncoder`'s
  fields; ``small_stem = -1``: a 3x3 stem below 64 pixels, the pretraining's rule; ``rgbd``:
  depth as a fourth input channel);
* ``model``: the pyramid and heads (:class:`~ecl_jax.perception.detector.DetectorConfig`);
* ``train``: AdamW with a linear warm-up and cosine decay, ``steps`` minibatches of
  ``batch_size`` frames drawn uniformly from the training frames (with replacement), a random
  horizontal flip (``flip``), ``chunk`` steps per compiled call (one ``lax.scan``);
* ``loss``: :class:`~ecl_jax.perception.losses.LossWeights` (with ``semantic_balance``, the power of
  the inverse label frequencies that weight the semantic term's pixels; 0: every pixel alike);
* ``eval``: every ``every`` steps the AP curve on the first ``curve_frames`` frames of each
  evaluation set; at the end all of them, detections scored at least ``min_score``.

Numbers the paper does not give (it fine-tunes Mask R-CNN with a ResNet-50 on 250k frames)
are our choices. ``get_preset("tiny")`` is a CPU smoke size (width-8 two-stage ResNet, 64
steps).
"""

from __future__ import annotations

import ml_collections

from ecl_jax.models import conv as conv_impls, resnet
from ecl_jax.rl import configs as rl_configs
from ecl_jax.rl.configs import _check, _is_int as _int, _is_number as _num

PRESETS = ("paper", "tiny")
SCHEDULES = ("cosine", "constant")


def default_config() -> ml_collections.ConfigDict:
    cfg = ml_collections.ConfigDict()
    cfg.seed = 0

    cfg.backbone = ml_collections.ConfigDict()
    b = cfg.backbone
    b.resnet = "resnet18"              # as the pretraining's paper preset (model.*)
    b.width = 32
    b.num_groups = 32
    b.stage_sizes = ()
    b.small_stem = -1                  # 1, 0, or -1: a 3x3 stride-1 stem below 64 px (the pretraining's rule)
    b.dtype = "float32"
    b.conv = "auto"
    b.rgbd = False                     # F_theta sees RGB-D (the pretraining's env.rgbd)

    cfg.model = ml_collections.ConfigDict()
    m = cfg.model
    m.neck_width = 64
    m.head_width = 64
    m.out_stride = 4                   # 32 x 32 cells at 128 x 128 (CenterNet's stride)
    m.mask_channels = 8                # CondInst's
    m.mask_hidden = 8
    m.top_k = 32                       # detections per frame

    cfg.train = ml_collections.ConfigDict()
    t = cfg.train
    t.steps = 4000
    t.batch_size = 64
    t.lr = 1e-3
    t.schedule = "cosine"
    t.warmup_steps = 200
    t.weight_decay = 1e-4
    t.max_grad_norm = 5.0
    t.flip = True                      # random horizontal flip of frame and instances
    t.goal_fraction = 0.0              # share of each batch drawn from the frames holding a goal-category
                                       # instance (0: every frame alike)
    t.chunk = 50                       # steps per compiled call

    cfg.loss = ml_collections.ConfigDict()
    w = cfg.loss
    w.heatmap = 1.0
    w.size = 0.1
    w.offset = 1.0
    w.mask = 1.0
    w.semantic = 1.0
    w.semantic_balance = 0.0           # semantic pixels weighted by label frequency^-this (0: unweighted)

    cfg.eval = ml_collections.ConfigDict()
    e = cfg.eval
    e.every = 500                      # steps between AP-curve points
    e.curve_frames = 256               # frames of each evaluation set scored for the curve
    e.batch_size = 128
    e.min_score = 0.01                 # detections below this score are not scored
    e.overlays = 6                     # frames of the first evaluation set drawn with their masks

    cfg.run = ml_collections.ConfigDict()
    cfg.run.progress_bar = True
    cfg.lock()
    return cfg


def tiny_config() -> ml_collections.ConfigDict:
    """CPU smoke size: the pretraining's tiny F_theta (width 8, two stages, 4 groups), narrow
    heads, 64 steps of 8 frames."""
    return rl_configs.override_config(default_config(), {
        "backbone.width": 8, "backbone.num_groups": 4, "backbone.stage_sizes": (1, 1),
        "model.neck_width": 16, "model.head_width": 16, "model.top_k": 16,
        "train.steps": 64, "train.batch_size": 8, "train.warmup_steps": 8, "train.chunk": 16, "train.lr": 3e-3,
        "eval.every": 32, "eval.curve_frames": 16, "eval.batch_size": 16, "eval.overlays": 4,
        "run.progress_bar": False,
    })


def get_preset(name: str) -> ml_collections.ConfigDict:
    if name == "paper":
        return default_config()
    if name == "tiny":
        return tiny_config()
    raise ValueError(f"unknown preset {name!r}; valid presets are {PRESETS}")


def validate(cfg: ml_collections.ConfigDict) -> None:
    """Raise ``ValueError`` naming the first invalid field."""
    _check(_int(cfg.seed) and cfg.seed >= 0, "seed", cfg.seed, "an int >= 0")
    b, m, t, w, e = cfg.backbone, cfg.model, cfg.train, cfg.loss, cfg.eval
    _check(b.resnet in resnet.RESNETS, "backbone.resnet", b.resnet, f"one of {tuple(resnet.RESNETS)}")
    for name in ("width", "num_groups"):
        _check(_int(b[name]) and b[name] > 0, f"backbone.{name}", b[name], "an int > 0")
    _check(isinstance(b.stage_sizes, (tuple, list)) and all(_int(s) and s > 0 for s in b.stage_sizes),
           "backbone.stage_sizes", b.stage_sizes, "a tuple of ints > 0 (empty: the named ResNet's)")
    _check(b.small_stem in (-1, 0, 1), "backbone.small_stem", b.small_stem, "-1 (auto), 0 or 1")
    _check(b.dtype in resnet.DTYPES, "backbone.dtype", b.dtype, f"one of {tuple(resnet.DTYPES)}")
    _check(b.conv in conv_impls.CONV_IMPLS, "backbone.conv", b.conv, f"one of {conv_impls.CONV_IMPLS}")
    _check(isinstance(b.rgbd, bool), "backbone.rgbd", b.rgbd, "True or False")
    for name in ("neck_width", "head_width", "mask_channels", "mask_hidden", "top_k"):
        _check(_int(m[name]) and m[name] > 0, f"model.{name}", m[name], "an int > 0")
    _check(m.out_stride in (1, 2, 4, 8, 16), "model.out_stride", m.out_stride, "one of 1, 2, 4, 8, 16")
    for name in ("steps", "batch_size", "chunk"):
        _check(_int(t[name]) and t[name] > 0, f"train.{name}", t[name], "an int > 0")
    _check(t.steps % t.chunk == 0, "train.steps", t.steps, f"a multiple of train.chunk={t.chunk}")
    _check(_int(t.warmup_steps) and 0 <= t.warmup_steps < t.steps, "train.warmup_steps", t.warmup_steps,
           f"an int in [0, train.steps={t.steps})")
    for name in ("lr", "max_grad_norm"):
        _check(_num(t[name]) and t[name] > 0, f"train.{name}", t[name], "a number > 0")
    _check(_num(t.weight_decay) and t.weight_decay >= 0, "train.weight_decay", t.weight_decay, "a number >= 0")
    _check(t.schedule in SCHEDULES, "train.schedule", t.schedule, f"one of {SCHEDULES}")
    _check(isinstance(t.flip, bool), "train.flip", t.flip, "True or False")
    _check(_num(t.goal_fraction) and 0 <= t.goal_fraction <= 1, "train.goal_fraction", t.goal_fraction,
           "a number in [0, 1]")
    for name in ("heatmap", "size", "offset", "mask", "semantic"):
        _check(_num(w[name]) and w[name] >= 0, f"loss.{name}", w[name], "a number >= 0")
    _check(_num(w.semantic_balance) and 0 <= w.semantic_balance <= 1, "loss.semantic_balance", w.semantic_balance,
           "a number in [0, 1]")
    for name in ("every", "curve_frames", "batch_size"):
        _check(_int(e[name]) and e[name] > 0, f"eval.{name}", e[name], "an int > 0")
    _check(_int(e.overlays) and e.overlays >= 0, "eval.overlays", e.overlays, "an int >= 0")
    _check(_num(e.min_score) and 0 <= e.min_score < 1, "eval.min_score", e.min_score, "in [0, 1)")
    _check(isinstance(cfg.run.progress_bar, bool), "run.progress_bar", cfg.run.progress_bar, "True or False")


def detector_config(cfg: ml_collections.ConfigDict, image_hw: tuple[int, int]):
    """The :class:`~ecl_jax.perception.detector.DetectorConfig` of a validated config for
    frames of ``image_hw``."""
    from ecl_jax.perception.detector import DetectorConfig

    b, m = cfg.backbone, cfg.model
    small = bool(b.small_stem) if b.small_stem >= 0 else min(image_hw) < 64
    return DetectorConfig(resnet=b.resnet, width=b.width, num_groups=b.num_groups, small_stem=small,
                          stage_sizes=tuple(b.stage_sizes), dtype=b.dtype, conv=b.conv,
                          in_channels=4 if b.rgbd else 3, neck_width=m.neck_width, head_width=m.head_width,
                          out_stride=m.out_stride, mask_channels=m.mask_channels, mask_hidden=m.mask_hidden,
                          top_k=m.top_k)
