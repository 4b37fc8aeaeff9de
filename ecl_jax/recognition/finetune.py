"""Fine-tuning the detector on recognition frames, scoring it by COCO AP, and its figures.

    metrics = train_and_evaluate(cfg, train_frames, {"val": val_frames, "ood": ood_frames},
                                 "ecl:runs/ecl/e2cl", "runs/recog/ecl")

One compiled call runs ``train.chunk`` steps (a ``lax.scan``): each step draws
``train.batch_size`` frames of the training set (uniformly, with replacement; the frames live
on the device), flips each horizontally with probability 1/2 (``train.flip``), builds the
targets (:func:`~ecl_jax.perception.targets.frame_targets`), and takes one AdamW step on
:func:`~ecl_jax.perception.losses.detector_loss`. Every ``eval.every`` steps the first
``eval.curve_frames`` frames of each evaluation set are scored (the AP curves); at the end all
of them (:func:`score_frames`: COCO box and mask AP, per class too, and the semantic head's
pixel accuracy and mean IoU).

Written to ``out``: ``metrics.json`` (config, frame counts, final scores, curves, training
images/s), ``curves.png`` (losses and AP), ``overlays.png`` (frames of the first evaluation
set: ground truth, predictions, semantics) and ``detector/`` (the learned segmenter's
checkpoint, :func:`~ecl_jax.perception.detector.save_detector`).
"""

from __future__ import annotations

import functools
import json
import os
import time
from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
from flax import struct

from ecl_jax.perception import coco
from ecl_jax.perception.detector import (DETECTION_CLASSES, Detector, DetectorConfig, decode, image_input,
                                         save_detector, upsample)
from ecl_jax.perception.losses import LossWeights, detector_loss, label_weights
from ecl_jax.perception.segmenter import NUM_LABELS, label_names
from ecl_jax.perception.targets import coco_ground_truth, frame_targets
from ecl_jax.recognition.backbones import init_detector, load_backbone
from ecl_jax.recognition.config import detector_config, validate
from ecl_jax.recognition.frames import frame_stats


@struct.dataclass
class TrainState:
    step: jax.Array
    params: Any
    opt_state: Any
    key: jax.Array


def make_optimizer(cfg: ml_collections.ConfigDict) -> optax.GradientTransformation:
    """AdamW, global-norm clipped, with ``train.schedule`` (linear warm-up, then cosine decay to
    zero or constant)."""
    t = cfg.train
    if t.schedule == "cosine":
        lr = optax.warmup_cosine_decay_schedule(0.0, t.lr, max(t.warmup_steps, 1), t.steps)
    else:
        lr = optax.join_schedules([optax.linear_schedule(0.0, t.lr, max(t.warmup_steps, 1)),
                                   optax.constant_schedule(t.lr)], [max(t.warmup_steps, 1)])
    return optax.chain(optax.clip_by_global_norm(t.max_grad_norm), optax.adamw(lr, weight_decay=t.weight_decay))


def device_frames(frames: dict, rgbd: bool, goal_frames: bool = False, label_power: float = 0.0) -> dict:
    """The arrays a training step reads, on the device (``depth`` only for an RGB-D model;
    ``goal_frames`` [G] int32, the indices of the frames holding a goal-category instance,
    when ``goal_frames``; ``label_weights`` [L] float32, the semantic term's
    :func:`~ecl_jax.perception.losses.label_weights` of the frames' labels, when ``label_power > 0``)."""
    keys = ("rgb", "labels", "slots", "slot_class") + (("depth",) if rgbd else ())
    data = {k: jnp.asarray(frames[k]) for k in keys}
    if goal_frames:
        data["goal_frames"] = jnp.asarray(np.flatnonzero(np.any(np.asarray(frames["slot_class"]) >= 0, axis=1)),
                                          jnp.int32)
    if label_power > 0:
        data["label_weights"] = jnp.asarray(label_weights(frames["labels"], NUM_LABELS, label_power))
    return data


def goal_batch_size(cfg: ml_collections.ConfigDict) -> int:
    """Frames of each training batch drawn from the frames holding a goal-category instance."""
    return int(round(cfg.train.batch_size * cfg.train.goal_fraction))


