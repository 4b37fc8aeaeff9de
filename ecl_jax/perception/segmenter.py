"""Segmenter models: per-pixel class probabilities from the ground-truth semantic image.

A segmenter is a pure function ``segment(frame, key) -> probs`` for one frame (``vmap``
it over environments). ``frame`` is a mapping of arrays, the environment's observation: each
segmenter reads the entries it needs (a simulated one the ground truth, a learned one the
pixels), so every segmenter fits wherever another does. Those read here:

* ``frame['semantic']`` (H, W) int32 class ids of :mod:`ecl_jax.scenes.classes` (0 void),
* ``frame['depth']`` (H, W) or (H, W, 1) float32 z-depth in metres,
* ``key`` a PRNG key (ignored by the oracle),
* ``probs`` (H, W, C + 1) float32, rows summing to 1. Columns ``0..C-1`` are the
  object classes in :data:`~ecl_jax.scenes.classes.OBJECT_CATEGORIES` order (goal
  categories first, so goal category ``g`` is column ``g``); column ``C`` is
  **background**: void, floor, wall and ceiling pixels all belong to it. Maps drop
  background points (the 3-D map) or only project object columns (the 2-D map).

``oracle`` is the one-hot of the truth. ``noisy`` imitates an off-the-shelf
segmenter whose mistakes are spatially coherent:

* The image is cut into *blobs*: the cells of a jittered-grid Voronoi partition
  (cell side ``blob_scale * W`` pixels), drawn from the key. Every random decision
  is taken once per blob, so errors cover object-sized regions, never salt.
* **Errors grow with distance.** An object pixel at depth ``d`` is mislabelled when
  its blob's uniform draw is below ``e(d)``, linear from ``error_near`` at
  ``near_depth`` to ``error_far`` at ``far_depth`` (constant outside). So a pixel's
  error probability is exactly ``e(d)`` and approaching an object makes it clearer.
* **Confusions** follow :func:`confusion_matrix`: a mislabelled pixel of class ``k``
  takes class ``j`` with probability ``E[k, j]``, mixing similar-class pairs
  (chair/couch, tv/cabinet, ...), a share ``miss_weight`` of *missed* detections
  (predicted background) and a share ``uniform_weight`` spread over all classes.
* **Spurious blobs.** A blob hallucinates a random object class with probability
  ``s(d)`` (linear from ``spurious_near`` to ``spurious_far``, at the blob seed's
  depth) on the background pixels within ``spurious_radius`` blob sides of its seed.
* **Probabilities.** The predicted label gets confidence ``c(d)`` (linear from
  ``confidence_near`` to ``confidence_far``) and the rest, ``1 - c(d)``, goes to one
  runner-up: the true label when wrong, else the class's most confusable partner
  (background when it has none). Correct background pixels are pure background, so
  the maps stay clean where the segmenter sees nothing.

The noisy segmenter draws its errors afresh from each frame's key (they do not stick to an
object across frames). Everything is deterministic given the key.

``persistent`` (:func:`make_persistent_segmenter`) errs as a detector does: the same object
seen from the same place gets the same label in every frame, and coming closer or seeing it
from another side can change it. It reads the privileged entries of the frame
(``EnvConfig(privileged_obs=True)``): ``instance`` (H, W) int32 ground-truth instance ids,
``ray_yaw`` (W,) the world-frame azimuth of each pixel column, ``world_pose`` (3,) and
``scene`` (). Its error rates, confusions, confidences and spurious rates are those of a
:class:`NoisySegmenterConfig`, but every decision is a hash of *what* is seen and *from
where*, not a draw from the frame's key (which it ignores):

* an **object** (instance > 0 with a labelled class) is judged whole, per frame, at its
  mean depth ``d`` over its pixels: it is mislabelled when ``u < e(d)``, where ``u`` hashes
  (scene, instance, distance band, side) and the side is the sector (of ``sides``) of the
  mean world-frame bearing of its pixels. Within a band a mistake clears as the agent comes
  closer (``e`` falls while ``u`` stays); in another band or from another side ``u`` is
  drawn anew. The wrong label follows the confusion row as in ``noisy`` (misses included);
* an **unlabelled object** (class ``clutter``: a box, a vase), which is background to it, is
  judged whole like any object: it is mistaken, with the same ``e(d)``, for an object class
  drawn uniformly, or missed with ``miss_weight`` (for it the right answer), so it takes an
  object label with ``e(d) (1 - miss_weight)``. A detector's false positives fall on
  things that look like what it knows;
* **structure** (walls, floor; instance 0) is never given an object label by default. With
  ``structure_spurious`` it is cut into world cells of ``patch_size`` metres and a cell seen
  from a band and side hallucinates a random object class with the spurious rate ``s(d)`` at
  the pixel's depth, the persistent counterpart of ``noisy``'s spurious blobs (every 0.5 m of
  floor and wall then has its own chance from every band and side: tens of false goals in an
  episode through a large house, far more than on things).

So labelled objects err at ``noisy``'s rate in any one frame; only what happens across
frames differs.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from ecl_jax.scenes.classes import NUM_CLASSES, OBJECT_CATEGORIES, class_id

NUM_OBJECT_CLASSES: int = len(OBJECT_CATEGORIES)
BACKGROUND: int = NUM_OBJECT_CLASSES  # the background column of a probability image
NUM_LABELS: int = NUM_OBJECT_CLASSES + 1

Segmenter = Callable[[Mapping[str, jax.Array], jax.Array], jax.Array]

# Similar-class pairs and their relative confusion weights (symmetric).
DEFAULT_SIMILAR: tuple[tuple[str, str, float], ...] = (
    ("chair", "couch", 1.0),
    ("couch", "bed", 0.6),
    ("tv", "cabinet", 1.0),
    ("toilet", "sink", 1.0),
    ("potted_plant", "lamp", 0.8),
    ("table", "cabinet", 0.5),
    ("shelf", "cabinet", 0.8),
    ("refrigerator", "cabinet", 0.6),
    ("bathtub", "sink", 0.4),
    ("chair", "table", 0.4),
)


def label_table() -> np.ndarray:
    """(NUM_CLASSES,) int32: class id -> segmenter label (object index, or ``BACKGROUND``)."""
    table = np.full(NUM_CLASSES, BACKGROUND, np.int32)
    for k, name in enumerate(OBJECT_CATEGORIES):
        table[class_id(name)] = k
    return table


def labels_of(semantic: jax.Array) -> jax.Array:
    """Segmenter labels (same shape, int32) of class ids; unknown ids are background."""
    table = jnp.asarray(label_table())
    semantic = jnp.asarray(semantic, jnp.int32)
    inside = (semantic >= 0) & (semantic < NUM_CLASSES)
    return jnp.where(inside, table[jnp.clip(semantic, 0, NUM_CLASSES - 1)], BACKGROUND)


def _depth2d(depth: jax.Array) -> jax.Array:
    depth = jnp.asarray(depth, jnp.float32)
    return depth[..., 0] if depth.ndim == 3 else depth


def _check_frame(semantic, depth) -> None:
    if semantic.ndim != 2:
        raise ValueError(f"semantic.shape={tuple(semantic.shape)}: must be (H, W) class ids")
    d = depth.shape[:2] if depth.ndim == 3 else depth.shape
    if depth.ndim not in (2, 3) or tuple(d) != tuple(semantic.shape) or (depth.ndim == 3 and depth.shape[2] != 1):
        raise ValueError(f"depth.shape={tuple(depth.shape)}: must be (H, W) or (H, W, 1) with (H, W) = {tuple(semantic.shape)}")


def _semantic_and_depth(frame: Mapping[str, jax.Array]) -> tuple[jax.Array, jax.Array]:
    missing = [name for name in ("semantic", "depth") if name not in frame]
    if missing:
        raise ValueError(f"the frame has no {' or '.join(missing)}: this segmenter reads frame['semantic'] "
                         f"and frame['depth'] (it has {sorted(frame)})")
    return jnp.asarray(frame["semantic"]), jnp.asarray(frame["depth"])


def oracle(frame: Mapping[str, jax.Array], key: "jax.Array | None" = None) -> jax.Array:
    """One-hot (H, W, C + 1) float32 of the ground truth ``frame['semantic']`` (``key`` unused)."""
    semantic, depth = _semantic_and_depth(frame)
    _check_frame(semantic, depth)
    return jax.nn.one_hot(labels_of(semantic), NUM_LABELS, dtype=jnp.float32)


@dataclasses.dataclass(frozen=True)
class NoisySegmenterConfig:
    """Error model of :func:`make_noisy_segmenter` (depths in metres; rates in [0, 1])."""

    error_near: float = 0.05
    error_far: float = 0.45
    near_depth: float = 1.0
    far_depth: float = 5.0
    confidence_near: float = 0.95
    confidence_far: float = 0.6
    miss_weight: float = 0.3
    uniform_weight: float = 0.1
    similar: tuple[tuple[str, str, float], ...] = DEFAULT_SIMILAR
    spurious_near: float = 0.002
    spurious_far: float = 0.02
    blob_scale: float = 0.125
    spurious_radius: float = 0.6

    def __post_init__(self) -> None:
        def fail(field, allowed):
            raise ValueError(f"NoisySegmenterConfig.{field}={getattr(self, field)!r}: {allowed}")

        for field in ("error_near", "error_far", "spurious_near", "spurious_far", "miss_weight", "uniform_weight"):
            if not 0.0 <= getattr(self, field) <= 1.0:
                fail(field, "must be in [0, 1]")
        for field in ("confidence_near", "confidence_far"):
            if not 0.5 < getattr(self, field) <= 1.0:
                fail(field, "must be in (0.5, 1] (the predicted class must keep the largest probability)")
        if self.miss_weight + self.uniform_weight > 1.0:
            fail("uniform_weight", f"must be at most 1 - miss_weight = {1.0 - self.miss_weight}")
        if not 0.0 <= self.near_depth < self.far_depth:
            fail("far_depth", f"must exceed near_depth={self.near_depth} >= 0")
        if not 0.0 < self.blob_scale <= 1.0:
            fail("blob_scale", "must be in (0, 1] (a fraction of the image width)")
        if not 0.0 <= self.spurious_radius <= 2.0:
            fail("spurious_radius", "must be in [0, 2] blob sides")
        for item in self.similar:
            if (len(item) != 3 or item[0] not in OBJECT_CATEGORIES or item[1] not in OBJECT_CATEGORIES
                    or item[0] == item[1] or not item[2] > 0):
                fail("similar", f"items must be (a, b, weight > 0) with two different names of {', '.join(OBJECT_CATEGORIES)}; got {item!r}")

    def ramp(self, depth, near: float, far: float):
        """``near`` at ``near_depth`` to ``far`` at ``far_depth``, linear, constant outside."""
        t = jnp.clip((depth - self.near_depth) / (self.far_depth - self.near_depth), 0.0, 1.0)
        return near + (far - near) * t

    def error_rate(self, depth):
        return self.ramp(depth, self.error_near, self.error_far)

    def spurious_rate(self, depth):
        return self.ramp(depth, self.spurious_near, self.spurious_far)

    def confidence(self, depth):
        return self.ramp(depth, self.confidence_near, self.confidence_far)


def confusion_matrix(cfg: NoisySegmenterConfig) -> np.ndarray:
    """(C + 1, C + 1) float64: ``E[k, j]`` = P(predicted j | true k, the pixel is wrong).

    Object rows have a zero diagonal and sum to 1: ``miss_weight`` to background,
    ``uniform_weight`` spread evenly over the other object classes, the rest over the
    class's similar partners in proportion to their weights (evenly over all
    other classes when it has none). The background row is the identity: background
    pixels are never "mislabelled"; hallucinations come from spurious blobs.
    """
    c = NUM_OBJECT_CLASSES
    similar = np.zeros((c, c))
    for a, b, w in cfg.similar:
        i, j = OBJECT_CATEGORIES.index(a), OBJECT_CATEGORIES.index(b)
        similar[i, j] += w
        similar[j, i] += w
    e = np.zeros((c + 1, c + 1))
    others = 1.0 - np.eye(c)
    for k in range(c):
        rest = 1.0 - cfg.miss_weight - cfg.uniform_weight
        spread = similar[k] / similar[k].sum() if similar[k].sum() > 0 else others[k] / (c - 1)
        e[k, :c] = cfg.uniform_weight * others[k] / (c - 1) + rest * spread
        e[k, BACKGROUND] = cfg.miss_weight
    e[BACKGROUND, BACKGROUND] = 1.0
    return e


def expected_confusion(cfg: NoisySegmenterConfig, depth: float) -> np.ndarray:
    """(C + 1, C + 1): P(argmax label j | true label k) at ``depth``, spurious blobs aside."""
    err = float(cfg.error_rate(depth))
    e = confusion_matrix(cfg)
    out = err * e + (1.0 - err) * np.eye(NUM_LABELS)
    out[BACKGROUND] = np.eye(NUM_LABELS)[BACKGROUND]
    return out


def _blob_cells(height: int, width: int, side: int, key: jax.Array):
    """Jittered-grid Voronoi cells: (cell id (H, W) into the padded grid, seed distance (H, W)
    in blob sides, grid shape). The grid is padded by one cell on every side."""
    gh, gw = -(-height // side) + 2, -(-width // side) + 2
    jitter = jax.random.uniform(key, (gh, gw, 2))
    seeds = (jnp.stack(jnp.meshgrid(jnp.arange(gh), jnp.arange(gw), indexing="ij"), -1) - 1 + jitter) * side
    ci = jnp.arange(height)[:, None] // side + 1
    cj = jnp.arange(width)[None, :] // side + 1
    pi = jnp.arange(height, dtype=jnp.float32)[:, None] + 0.5
    pj = jnp.arange(width, dtype=jnp.float32)[None, :] + 0.5
    offsets = np.array([(di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1)])           # (9, 2)
    ii = jnp.broadcast_to(ci + offsets[:, 0, None, None], (9, height, width))
    jj = jnp.broadcast_to(cj + offsets[:, 1, None, None], (9, height, width))
    s = seeds[ii, jj]                                                                  # (9, H, W, 2)
    d = jnp.hypot(s[..., 0] - pi, s[..., 1] - pj)
    # One reduction (the first of equal distances wins): XLA keeps its result, where a chain
    # of nine selects is fused anew into each of its consumers.
    nearest = jnp.argmin(d, axis=0)
    best_d = jnp.take_along_axis(d, nearest[None], axis=0)[0]
    best_id = jnp.take_along_axis(ii * gw + jj, nearest[None], axis=0)[0]
    return best_id, best_d / side, (gh, gw), seeds


def make_noisy_segmenter(config: "NoisySegmenterConfig | None" = None) -> Segmenter:
    """The noisy segmenter (see the module docstring) as a pure function of one frame."""
    cfg = config or NoisySegmenterConfig()
    cdf = jnp.asarray(np.cumsum(confusion_matrix(cfg), axis=1), jnp.float32)
    # Runner-up of a correct pixel: the class's most confusable partner; background's is background.
    partner = jnp.asarray(np.append(_partners(confusion_matrix(cfg)), BACKGROUND).astype(np.int32))

    def segment(frame: Mapping[str, jax.Array], key: jax.Array) -> jax.Array:
        semantic, depth = _semantic_and_depth(frame)
        _check_frame(semantic, depth)
        d = _depth2d(depth)
        h, w = semantic.shape
        side = max(2, int(round(cfg.blob_scale * w)))
        k_cells, k_err, k_pick, k_spur, k_cls = jax.random.split(key, 5)
        cell, seed_dist, (gh, gw), seeds = _blob_cells(h, w, side, k_cells)
        n = gh * gw
        u_err = jax.random.uniform(k_err, (n,))[cell]
        u_pick = jax.random.uniform(k_pick, (n,))[cell]
        truth = labels_of(semantic)
        is_object = truth != BACKGROUND
        wrong = is_object & (u_err < cfg.error_rate(d))
        # Inverse CDF of the truth's confusion row, one draw per blob.
        rows = cdf[truth]
        confused = jnp.minimum(jnp.sum(rows <= u_pick[..., None], axis=-1), NUM_LABELS - 1).astype(jnp.int32)
        # Spurious blobs: decided at the seed's depth, on background pixels near the seed.
        si = jnp.clip(seeds[..., 0].astype(jnp.int32), 0, h - 1).reshape(-1)
        sj = jnp.clip(seeds[..., 1].astype(jnp.int32), 0, w - 1).reshape(-1)
        seed_depth = d[si, sj]
        spur_on = jax.random.uniform(k_spur, (n,)) < cfg.spurious_rate(seed_depth)
        spur_class = jax.random.randint(k_cls, (n,), 0, NUM_OBJECT_CLASSES)
        spurious = ~is_object & spur_on[cell] & (seed_dist <= cfg.spurious_radius)
        pred = jnp.where(wrong, confused, jnp.where(spurious, spur_class[cell], truth))
        runner = jnp.where(pred != truth, truth, partner[truth])
        conf = cfg.confidence(d)
        clean_background = (pred == BACKGROUND) & (truth == BACKGROUND)
        conf = jnp.where(clean_background, 1.0, conf)
        probs = (conf[..., None] * jax.nn.one_hot(pred, NUM_LABELS, dtype=jnp.float32)
                 + (1.0 - conf)[..., None] * jax.nn.one_hot(runner, NUM_LABELS, dtype=jnp.float32))
        return probs

    return segment


@dataclasses.dataclass(frozen=True)
class PersistentSegmenterConfig:
    """The persistent segmenter (module docstring): the rates of ``noise``, ``distance_bands``
    (m, the band edges by mean object depth), ``sides`` sectors of world bearing,
    ``structure_spurious`` (hallucinations on walls and floors, in world cells of ``patch_size``
    m; off by default) and ``seed`` (another seed, another detector)."""

    noise: NoisySegmenterConfig = NoisySegmenterConfig()
    distance_bands: tuple[float, ...] = (1.5, 3.0)
    sides: int = 4
    patch_size: float = 0.5
    structure_spurious: bool = False
    seed: int = 0

    @classmethod
    def from_dict(cls, values: dict) -> "PersistentSegmenterConfig":
        """From JSON-like ``values``; ``noise`` may be a dict of ``NoisySegmenterConfig`` fields."""
        values = dict(values)
        noise = values.pop("noise", {})
        noise = noise if isinstance(noise, NoisySegmenterConfig) else NoisySegmenterConfig(**noise)
        if "distance_bands" in values:
            values["distance_bands"] = tuple(values["distance_bands"])
        return cls(noise=noise, **values)

    def __post_init__(self) -> None:
        def fail(field, allowed):
            raise ValueError(f"PersistentSegmenterConfig.{field}={getattr(self, field)!r}: {allowed}")

        if not isinstance(self.noise, NoisySegmenterConfig):
            fail("noise", "must be a NoisySegmenterConfig")
        bands = tuple(self.distance_bands)
        if any(not b > 0 for b in bands) or list(bands) != sorted(set(bands)):
            fail("distance_bands", "must be increasing positive depths (m)")
        if not isinstance(self.sides, int) or isinstance(self.sides, bool) or not 1 <= self.sides <= 64:
            fail("sides", "must be an integer in [1, 64]")
        if not 0.05 <= self.patch_size <= 5.0:
            fail("patch_size", "must be in [0.05, 5] m")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or not 0 <= self.seed < 2 ** 31:
            fail("seed", "must be an integer in [0, 2^31)")


PERSISTENT_INPUTS: tuple[str, ...] = ("semantic", "depth", "instance", "ray_yaw", "world_pose", "scene")
MAX_INSTANCES = 1024  # instance ids are taken modulo this for the per-frame object statistics


def _mix32(x: jax.Array) -> jax.Array:
    """MurmurHash3's 32-bit finaliser (uint32 -> uint32)."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x85EBCA6B)
    x = x ^ (x >> 13)
    x = x * jnp.uint32(0xC2B2AE35)
    return x ^ (x >> 16)


