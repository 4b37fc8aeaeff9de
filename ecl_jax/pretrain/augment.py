"""On-device image augmentations for the curiosity reward R_V (Eq. 1), SimCLR-style.

One image ``[H, W, 3]`` float in ``[0, 1]`` and a key in, one augmented image of the same shape
out (``vmap`` over a batch; :func:`augment_batch` does it). An RGB-D image ``[H, W, 4]``
(``env.rgbd``) is cropped as one, and the colour steps touch its RGB only:

1. **Random resized crop**: a box of area fraction ``U(crop_scale)`` of the image and aspect
   ratio log-uniform in ``crop_ratio`` (clipped to the image), placed uniformly, resampled to
   ``H x W`` bilinearly. The resampling is separable, ``R_y @ img @ R_x^T`` with two small
   interpolation matrices, so on an accelerator it is two batched matmuls, not a gather.
2. **Colour jitter** (with probability ``jitter_prob``): brightness ``x * U(1 +- b)``, contrast
   (blend with the mean grey level by ``U(1 +- c)``), saturation (blend with the per-pixel grey
   by ``U(1 +- s)``), hue (a rotation of the chroma plane of YIQ by ``U(+- hue)`` turns: a
   cheap stand-in for an HSV hue shift), in that order, clipped to ``[0, 1]``.
3. **Grayscale** with probability ``gray_prob``.

No horizontal flip: it would swap TURN_LEFT and TURN_RIGHT for the behaviour-aware features.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

_GRAY = jnp.asarray([0.299, 0.587, 0.114], jnp.float32)
_RGB_TO_YIQ = jnp.asarray([[0.299, 0.587, 0.114],
                           [0.596, -0.274, -0.322],
                           [0.211, -0.523, 0.312]], jnp.float32)
_YIQ_TO_RGB = jnp.linalg.inv(_RGB_TO_YIQ)


@dataclasses.dataclass(frozen=True)
class AugmentConfig:
    """See the module docstring; the fields of the experiment config's ``aug`` section."""

    crop_scale: tuple[float, float] = (0.3, 1.0)
    crop_ratio: tuple[float, float] = (0.75, 4.0 / 3.0)
    jitter_prob: float = 0.8
    brightness: float = 0.4
    contrast: float = 0.4
    saturation: float = 0.4
    hue: float = 0.1
    gray_prob: float = 0.2

    @classmethod
    def from_config(cls, aug) -> "AugmentConfig":
        return cls(crop_scale=tuple(aug.crop_scale), crop_ratio=tuple(aug.crop_ratio),
                   jitter_prob=aug.jitter_prob, brightness=aug.brightness, contrast=aug.contrast,
                   saturation=aug.saturation, hue=aug.hue, gray_prob=aug.gray_prob)


def interpolation_matrix(start: jax.Array, length: jax.Array, n_in: int, n_out: int) -> jax.Array:
    """``[n_out, n_in]`` bilinear weights sampling ``[start, start + length)`` (pixels) of an
    axis of ``n_in`` pixels at ``n_out`` evenly spaced points (pixel centres)."""
    s = start + (jnp.arange(n_out, dtype=jnp.float32) + 0.5) * (length / n_out) - 0.5
    s = jnp.clip(s, 0.0, n_in - 1.0)
    lo = jnp.floor(s)
    frac = (s - lo)[:, None]
    lo = lo.astype(jnp.int32)
    hi = jnp.minimum(lo + 1, n_in - 1)
    return jax.nn.one_hot(lo, n_in) * (1.0 - frac) + jax.nn.one_hot(hi, n_in) * frac


def uniform_each(keys: jax.Array, low, high) -> jax.Array:
    """``[K]`` keys and ``[K]`` bounds -> ``[K]`` float32, ``jax.random.uniform(keys[i], (),
    low[i], high[i])`` for each ``i``, bit for bit, from one threefry hash of all ``K``: XLA
    compiles each hash call on its own (with one per draw, and one batch per view, the
    augmentations held 15% of the tiny pretraining update's compiled instructions)."""
    def draw(key, lo, hi):
        return jax.random.uniform(key, (), minval=lo, maxval=hi)

    return jax.vmap(draw)(keys, jnp.asarray(low, jnp.float32), jnp.asarray(high, jnp.float32))


def crop_box(area_fraction, log_ratio, fy, fx, height: int, width: int):
    """``(y0, x0, h, w)`` float pixels of a crop (see the module docstring) from its draws: area
    fraction, log aspect ratio (width / height) and placement fractions ``fy, fx`` in
    ``[0, 1)``."""
    area = area_fraction * height * width
    r = jnp.exp(log_ratio)
    w = jnp.clip(jnp.sqrt(area * r), 1.0, width)
    h = jnp.clip(jnp.sqrt(area / r), 1.0, height)
    return fy * (height - h), fx * (width - w), h, w