def batch_inputs(data: dict, index: jax.Array, flip: jax.Array, config: DetectorConfig):
    """``(images [B, H, W, C], targets, labels [B, H, W])`` of frames ``index`` (``flip [B]``
    bool: mirror those left to right, instances with them)."""
    def pick(x):
        x = x[index]
        mirrored = x[:, :, ::-1]
        return jnp.where(flip.reshape((-1,) + (1,) * (x.ndim - 1)), mirrored, x)

    frame = {"rgb": pick(data["rgb"])}
    if "depth" in data:
        frame["depth"] = pick(data["depth"])
    slots = pick(data["slots"])
    targets = jax.vmap(lambda s, c: frame_targets(s, c, config.out_stride))(slots, data["slot_class"][index].astype(jnp.int32))
    return image_input(frame, config), targets, pick(data["labels"])


def batch_index(data: dict, key: jax.Array, batch: int, goal_batch: int = 0) -> jax.Array:
    """``[batch]`` frame indices drawn with replacement: the first ``goal_batch`` from
    ``data["goal_frames"]`` (:func:`device_frames`), the rest from all frames."""
    k_all, k_goal = jax.random.split(key)
    index = jax.random.randint(k_all, (batch - goal_batch,), 0, data["rgb"].shape[0])
    if goal_batch:
        goal = jax.random.randint(k_goal, (goal_batch,), 0, data["goal_frames"].shape[0])
        index = jnp.concatenate([data["goal_frames"][goal], index])
    return index


def make_train_chunk(config: DetectorConfig, cfg: ml_collections.ConfigDict,
                     optimizer: optax.GradientTransformation) -> Callable:
    """``chunk(state, data) -> (state, metrics)``: ``train.chunk`` steps (jitted, the state
    donated); ``metrics`` maps ``loss`` and ``loss/<term>`` to ``[chunk]`` arrays."""
    model = Detector(config)
    weights = LossWeights(**cfg.loss.to_dict())
    batch, steps, flip = cfg.train.batch_size, cfg.train.chunk, cfg.train.flip
    goal_batch = goal_batch_size(cfg)

    def loss_fn(params, images, targets, labels, label_weights):
        return detector_loss(model.apply({"params": params}, images), targets, labels, config, weights, label_weights)

    def step(carry, key):
        state, data = carry
        k_index, k_flip = jax.random.split(key)
        index = batch_index(data, k_index, batch, goal_batch)
        mirror = jax.random.bernoulli(k_flip, 0.5, (batch,)) if flip else jnp.zeros(batch, bool)
        images, targets, labels = batch_inputs(data, index, mirror, config)
        (loss, terms), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params, images, targets, labels,
                                                                           data.get("label_weights"))
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        state = state.replace(step=state.step + 1, params=optax.apply_updates(state.params, updates),
                              opt_state=opt_state)
        return (state, data), {"loss": loss, **terms}

    @functools.partial(jax.jit, donate_argnums=0)
    def chunk(state, data):
        key, sub = jax.random.split(state.key)
        (state, _), metrics = jax.lax.scan(step, (state.replace(key=key), data), jax.random.split(sub, steps))
        return state, metrics

    return chunk


def make_predict(config: DetectorConfig) -> Callable:
    """``predict(params, frame) -> decoded`` (jitted): :func:`~ecl_jax.perception.detector.decode`
    with the masks bit-packed along the width (``masks_packed [B, k, H, ceil(W / 8)]`` uint8,
    an eighth of the transfer) and the semantic head's argmax label ``semantic [B, H, W]``."""
    model = Detector(config)

    @jax.jit
    def predict(params, frame):
        images = image_input(frame, config)
        outputs = model.apply({"params": params}, images)
        out = decode(outputs, images.shape[1:3], config)
        out["masks_packed"] = jnp.packbits(out.pop("masks"), axis=-1)
        out["semantic"] = jnp.argmax(upsample(outputs["semantic"], images.shape[1:3]), axis=-1).astype(jnp.uint8)
        return out

    return predict


