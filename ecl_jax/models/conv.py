"""A convolution whose gradient is fast on the CPU inside loops.

XLA's CPU backend rewrites a convolution into the layout its fast (Eigen) kernel takes only
outside loops: inside a ``while`` body (a ``scan``: every PPO epoch and minibatch) the weight
and input gradients that JAX emits keep their transposed layouts and run through a generic
loop nest about ten times slower (jax-ml/jax#12868). In the tiny pretraining config those
gradients took 72% of the device time of a training step. :func:`conv_with_explicit_grad` keeps XLA's
convolution for the forward pass and takes its gradient from the same convolution written as
one matrix multiply over the input's strided patches, whose derivatives are matrix
multiplies, slices and pads. Forward programs are unchanged; other backends keep XLA's own
gradient (cuDNN on GPUs).
"""

from __future__ import annotations

import functools
from typing import Sequence

import jax
import jax.numpy as jnp
from jax import lax

_NHWC = ("NHWC", "HWIO", "NHWC")
CONV_IMPLS = ("auto", "xla", "explicit_grad")


def _patch_conv(x: jnp.ndarray, w: jnp.ndarray, strides: tuple, padding: tuple) -> jnp.ndarray:
    """The convolution as one matrix multiply of the kernel with the input's strided patches
    (``[B, H', W', kh kw C] @ [kh kw C, O]``): its derivatives are matrix multiplies, slices
    and pads, with no convolution in them."""
    kh, kw, cin, cout = w.shape
    (sh, sw), ((top, bottom), (left, right)) = strides, padding
    xp = lax.pad(x, jnp.zeros((), x.dtype), ((0, 0, 0), (top, bottom, 0), (left, right, 0), (0, 0, 0)))
    ho, wo = (xp.shape[1] - kh) // sh + 1, (xp.shape[2] - kw) // sw + 1
    taps = [lax.slice(xp, (0, i, j, 0), (xp.shape[0], i + sh * (ho - 1) + 1, j + sw * (wo - 1) + 1, cin),
                      (1, sh, sw, 1))
            for i in range(kh) for j in range(kw)]
    patches = taps[0] if len(taps) == 1 else jnp.concatenate(taps, axis=-1)
    return lax.dot_general(patches, w.reshape(kh * kw * cin, cout), (((3,), (0,)), ((), ())))


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3))
def _conv(x: jnp.ndarray, w: jnp.ndarray, strides: tuple, padding: tuple) -> jnp.ndarray:
    return lax.conv_general_dilated(x, w, strides, padding, dimension_numbers=_NHWC)


def _conv_fwd(x, w, strides, padding):
    return _conv(x, w, strides, padding), (x, w)


def _conv_bwd(strides, padding, residuals, dy):
    _, vjp = jax.vjp(lambda x, w: _patch_conv(x, w, strides, padding), *residuals)
    return vjp(dy)


_conv.defvjp(_conv_fwd, _conv_bwd)


def conv_with_explicit_grad(lhs: jnp.ndarray, rhs: jnp.ndarray, window_strides: Sequence[int], padding,
                            lhs_dilation=None, rhs_dilation=None, dimension_numbers=None,
                            feature_group_count: int = 1, precision=None,
                            preferred_element_type=None) -> jnp.ndarray:
    """``lax.conv_general_dilated`` (the same signature) for channels-last 2-D convolutions
    (``lhs [B, H, W, C]``, ``rhs [kh, kw, C, O]`` -> ``[B, H', W', O]``) with the gradient of the
    module docstring. Dilated, grouped or other-layout convolutions, or ones given a precision
    or an output type, go to ``lax.conv_general_dilated`` unchanged."""
    plain = (lhs.ndim == 4 and feature_group_count == 1 and precision is None and preferred_element_type is None
             and all(d == 1 for d in tuple(lhs_dilation or (1, 1)) + tuple(rhs_dilation or (1, 1)))
             and lax.conv_dimension_numbers(lhs.shape, rhs.shape, dimension_numbers or _NHWC)
             == lax.conv_dimension_numbers(lhs.shape, rhs.shape, _NHWC))
    if not plain:
        return lax.conv_general_dilated(lhs, rhs, window_strides, padding, lhs_dilation, rhs_dilation,
                                        dimension_numbers, feature_group_count, precision=precision,
                                        preferred_element_type=preferred_element_type)
    if isinstance(padding, str):
        padding = lax.padtype_to_pads(lhs.shape[1:3], rhs.shape[:2], window_strides, padding)
    return _conv(lhs, rhs, tuple(window_strides), tuple(tuple(int(p) for p in pair) for pair in padding))


def conv_function(impl: str = "auto"):
    """The ``conv_general_dilated`` argument of ``flax.linen.Conv`` for ``impl``:
    ``"explicit_grad"`` (:func:`conv_with_explicit_grad`), ``"xla"`` (``None``: flax's default,
    ``lax.conv_general_dilated``) or ``"auto"``, the explicit gradient on the CPU and XLA's
    elsewhere (the default backend when the module is traced)."""
    if impl not in CONV_IMPLS:
        raise ValueError(f"conv={impl!r}: must be one of {CONV_IMPLS}")
    if impl == "auto":
        impl = "explicit_grad" if jax.default_backend() == "cpu" else "xla"
    return conv_with_explicit_grad if impl == "explicit_grad" else None