def _hash_uniform(seed: int, *fields: jax.Array) -> jax.Array:
    """A uniform in [0, 1) (float32) that is a hash of ``seed`` and the int ``fields``
    (broadcast together). Hand-written: a jax.random key per pixel would cost a threefry
    each, and these draws need only be reproducible, not cryptographic."""
    h = jnp.uint32(_mix32(jnp.uint32(seed) + jnp.uint32(0x9E3779B9)))
    for f in fields:
        bits = jax.lax.bitcast_convert_type(jnp.asarray(f, jnp.int32), jnp.uint32)
        h = _mix32(h ^ (bits + jnp.uint32(0x9E3779B9) + (h << 6) + (h >> 2)))
    return (h >> 8).astype(jnp.float32) / float(1 << 24)


def make_persistent_segmenter(config: "PersistentSegmenterConfig | None" = None) -> Segmenter:
    """The persistent segmenter (see the module docstring) as a pure function of one frame;
    the key is ignored. The function's ``reads`` lists the frame entries it needs."""
    cfg = config or PersistentSegmenterConfig()
    noise = cfg.noise
    cdf = jnp.asarray(np.cumsum(confusion_matrix(noise), axis=1), jnp.float32)
    partner = jnp.asarray(np.append(_partners(confusion_matrix(noise)), BACKGROUND).astype(np.int32))
    bands = jnp.asarray(cfg.distance_bands, jnp.float32)
    sector = 2.0 * np.pi / cfg.sides
    clutter = class_id("clutter")

    def segment(frame: Mapping[str, jax.Array], key: "jax.Array | None" = None) -> jax.Array:
        missing = [name for name in PERSISTENT_INPUTS if name not in frame]
        if missing:
            raise ValueError(f"the frame has no {', '.join(missing)}: the persistent segmenter reads "
                             f"{', '.join(PERSISTENT_INPUTS)} (make the env with EnvConfig(privileged_obs=True))")
        semantic, depth = _semantic_and_depth(frame)
        _check_frame(semantic, depth)
        d = _depth2d(depth)
        h, w = semantic.shape
        instance = jnp.asarray(frame["instance"], jnp.int32)
        ray_yaw = jnp.broadcast_to(jnp.asarray(frame["ray_yaw"], jnp.float32), (h, w))
        pose = jnp.asarray(frame["world_pose"], jnp.float32)
        scene = jnp.asarray(frame["scene"], jnp.int32)
        truth = labels_of(semantic)
        # Each object's mean depth and mean bearing over its pixels in this frame.
        ids = jnp.remainder(instance, MAX_INSTANCES).reshape(-1)
        sums = jnp.zeros((MAX_INSTANCES, 4), jnp.float32).at[ids].add(
            jnp.stack([jnp.ones_like(d), d, jnp.cos(ray_yaw), jnp.sin(ray_yaw)], -1).reshape(-1, 4))
        count = jnp.maximum(sums[:, 0], 1.0)
        object_depth = (sums[:, 1] / count)[ids].reshape(h, w)
        object_bearing = jnp.arctan2(sums[:, 3], sums[:, 2])[ids].reshape(h, w)
        # Structure: the world cell of each pixel's hit point (the camera has no pitch, so the
        # horizontal range is the z-depth over the cosine of the column's bearing).
        reach = d / jnp.maximum(jnp.cos(ray_yaw - pose[2]), 1e-3)
        cx = jnp.floor((pose[0] + reach * jnp.cos(ray_yaw)) / cfg.patch_size).astype(jnp.int32)
        cy = jnp.floor((pose[1] + reach * jnp.sin(ray_yaw)) / cfg.patch_size).astype(jnp.int32)
        is_instance = instance > 0
        judged_depth = jnp.where(is_instance, object_depth, d)
        bearing = jnp.where(is_instance, object_bearing, ray_yaw)
        band = jnp.searchsorted(bands, judged_depth, side="right").astype(jnp.int32)
        side = jnp.floor(jnp.remainder(bearing, 2.0 * np.pi) / sector).astype(jnp.int32) % cfg.sides
        # What is seen (an instance, or a structure cell) and from where: one hash per decision.
        kind = jnp.where(is_instance, 1, 2)
        a = jnp.where(is_instance, instance, cx)
        b = jnp.where(is_instance, 0, cy)
        u_err, u_pick = (_hash_uniform(cfg.seed, salt, scene, kind, a, b, band, side) for salt in (1, 2))
        error = noise.error_rate(judged_depth)
        is_object = truth != BACKGROUND
        wrong = is_object & (u_err < error)
        rows = cdf[truth]
        confused = jnp.minimum(jnp.sum(rows <= u_pick[..., None], axis=-1), NUM_LABELS - 1).astype(jnp.int32)
        # A uniform object class from the same draw, for clutter and structure hallucinations.
        any_class = jnp.minimum((u_pick * NUM_OBJECT_CLASSES).astype(jnp.int32), NUM_OBJECT_CLASSES - 1)
        is_clutter = semantic == clutter
        false_clutter = is_clutter & is_instance & (u_err < error * (1.0 - noise.miss_weight))
        false_structure = ~is_instance & (semantic > 0) & (u_err < noise.spurious_rate(d)) & cfg.structure_spurious
        pred = jnp.where(wrong, confused, jnp.where(false_clutter | false_structure, any_class, truth))
        runner = jnp.where(pred != truth, truth, partner[truth])
        conf = noise.confidence(d)
        conf = jnp.where((pred == BACKGROUND) & (truth == BACKGROUND), 1.0, conf)
        return (conf[..., None] * jax.nn.one_hot(pred, NUM_LABELS, dtype=jnp.float32)
                + (1.0 - conf)[..., None] * jax.nn.one_hot(runner, NUM_LABELS, dtype=jnp.float32))

    segment.reads = PERSISTENT_INPUTS
    return segment