def predict_frames(predict: Callable, params, frames: dict, config: DetectorConfig, batch: int,
                   count: Optional[int] = None) -> dict:
    """Decoded predictions (numpy, masks unpacked to ``[N, k, H, W]`` bool) of the first
    ``count`` frames (all by default), ``batch`` at a time (the last batch padded)."""
    n = len(frames["rgb"]) if count is None else min(count, len(frames["rgb"]))
    keys = ("rgb", "depth") if config.rgbd else ("rgb",)
    parts = []
    for start in range(0, n, batch):
        chunk = {k: np.asarray(frames[k][start:start + batch]) for k in keys}
        real = len(chunk["rgb"])
        chunk = {k: np.concatenate([v, np.zeros((batch - real,) + v.shape[1:], v.dtype)]) for k, v in chunk.items()}
        out = jax.device_get(predict(params, chunk))
        parts.append({k: v[:real] for k, v in out.items()})
    out = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    width = frames["rgb"].shape[2]
    out["masks"] = np.unpackbits(out.pop("masks_packed"), axis=-1, count=width).astype(bool)
    return out


def semantic_scores(labels: np.ndarray, predicted: np.ndarray) -> dict:
    """Pixel accuracy and mean IoU (over the labels present in ``labels``; ``goal_miou`` over
    the goal categories present) of predicted segmenter labels, and the IoU of each label."""
    conf = np.bincount(labels.reshape(-1).astype(np.int64) * NUM_LABELS + predicted.reshape(-1),
                       minlength=NUM_LABELS * NUM_LABELS).reshape(NUM_LABELS, NUM_LABELS)
    tp = np.diag(conf).astype(np.float64)
    gt, pred = conf.sum(1), conf.sum(0)
    present = gt > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = tp / (gt + pred - tp)
    goal = present.copy()
    goal[len(DETECTION_CLASSES):] = False
    return {"pixel_accuracy": float(tp.sum() / max(conf.sum(), 1)),
            "miou": float(np.mean(iou[present])) if present.any() else float("nan"),
            "goal_miou": float(np.mean(iou[goal])) if goal.any() else float("nan"),
            "iou": {n: (float(iou[k]) if present[k] else None) for k, n in enumerate(label_names())}}


def score_frames(predict: Callable, params, frames: dict, config: DetectorConfig, batch: int,
                 min_score: float, count: Optional[int] = None, semantic: bool = True) -> dict:
    """COCO box and mask AP (:func:`ecl_jax.perception.coco.evaluate`) of the first ``count``
    frames, and with ``semantic`` the semantic head's :func:`semantic_scores`."""
    out = predict_frames(predict, params, frames, config, batch, count)
    n = len(out["scores"])
    truth = coco_ground_truth(frames["slots"][:n], frames["slot_class"][:n])
    scores = coco.evaluate(truth, coco.detections_of(out, min_score), frames["rgb"].shape[1:3])
    if semantic:
        scores["semantic"] = semantic_scores(np.asarray(frames["labels"][:n]), out["semantic"])
    return scores


