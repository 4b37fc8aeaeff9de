"""A linear probe of a pretrained F_theta: which object classes are in view?

The paper's evidence for E2-CL over random wandering is the quality of the representation it
trains (Table V: detection AP with the pretrained encoder), not the floor it covers. This is a
CPU-sized stand-in for that measure: frames of a random walk (or another scripted policy) in
held-out scenes, the frozen F_theta's features, and one logistic regression per object class
("are at least ``min_fraction`` of the pixels this class?"), scored by average precision on
frames of scenes the probe was not fitted on.

    rgb, counts = collect_probe_frames(env, num_envs=32, steps=200, stride=4, key=key)
    features = encode_frames(module, variables, rgb)
    result = probe(train_features, train_counts > k, test_features, test_counts > k)

Written by hand (a logistic regression and AP): scikit-learn is not a dependency, and both are
a few lines of JAX and numpy.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ecl_jax.perception.segmenter import NUM_OBJECT_CLASSES, labels_of


def collect_probe_frames(env, num_envs: int, steps: int, stride: int, key: jax.Array,
                         policy: str = "walk"):
    """Frames of a scripted policy in ``env`` (an :class:`~ecl_jax.pretrain.env.ExplorationEnv`;
    ``policy`` one of :data:`ecl_jax.pretrain.scripted.POLICIES`, default the uniform random
    walk): ``num_envs`` episodes of ``steps`` steps, every ``stride``-th frame kept (neighbouring
    frames are near copies). Returns ``frames [N, H, W, C]`` uint8 (F_theta's input: RGB, or
    RGB-D with ``env.rgbd``) and ``counts [N, C]`` int32, the
    pixels of each of the C object classes
    (:data:`~ecl_jax.perception.segmenter.NUM_OBJECT_CLASSES`) in each frame, with
    ``N = num_envs * (steps // stride)``."""
    from ecl_jax.pretrain.scripted import check_policy

    for name, value in (("num_envs", num_envs), ("steps", steps), ("stride", stride)):
        if not isinstance(value, int) or value < 1:
            raise ValueError(f"{name}={value!r}: must be a positive integer")
    if stride > steps:
        raise ValueError(f"stride={stride}: must be at most steps={steps}")
    check_policy(policy)
    frames, counts = _probe_rollout(env, num_envs, steps, stride, policy)(key)
    return (np.asarray(frames).reshape((-1,) + frames.shape[2:]),
            np.asarray(counts).reshape(-1, NUM_OBJECT_CLASSES))


@functools.lru_cache(maxsize=None)
def _probe_rollout(env, num_envs: int, steps: int, stride: int, policy: str):
    """``run(key) -> (frames [S, B, H, W, C], counts [S, B, C])`` of :func:`collect_probe_frames`,
    jitted once per env, shape and policy (a later call with another key reuses it)."""
    from ecl_jax.pretrain.env import EXPLORE_ACTIONS
    from ecl_jax.pretrain.network import encoder_input
    from ecl_jax.pretrain.scripted import scripted_step

    moves = jnp.asarray(EXPLORE_ACTIONS)

    def frame(state):
        semantic = state.pipeline_state.obs["semantic"]                     # [B, H, W] class ids
        labels = labels_of(semantic)
        counts = jnp.sum(labels[..., None] == jnp.arange(NUM_OBJECT_CLASSES), axis=(1, 2))
        return encoder_input(state.obs), counts.astype(jnp.int32)

    def step(carry, k):
        state, turns = carry
        if policy == "walk":      # its own draw: the random stream of the probes in RESULTS.md
            action = moves[jax.random.randint(k, (num_envs,), 0, moves.size)]
            return (jax.vmap(env.step)(state, action), turns), None
        state, turns, _, _ = scripted_step(env, policy, state, turns, k)
        return (state, turns), None

    @jax.jit
    def run(key):
        k_reset, k_walk = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(k_reset, num_envs))

        def block(carry, k):
            carry, _ = jax.lax.scan(step, carry, jax.random.split(k, stride))
            return carry, frame(carry[0])

        carry = (state, jnp.zeros(num_envs, jnp.int32))
        _, (frames, counts) = jax.lax.scan(block, carry, jax.random.split(k_walk, steps // stride))
        return frames, counts                                                # [S, B, ...]

    return run


def encode_frames(module, variables, rgb: np.ndarray, batch: int = 256) -> np.ndarray:
    """The frozen F_theta (``module.apply(variables, x)``, x float in [0, 1]) on ``rgb
    [N, H, W, C]`` uint8 (C = 3, or 4 with depth), ``batch`` frames at a time (the last batch padded) -> ``[N, D]``
    float32. One program per module, frame shape and batch serves every set of variables."""
    rgb = np.asarray(rgb)
    n = len(rgb)
    padded = np.concatenate([rgb, np.zeros((-n % batch,) + rgb.shape[1:], rgb.dtype)])
    apply = _encode_fn(module)
    out = [np.asarray(apply(variables, padded[i:i + batch])) for i in range(0, n, batch)]
    return np.concatenate(out)[:n].astype(np.float32)


@functools.lru_cache(maxsize=None)
def _encode_fn(module):
    """``apply(variables, rgb uint8) -> features``, jitted with the variables an argument."""
    from ecl_jax.pretrain.network import rgb_to_float

    return jax.jit(lambda variables, x: module.apply(variables, rgb_to_float(x)))


def average_precision(scores: np.ndarray, labels: np.ndarray) -> float:
    """AP of one class: the mean, over its positives, of the precision among the frames scored at
    least as high as that positive (``scores [N]``, ``labels [N]`` bool). NaN without positives."""
    scores, labels = np.asarray(scores, np.float64), np.asarray(labels, bool)
    if scores.shape != labels.shape or scores.ndim != 1:
        raise ValueError(f"scores {scores.shape} and labels {labels.shape}: must be equal 1-D shapes")
    if not labels.any():
        return float("nan")
    order = np.argsort(-scores, kind="stable")
    hits = labels[order]
    precision = np.cumsum(hits) / np.arange(1, hits.size + 1)
    return float(precision[hits].mean())


def fit_probe(features: np.ndarray, labels: np.ndarray, steps: int = 500, lr: float = 0.05,
              weight_decay: float = 1e-3):
    """Logistic regressions ``labels [N, C] bool ~ sigmoid(standardised features [N, D] @ W + b)``,
    full batch, Adam, L2 penalty ``weight_decay * |W|^2``. Returns ``score(features) -> [M, C]``
    logits."""
    x = jnp.asarray(features, jnp.float32)
    y = jnp.asarray(labels, jnp.float32)
    if x.ndim != 2 or y.ndim != 2 or x.shape[0] != y.shape[0]:
        raise ValueError(f"features {x.shape} and labels {y.shape}: must be [N, D] and [N, C]")
    mean, std = x.mean(0), x.std(0) + 1e-6
    params = {"w": jnp.zeros((x.shape[1], y.shape[1])), "b": jnp.zeros(y.shape[1])}
    params = _fit_fn(steps, lr, weight_decay)(params, (x - mean) / std, y)
    return lambda f: np.asarray(((jnp.asarray(f, jnp.float32) - mean) / std) @ params["w"] + params["b"])


@functools.lru_cache(maxsize=None)
def _fit_fn(steps: int, lr: float, weight_decay: float):
    """``train(params, standardised x [N, D], y [N, C]) -> params``: :func:`fit_probe`'s Adam
    steps, jitted with the data an argument (one program per data shape, not per data)."""
    opt = optax.adam(lr)

    def loss(p, x, y):
        logits = x @ p["w"] + p["b"]
        return optax.sigmoid_binary_cross_entropy(logits, y).mean() + weight_decay * jnp.sum(p["w"] ** 2)

    @jax.jit
    def train(params, x, y):
        def step(carry, _):
            p, s = carry
            updates, s = opt.update(jax.grad(loss)(p, x, y), s)
            return (optax.apply_updates(p, updates), s), None
        (params, _), _ = jax.lax.scan(step, (params, opt.init(params)), None, length=steps)
        return params

    return train


def probe(train_features, train_labels, test_features, test_labels, **fit_kwargs) -> dict:
    """Fits :func:`fit_probe` on the train frames and scores the test frames: ``{"map": mean AP
    over the classes with a positive test frame, "ap": [C] (NaN: no positive), "positives": [C]
    test positives, "prevalence": the mAP of random scores (each class's positive share)}``."""
    score = fit_probe(train_features, train_labels, **fit_kwargs)(test_features)
    test_labels = np.asarray(test_labels, bool)
    ap = np.array([average_precision(score[:, c], test_labels[:, c]) for c in range(score.shape[1])])
    present = ~np.isnan(ap)
    if not present.any():
        raise ValueError("no test frame has any class: collect more frames or lower min_fraction")
    return {"map": float(ap[present].mean()), "ap": ap, "positives": test_labels.sum(0),
            "prevalence": float(test_labels.mean(0)[present].mean())}