def _partners(e: np.ndarray) -> np.ndarray:
    """(C,) the most confusable *object* class of each object class, or background when
    the row has no object mass."""
    obj = e[:NUM_OBJECT_CLASSES, :NUM_OBJECT_CLASSES]
    best = np.argmax(obj, axis=1)
    return np.where(obj.max(axis=1) > 0, best, BACKGROUND)


def _learned(config=None, checkpoint=None) -> Segmenter:
    from ecl_jax.perception.learned import make_learned_segmenter     # imports the detector's model

    if config is not None:
        raise ValueError("the learned segmenter takes no config (its checkpoint holds the model)")
    return make_learned_segmenter(checkpoint)


SEGMENTERS: dict[str, Callable[..., Segmenter]] = {
    "oracle": lambda config=None: oracle,
    "noisy": make_noisy_segmenter,
    "persistent": make_persistent_segmenter,
    "learned": _learned,
}


def register_segmenter(name: str, factory: Callable[..., Segmenter]) -> None:
    """Adds ``factory(config=None) -> segment`` under ``name``."""
    if name in SEGMENTERS:
        raise ValueError(f"segmenter {name!r} is registered twice")
    SEGMENTERS[name] = factory


def make_segmenter(name: str, config=None, checkpoint: "str | None" = None) -> Segmenter:
    """The segmenter ``name`` (``oracle``, ``noisy``, ``persistent``, ``learned`` with
    ``checkpoint``, a fine-tuned detector: :mod:`ecl_jax.perception.learned`, or a registered
    one) built from its ``config`` (``NoisySegmenterConfig`` for noisy,
    ``PersistentSegmenterConfig`` for persistent); unknown names list the valid ones."""
    if name not in SEGMENTERS:
        raise ValueError(f"unknown segmenter {name!r}; valid segmenters are {', '.join(sorted(SEGMENTERS))}")
    if name == "oracle" and config is not None:
        raise ValueError("the oracle segmenter takes no config")
    if name == "learned":
        return SEGMENTERS[name](config, checkpoint)
    if checkpoint is not None:
        raise ValueError(f"checkpoint={checkpoint!r}: only the learned segmenter takes a checkpoint")
    return SEGMENTERS[name](config)