def train_and_evaluate(cfg: ml_collections.ConfigDict, train_frames: dict, eval_sets: dict, backbone: str,
                       out: str, progress: Optional[Callable] = None, extra: Optional[dict] = None) -> dict:
    """Fine-tunes from ``backbone`` (``scratch``, ``ecl:PATH``, ``simclr:PATH``) on
    ``train_frames``, scores every set of ``eval_sets`` (name -> frames) and writes ``out``
    (module docstring). ``progress(total)`` returns a tqdm-like bar (``update(n)``,
    ``set_postfix``, ``close``). Returns the metrics written to ``metrics.json``."""
    validate(cfg)
    hw = tuple(train_frames["rgb"].shape[1:3])
    for name, frames in eval_sets.items():
        if tuple(frames["rgb"].shape[1:3]) != hw:
            raise ValueError(f"evaluation set {name!r} has {frames['rgb'].shape[1]}x{frames['rgb'].shape[2]} frames, "
                             f"the training set {hw[0]}x{hw[1]}")
    config = detector_config(cfg, hw)
    data = device_frames(train_frames, config.rgbd, goal_frames=goal_batch_size(cfg) > 0,
                         label_power=cfg.loss.semantic_balance)
    if "goal_frames" in data and data["goal_frames"].shape[0] == 0:
        raise ValueError(f"train.goal_fraction={cfg.train.goal_fraction}: no training frame holds a goal-category "
                         "instance to draw (set it to 0)")
    loaded = load_backbone(backbone)
    key = jax.random.key(cfg.seed)
    k_init, k_train = jax.random.split(key)
    variables = init_detector(config, k_init, hw, loaded)
    optimizer = make_optimizer(cfg)
    params = variables["params"]
    state = TrainState(step=jnp.zeros((), jnp.int32), params=params, opt_state=optimizer.init(params), key=k_train)
    chunk = make_train_chunk(config, cfg, optimizer)
    predict = make_predict(config)
    e = cfg.eval
    losses, curve, chunk_seconds = [], [], []
    bar = progress(cfg.train.steps) if progress is not None else None
    next_eval = e.every
    compile_start = time.perf_counter()
    for c in range(cfg.train.steps // cfg.train.chunk):
        start = time.perf_counter()
        state, metrics = chunk(state, data)
        metrics = jax.device_get(metrics)
        chunk_seconds.append(time.perf_counter() - start)
        step = int(state.step)
        losses.append({"step": step, **{k: float(np.mean(v)) for k, v in metrics.items()}})
        if not np.isfinite(losses[-1]["loss"]):
            raise FloatingPointError(f"the loss is {losses[-1]['loss']} at step {step}")
        if bar is not None:
            bar.update(cfg.train.chunk)
            bar.set_postfix(loss=f"{losses[-1]['loss']:.3f}")
        if step >= next_eval or step == cfg.train.steps:
            point = {"step": step}
            for name, frames in eval_sets.items():
                s = score_frames(predict, state.params, frames, config, e.batch_size, e.min_score, e.curve_frames,
                                 semantic=False)
                point[name] = {"bbox": s["bbox"]["AP"], "segm": s["segm"]["AP"]}
            curve.append(point)
            next_eval = (step // e.every + 1) * e.every
    if bar is not None:
        bar.close()
    train_images = cfg.train.batch_size * cfg.train.chunk
    steady = chunk_seconds[1:] or chunk_seconds
    speed = {"train_images_per_s": train_images * len(steady) / sum(steady),
             "first_call_s": chunk_seconds[0], "device": jax.devices()[0].device_kind,
             "wall_s": time.perf_counter() - compile_start}
    final = {name: score_frames(predict, state.params, frames, config, e.batch_size, e.min_score)
             for name, frames in eval_sets.items()}
    os.makedirs(out, exist_ok=True)
    source = loaded.source if loaded is not None else "random initialisation"
    pretrain = None if loaded is None or loaded.config is None else \
        {k: loaded.config[k] for k in ("seed", "ppo", "env", "model", "ecl") if k in loaded.config}
    save_detector(os.path.join(out, "detector"), config, {"params": state.params},
                  {"backbone": backbone, "backbone_source": source, "finetune": cfg.to_dict()})
    metrics = {"backbone": backbone, "backbone_source": source, "backbone_pretrain": pretrain,
               "config": cfg.to_dict(), "detector": config.to_dict(),
               "frames": {"train": frame_stats(train_frames),
                          "eval": {name: frame_stats(frames) for name, frames in eval_sets.items()}},
               "final": final, "curves": {"loss": losses, "ap": curve}, "speed": speed, **(extra or {})}
    if "label_weights" in data:
        metrics["semantic_label_weights"] = dict(zip(label_names(), np.asarray(data["label_weights"]).tolist()))
    with open(os.path.join(out, "metrics.json"), "w", encoding="utf-8") as f:
        json.dump(metrics, f, indent=1, default=_json_default)
    plot_curves(metrics, os.path.join(out, "curves.png"))
    if eval_sets and e.overlays:
        name, frames = next(iter(eval_sets.items()))
        plot_overlays(predict, state.params, frames, config, e.batch_size, e.overlays,
                      os.path.join(out, "overlays.png"), f"{backbone} on {name}", e.min_score)
    return metrics


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, (tuple, np.ndarray)):
        return list(x)
    raise TypeError(f"{type(x)} is not JSON serialisable")


# --------------------------------------------------------------------------------------------
# Figures.


def plot_curves(metrics: dict, path: str) -> None:
    """Losses (total and each term, log scale) and the AP curves of each evaluation set."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    losses, curve = metrics["curves"]["loss"], metrics["curves"]["ap"]
    fig, (ax_loss, ax_ap) = plt.subplots(1, 2, figsize=(11, 4))
    steps = [r["step"] for r in losses]
    for name in [k for k in losses[0] if k != "step"]:
        ax_loss.plot(steps, [r[name] for r in losses], label=name.replace("loss/", ""),
                     lw=2 if name == "loss" else 1)
    ax_loss.set(xlabel="step", ylabel="loss (mean over a chunk)", yscale="log", title="training losses")
    ax_loss.legend(fontsize=8)
    sets = [k for k in (curve[0] if curve else {}) if k != "step"]
    for i, name in enumerate(sets):
        colour = f"C{i}"
        ax_ap.plot([p["step"] for p in curve], [p[name]["bbox"] for p in curve], color=colour, marker="o",
                   label=f"{name} box AP")
        ax_ap.plot([p["step"] for p in curve], [p[name]["segm"] for p in curve], color=colour, marker="s",
                   ls="--", label=f"{name} mask AP")
    ax_ap.set(xlabel="step", ylabel="COCO AP@[.5:.95]", title=f"AP on the first {metrics['config']['eval']['curve_frames']} "
              "frames of each set", ylim=(0, None))
    if sets:
        ax_ap.legend(fontsize=8)
    fig.suptitle(f"fine-tuning from {metrics['backbone']}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _colour_labels(labels: np.ndarray) -> np.ndarray:
    from ecl_jax.scenes.classes import CLASS_COLORS

    table = np.array([CLASS_COLORS[n] if n in CLASS_COLORS else (0, 0, 0) for n in label_names()], np.uint8)
    return table[labels]


def plot_overlays(predict: Callable, params, frames: dict, config: DetectorConfig, batch: int, count: int,
                  path: str, title: str, min_score: float) -> None:
    """``count`` frames (those with the most instances first): RGB, the ground-truth
    instances, the predicted masks and boxes (score >= max(min_score, 0.3)), the predicted
    semantic labels."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ecl_jax.scenes.classes import CLASS_COLORS

    order = np.argsort(-np.sum(np.asarray(frames["slot_class"]) >= 0, axis=1), kind="stable")[:count]
    chosen = {k: np.asarray(v)[order] for k, v in frames.items()}
    out = predict_frames(predict, params, chosen, config, batch)
    colours = np.array([CLASS_COLORS[n] for n in DETECTION_CLASSES], np.float32) / 255.0
    shown = max(min_score, 0.3)
    fig, axes = plt.subplots(len(order), 4, figsize=(10, 2.6 * len(order)), squeeze=False)
    for row, ax in enumerate(axes):
        rgb = chosen["rgb"][row].astype(np.float32) / 255.0
        gt = rgb * 0.4
        for m, k in enumerate(chosen["slot_class"][row]):
            if k >= 0:
                gt = np.where((chosen["slots"][row] == m + 1)[..., None], 0.4 * rgb + 0.6 * colours[k], gt)
        pred = rgb * 0.4
        keep = np.flatnonzero(out["scores"][row] >= shown)
        for i in keep[::-1]:                                   # the best drawn last, on top
            pred = np.where(out["masks"][row, i][..., None], 0.4 * rgb + 0.6 * colours[out["classes"][row, i]], pred)
        panels = [(rgb, "frame"), (gt, "ground truth"), (pred, f"predicted (score >= {shown:.1f})"),
                  (_colour_labels(out["semantic"][row]), "semantic head")]
        for a, (img, name) in zip(ax, panels):
            a.imshow(img, interpolation="nearest")
            a.set_xticks([])
            a.set_yticks([])
            if row == 0:
                a.set_title(name, fontsize=9)
        for i in keep:
            x0, y0, x1, y1 = out["boxes"][row, i]
            k = out["classes"][row, i]
            ax[2].add_patch(plt.Rectangle((x0 - 0.5, y0 - 0.5), x1 - x0, y1 - y0, fill=False, color=colours[k], lw=1))
            ax[2].text(x0, y0, f"{DETECTION_CLASSES[k]} {out['scores'][row, i]:.2f}", color="white", fontsize=6,
                       va="bottom", bbox={"facecolor": colours[k], "alpha": 0.7, "pad": 0.5, "lw": 0})
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