def resized_crop(img: jax.Array, y0, x0, h, w) -> jax.Array:
    """``[H, W, C]`` -> ``[H, W, C]``: the box ``(y0, x0, h, w)`` resampled to the full size."""
    hgt, wid = img.shape[0], img.shape[1]
    ry = interpolation_matrix(y0, h, hgt, hgt)
    rx = interpolation_matrix(x0, w, wid, wid)
    return jnp.einsum("ih,hwc,jw->ijc", ry, img, rx)


def grayscale(img: jax.Array) -> jax.Array:
    """``[..., 3]`` -> ``[..., 1]`` luma."""
    return jnp.sum(img * _GRAY, axis=-1, keepdims=True)


def color_jitter(img: jax.Array, brightness, contrast, saturation, hue_turns) -> jax.Array:
    """``[H, W, 3]`` in ``[0, 1]`` scaled by the factors ``brightness`` (multiplier),
    ``contrast`` and ``saturation`` (blend weights, 1 keeps the image), then its chroma rotated
    by ``hue_turns`` turns."""
    x = jnp.clip(img * brightness, 0.0, 1.0)
    mean = jnp.mean(grayscale(x))
    x = jnp.clip((x - mean) * contrast + mean, 0.0, 1.0)
    g = grayscale(x)
    x = jnp.clip((x - g) * saturation + g, 0.0, 1.0)
    theta = 2.0 * jnp.pi * hue_turns
    c, s = jnp.cos(theta), jnp.sin(theta)
    one, zero = jnp.ones_like(c), jnp.zeros_like(c)
    rot = jnp.stack([jnp.stack([one, zero, zero]), jnp.stack([zero, c, -s]),
                     jnp.stack([zero, s, c])])
    m = _YIQ_TO_RGB @ rot @ _RGB_TO_YIQ
    return jnp.clip(jnp.einsum("hwc,dc->hwd", x, m), 0.0, 1.0)


def augment(img: jax.Array, key: jax.Array, cfg: AugmentConfig = AugmentConfig()) -> jax.Array:
    """One augmented view of ``img`` ``[H, W, 3]`` (or RGB-D ``[H, W, 4]``) float in ``[0, 1]``
    (module docstring).

    The key tree: ``key`` splits into crop, jitter and the two coin keys; the crop key splits
    into the area, ratio, y and x keys, the jitter key into the brightness, contrast,
    saturation and hue keys. The ten draws are one :func:`uniform_each` call; a coin is its
    draw below ``jitter_prob`` or ``gray_prob``, as ``jax.random.bernoulli`` draws it."""
    k_crop, k_jit, k_pj, k_pg = jax.random.split(key, 4)
    crop_keys, jitter_keys = jax.vmap(lambda k: jax.random.split(k, 4))(jnp.stack([k_crop, k_jit]))
    b, c, s = cfg.brightness, cfg.contrast, cfg.saturation
    low = [cfg.crop_scale[0], math.log(cfg.crop_ratio[0]), 0.0, 0.0,
           1.0 - b, 1.0 - c, 1.0 - s, -cfg.hue, 0.0, 0.0]
    high = [cfg.crop_scale[1], math.log(cfg.crop_ratio[1]), 1.0, 1.0,
            1.0 + b, 1.0 + c, 1.0 + s, cfg.hue, 1.0, 1.0]
    u = uniform_each(jnp.concatenate([crop_keys, jitter_keys, jnp.stack([k_pj, k_pg])]), low, high)
    x = img.astype(jnp.float32)
    x = resized_crop(x, *crop_box(*u[0:4], x.shape[0], x.shape[1]))
    x, depth = x[..., :3], x[..., 3:]
    x = jnp.where(u[8] < cfg.jitter_prob, color_jitter(x, *u[4:8]), x)
    gray = jnp.broadcast_to(grayscale(x), x.shape)
    x = jnp.where(u[9] < cfg.gray_prob, gray, x)
    return jnp.concatenate([x, depth], axis=-1) if depth.shape[-1] else x


def augment_batch(images: jax.Array, keys: jax.Array, cfg: AugmentConfig = AugmentConfig()):
    """``[N, H, W, C]`` (C = 3 or 4; uint8 0-255 or float in [0, 1]) and ``[N]`` keys ->
    ``[N, H, W, C]`` float32 augmented views."""
    if images.dtype == jnp.uint8:
        images = images.astype(jnp.float32) / 255.0
    return jax.vmap(lambda im, k: augment(im, k, cfg))(images, keys)