def segmenter_reads(segment: Segmenter) -> tuple[str, ...]:
    """The frame entries ``segment`` reads: its ``reads`` attribute, else semantic and depth."""
    return tuple(getattr(segment, "reads", ("semantic", "depth")))


def label_names() -> tuple[str, ...]:
    """Names of the C + 1 columns of a probability image."""
    return OBJECT_CATEGORIES + ("background",)


def measure(segment: Segmenter, frames: Mapping[str, np.ndarray], key: jax.Array, repeats: int = 1,
            depth_bins=(0.5, 1.5, 2.5, 3.5, 4.5, 5.01)) -> dict:
    """Pixel statistics of ``segment`` on N frames (``frames``: a mapping of (N, ...) arrays,
    with at least ``semantic`` (N, H, W) and ``depth`` (N, H, W[, 1]); every entry is handed
    to the segmenter), each segmented ``repeats`` times with keys split from ``key``.

    Returns numpy arrays: ``confusion`` (C + 1, C + 1) pixel counts of (true label,
    argmax label) and ``confusion_by_bin`` (bins, C + 1, C + 1) the same per depth bin;
    ``bins`` the depth bin edges (m); per bin: ``object_pixels``,
    ``object_error`` (fraction of object pixels whose argmax is wrong), ``missed``
    (fraction of object pixels predicted background), ``background_pixels``,
    ``spurious`` (fraction of background pixels given an object label) and
    ``pixel_accuracy`` (fraction of all pixels whose argmax is right).
    """
    frames = {name: jnp.asarray(value) for name, value in frames.items()}
    semantic, depth = _semantic_and_depth(frames)
    depth = depth.astype(jnp.float32)
    depth = depth[..., 0] if depth.ndim == 4 else depth
    n = semantic.shape[0]
    keys = jax.random.split(key, n * repeats).reshape((n, repeats) + jax.random.split(key, 1).shape[1:])
    bins = jnp.asarray(depth_bins, jnp.float32)
    nbins = len(depth_bins) - 1

    @jax.jit
    def stats(frame, dep, ks):
        truth = labels_of(frame["semantic"])
        pred = jnp.argmax(jax.vmap(lambda k: segment(frame, k))(ks), axis=-1)  # (R, H, W)
        t = jnp.broadcast_to(truth, pred.shape)
        b = jnp.broadcast_to(jnp.clip(jnp.searchsorted(bins, dep, side="right") - 1, 0, nbins - 1), pred.shape)
        conf = jnp.zeros((nbins * NUM_LABELS * NUM_LABELS,), jnp.int32).at[
            ((b * NUM_LABELS + t) * NUM_LABELS + pred).reshape(-1)].add(1)
        obj = t != BACKGROUND

        def per_bin(mask):
            return jnp.zeros(nbins, jnp.int32).at[b.reshape(-1)].add(mask.reshape(-1).astype(jnp.int32))

        return (conf.reshape(nbins, NUM_LABELS, NUM_LABELS), per_bin(obj), per_bin(obj & (pred != t)),
                per_bin(obj & (pred == BACKGROUND)), per_bin(~obj), per_bin(~obj & (pred != BACKGROUND)))

    totals = None
    for i in range(n):
        frame = {name: value[i] for name, value in frames.items()}
        out = [np.asarray(x, np.int64) for x in stats(frame, depth[i], keys[i])]
        totals = out if totals is None else [a + b for a, b in zip(totals, out)]
    by_bin, obj, err, miss, bg, spur = totals
    with np.errstate(invalid="ignore", divide="ignore"):
        return {"confusion": by_bin.sum(axis=0), "confusion_by_bin": by_bin, "bins": np.asarray(depth_bins),
                "object_pixels": obj, "object_error": err / obj, "missed": miss / obj, "background_pixels": bg,
                "spurious": spur / bg,
                "pixel_accuracy": np.trace(by_bin, axis1=1, axis2=2) / by_bin.sum(axis=(1, 2))}


