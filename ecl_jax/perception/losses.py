"""Training losses of the detector (:mod:`ecl_jax.perception.detector`), as pure functions.

* :func:`centre_focal_loss`: CenterNet's penalty-reduced focal loss on the centre heatmap
  (``alpha = 2``, ``beta = 4``), summed over cells and classes and divided by the number of
  instances.
* L1 of the box size and of the centre offset at each instance's centre cell (CenterNet's
  weights 0.1 and 1).
* :func:`dice_loss` of each instance's dynamic mask (CondInst) against the share of each grid
  cell its mask covers.
* :func:`semantic_loss`: per-pixel cross-entropy of the semantic head, its logits bilinearly
  upsampled to the frame, against the segmenter labels; optionally each label weighted
  (:func:`label_weights`: inverse label frequency to a power, so that rare goal classes are not
  drowned by the background).

:func:`detector_loss` sums them with :class:`LossWeights` for a batch.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ecl_jax.perception.detector import DetectorConfig, dynamic_masks, gather_cells, upsample


@dataclasses.dataclass(frozen=True)
class LossWeights:
    """Weights of :func:`detector_loss`'s terms (CenterNet's for the box terms), and
    ``semantic_balance``, the power of :func:`label_weights` that weights the semantic term's
    pixels (0: every pixel alike; the weights themselves come from the training frames)."""

    heatmap: float = 1.0
    size: float = 0.1
    offset: float = 1.0
    mask: float = 1.0
    semantic: float = 1.0
    semantic_balance: float = 0.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or v < 0:
                raise ValueError(f"LossWeights.{f.name}={v!r}: must be a number >= 0")


def centre_focal_loss(logits: jnp.ndarray, heatmap: jnp.ndarray, centres: jnp.ndarray,
                      alpha: float = 2.0, beta: float = 4.0) -> jnp.ndarray:
    """``logits, heatmap [..., h, w, K]`` (the Gaussian targets), ``centres`` bool (the
    positives) -> ``-(sum_pos (1 - p)^alpha log p + sum_neg (1 - y)^beta p^alpha log(1 - p)) /
    max(#pos, 1)`` with ``p = sigmoid(logits)``."""
    p = jax.nn.sigmoid(logits)
    log_p, log_not_p = jax.nn.log_sigmoid(logits), jax.nn.log_sigmoid(-logits)
    pos = centres.astype(jnp.float32)
    pos_term = pos * (1 - p) ** alpha * log_p
    neg_term = (1 - pos) * (1 - heatmap) ** beta * p ** alpha * log_not_p
    return -(jnp.sum(pos_term) + jnp.sum(neg_term)) / jnp.maximum(jnp.sum(pos), 1.0)


def dice_loss(logits: jnp.ndarray, target: jnp.ndarray, eps: float = 1e-5) -> jnp.ndarray:
    """``1 - (2 sum p t + eps) / (sum p^2 + sum t^2 + eps)`` over the last two axes
    (CondInst's form; ``p = sigmoid(logits)``): ``[..., h, w] -> [...]``."""
    p = jax.nn.sigmoid(logits)
    inter = jnp.sum(p * target, axis=(-2, -1))
    return 1.0 - (2 * inter + eps) / (jnp.sum(p * p, axis=(-2, -1)) + jnp.sum(target * target, axis=(-2, -1)) + eps)


def semantic_loss(logits: jnp.ndarray, labels: jnp.ndarray, weights: "jnp.ndarray | None" = None) -> jnp.ndarray:
    """Per-pixel cross-entropy: ``logits [B, h, w, L]`` upsampled to ``labels [B, H, W]``; the
    mean over pixels, or with ``weights [L]`` the mean weighted by each pixel's label weight
    (``sum w_y CE / sum w_y``)."""
    up = upsample(logits, labels.shape[1:3])
    log_p = jax.nn.log_softmax(up, axis=-1)
    labels = labels.astype(jnp.int32)
    nll = -jnp.take_along_axis(log_p, labels[..., None], axis=-1)[..., 0]
    if weights is None:
        return jnp.mean(nll)
    w = jnp.asarray(weights, jnp.float32)[labels]
    return jnp.sum(w * nll) / jnp.maximum(jnp.sum(w), 1e-12)


def label_weights(labels: np.ndarray, num_labels: int, power: float) -> np.ndarray:
    """``[num_labels]`` float32 weights ``f_c^-power`` of the label frequencies ``f_c`` of
    ``labels`` (any shape, ints in ``[0, num_labels)``; one pixel added to every label so that
    an absent one gets a finite weight), scaled so that the frames' mean pixel weight
    ``sum_c f_c w_c`` is 1. ``power`` 0: all ones; 0.5: inverse square root; 1: inverse."""
    if not 0 <= power <= 1:
        raise ValueError(f"label_weights power={power!r}: must be in [0, 1]")
    labels = np.asarray(labels).reshape(-1)
    counts = np.ones(num_labels, np.float64)
    for start in range(0, labels.size, 1 << 24):  # in slices: bincount widens its input to int64
        counts += np.bincount(labels[start:start + (1 << 24)], minlength=num_labels)[:num_labels]
    freq = counts / counts.sum()
    w = freq ** -power
    return (w / np.sum(freq * w)).astype(np.float32)


def detector_loss(outputs: dict, targets: dict, labels: jnp.ndarray, config: DetectorConfig,
                  weights: LossWeights = LossWeights(),
                  semantic_weights: "jnp.ndarray | None" = None) -> tuple[jnp.ndarray, dict]:
    """The weighted sum of the terms for a batch: ``outputs`` of :class:`Detector`, ``targets``
    of :func:`~ecl_jax.perception.targets.frame_targets` (batched), ``labels [B, H, W]`` the
    segmenter labels, ``semantic_weights [L]`` (optional) the semantic term's label weights.
    Returns ``(loss, {"loss/<term>": value})``."""
    valid = targets["valid"].astype(jnp.float32)                                  # [B, M]
    n = jnp.maximum(jnp.sum(valid), 1.0)
    at = jax.vmap(gather_cells)
    focal = centre_focal_loss(outputs["heatmap"], targets["heatmap"], targets["centres"])
    size = jnp.sum(valid[..., None] * jnp.abs(at(outputs["size"], targets["cells"]) - targets["size"])) / n
    offset = jnp.sum(valid[..., None] * jnp.abs(at(outputs["offset"], targets["cells"]) - targets["offset"])) / n
    mask_logits = jax.vmap(lambda p, f, c: dynamic_masks(p, f, c, config))(
        at(outputs["controller"], targets["cells"]), outputs["mask_features"], targets["cells"])
    dice = jnp.sum(valid * dice_loss(mask_logits, targets["masks"])) / n
    sem = semantic_loss(outputs["semantic"], labels, semantic_weights)
    terms = {"heatmap": focal, "size": size, "offset": offset, "mask": dice, "semantic": sem}
    total = sum(getattr(weights, k) * v for k, v in terms.items())
    return total, {f"loss/{k}": v for k, v in terms.items()}