def merge_stats(parts: "list[dict]") -> dict:
    """:func:`measure`'s statistics of several runs (same depth bins) as one: the counts summed,
    the rates taken over the sums (e.g. one run per seed of a persistent segmenter)."""
    obj = sum(p["object_pixels"] for p in parts)
    bg = sum(p["background_pixels"] for p in parts)
    by_bin = sum(p["confusion_by_bin"] for p in parts)
    count = lambda rate, pixels: sum(np.nan_to_num(p[rate]) * p[pixels] for p in parts)
    with np.errstate(invalid="ignore", divide="ignore"):
        return {"confusion": by_bin.sum(axis=0), "confusion_by_bin": by_bin, "bins": parts[0]["bins"],
                "object_pixels": obj, "object_error": count("object_error", "object_pixels") / obj,
                "missed": count("missed", "object_pixels") / obj, "background_pixels": bg,
                "spurious": count("spurious", "background_pixels") / bg,
                "pixel_accuracy": np.trace(by_bin, axis1=1, axis2=2) / by_bin.sum(axis=(1, 2))}


def recall_at(stats: dict, depths=(1.0, 2.0, 4.0)) -> dict[float, np.ndarray]:
    """Per-label recall, (C + 1,) per depth: the fraction of a label's pixels in the depth bin
    of :func:`measure`'s ``stats`` that holds ``depth`` whose argmax is that label (nan where
    the bin has none of it)."""
    bins = stats["bins"]
    out = {}
    for depth in depths:
        b = int(np.clip(np.searchsorted(bins, depth, side="right") - 1, 0, len(bins) - 2))
        conf = stats["confusion_by_bin"][b].astype(np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[depth] = np.diag(conf) / conf.sum(axis=1)
    return out



def format_stats(stats: dict, cfg: "NoisySegmenterConfig | None" = None) -> str:
    """A text report of :func:`measure`'s statistics (with the configured rates when ``cfg`` is given)."""
    bins = stats["bins"]
    lines = ["depth bin (m)   object px   error   (config)   missed   background px   spurious   pixel acc."]
    for b in range(len(bins) - 1):
        mid = 0.5 * (bins[b] + bins[b + 1])
        want = f"{float(cfg.error_rate(mid)):8.3f}" if cfg is not None else "       -"
        lines.append(f"{bins[b]:4.1f} - {bins[b + 1]:4.1f}     {stats['object_pixels'][b]:9d}   "
                     f"{stats['object_error'][b]:5.3f}   {want}   {stats['missed'][b]:6.3f}   "
                     f"{stats['background_pixels'][b]:13d}   {stats['spurious'][b]:8.4f}   "
                     f"{stats['pixel_accuracy'][b]:10.3f}")
    conf_all = stats["confusion"]
    lines.append(f"pixel accuracy over all depths: {np.trace(conf_all) / max(conf_all.sum(), 1):.3f}")
    recalls = recall_at(stats)
    lines += ["", "recall by label at 1, 2 and 4 m (pixels of the depth bin holding that depth):",
              "label          " + " ".join(f"{d:>6.0f} m" for d in recalls)]
    for k, name in enumerate(label_names()):
        values = [recalls[d][k] for d in recalls]
        if all(np.isnan(v) for v in values):
            continue
        lines.append(f"{name[:13]:13s}  " + " ".join("     -  " if np.isnan(v) else f"{v:8.3f}" for v in values))
    names = label_names()
    conf = stats["confusion"].astype(np.float64)
    rows = conf / np.maximum(conf.sum(axis=1, keepdims=True), 1)
    short = [n[:6] for n in names]
    lines += ["", "confusion, % of each true label's pixels (rows true, columns argmax):",
              "true \\ pred    " + " ".join(f"{s:>6}" for s in short)]
    for k, name in enumerate(names):
        if conf[k].sum() == 0:
            continue
        lines.append(f"{name[:13]:13s}  " + " ".join(f"{100 * v:6.1f}" for v in rows[k]))
    return "\n".join(lines)
