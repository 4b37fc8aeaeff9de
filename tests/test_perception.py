"""Segmenters: the oracle is the truth; the noisy one errs as configured, in blobs, deterministically."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ecl_jax.perception import (
    BACKGROUND,
    NUM_LABELS,
    NoisySegmenterConfig,
    PersistentSegmenterConfig,
    confusion_matrix,
    labels_of,
    make_segmenter,
    measure,
    oracle,
)
from ecl_jax.scenes.classes import CLASS_NAMES, OBJECT_CATEGORIES, class_id

H = W = 32


def _object_label(name: str) -> int:
    return OBJECT_CATEGORIES.index(name)


def test_oracle_reproduces_ground_truth_exactly():
    rng = np.random.default_rng(0)
    semantic = rng.integers(0, len(CLASS_NAMES), (H, W)).astype(np.int32)
    probs = np.asarray(jax.jit(oracle)({"semantic": semantic, "depth": np.full((H, W, 1), 2.0, np.float32)},
                                       jax.random.PRNGKey(0)))
    assert probs.shape == (H, W, NUM_LABELS) and probs.dtype == np.float32
    # Independent reference: names -> labels by hand.
    expected = np.array([[OBJECT_CATEGORIES.index(CLASS_NAMES[c]) if CLASS_NAMES[c] in OBJECT_CATEGORIES
                          else BACKGROUND for c in row] for row in semantic])
    np.testing.assert_array_equal(probs.argmax(-1), expected)
    np.testing.assert_array_equal(probs, np.eye(NUM_LABELS, dtype=np.float32)[expected])
    for name in ("void", "floor", "wall", "ceiling"):
        assert int(labels_of(jnp.asarray(class_id(name)))) == BACKGROUND


def _two_class_frame(depth: float):
    """Left half floor, right half chair, at a constant depth."""
    semantic = np.full((H, W), class_id("chair"), np.int32)
    semantic[:, : W // 2] = class_id("floor")
    return semantic, np.full((H, W), depth, np.float32)


def test_noisy_error_grows_with_distance_as_configured():
    cfg = NoisySegmenterConfig(error_near=0.05, error_far=0.5, near_depth=1.0, far_depth=5.0)
    segment = make_segmenter("noisy", cfg)
    depths = (1.0, 3.0, 5.0)
    frames = [_two_class_frame(d) for d in depths]
    stats = measure(segment, {"semantic": np.stack([f[0] for f in frames]), "depth": np.stack([f[1] for f in frames])},
                    jax.random.PRNGKey(0), repeats=64, depth_bins=(0.0, 2.0, 4.0, 6.0))
    expected = [0.05 + (0.5 - 0.05) * (d - 1.0) / 4.0 for d in depths]  # the configured ramp
    # Errors are per blob (blob side 4 px: about 32 blobs in the chair half), so allow 4 sigma of that count.
    for got, want in zip(stats["object_error"], expected):
        sigma = np.sqrt(want * (1 - want) / (64 * 32))
        assert abs(got - want) < 4 * sigma + 0.01, (got, want)
    assert stats["object_error"][0] < stats["object_error"][1] < stats["object_error"][2]
    # Confusions of a chair follow the configured structure: miss share, couch (its similar partner) and table.
    conf = stats["confusion"].astype(np.float64)
    chair = _object_label("chair")
    wrong = conf[chair].copy()
    wrong[chair] = 0
    share = wrong / wrong.sum()
    partners = {"couch": 1.0, "table": 0.4}  # DEFAULT_SIMILAR entries that involve chair
    rest = 1.0 - cfg.miss_weight - cfg.uniform_weight
    for name, w in partners.items():
        want = rest * w / sum(partners.values()) + cfg.uniform_weight / (len(OBJECT_CATEGORIES) - 1)
        assert abs(share[_object_label(name)] - want) < 0.06, (name, share[_object_label(name)], want)
    assert abs(share[BACKGROUND] - cfg.miss_weight) < 0.06
    np.testing.assert_allclose(confusion_matrix(cfg)[chair, _object_label("couch")],
                               rest / 1.4 + cfg.uniform_weight / 12, rtol=1e-9)


def test_noisy_errors_come_in_blobs_and_are_deterministic():
    segment = jax.jit(make_segmenter("noisy", NoisySegmenterConfig(error_near=0.4, error_far=0.4)))
    semantic, depth = _two_class_frame(2.0)
    a = np.asarray(segment({"semantic": semantic, "depth": depth}, jax.random.PRNGKey(3)))
    np.testing.assert_array_equal(a, np.asarray(segment({"semantic": semantic, "depth": depth}, jax.random.PRNGKey(3))))
    assert not np.array_equal(a, np.asarray(segment({"semantic": semantic, "depth": depth}, jax.random.PRNGKey(4))))
    np.testing.assert_allclose(a.sum(-1), 1.0, atol=1e-6)
    # Spatial coherence: a wrong pixel's right-hand neighbour (inside the chair) is wrong far more often than 0.4.
    same, total = 0, 0
    for seed in range(20):
        pred = np.asarray(segment({"semantic": semantic, "depth": depth}, jax.random.PRNGKey(seed))).argmax(-1)
        wrong = pred != _object_label("chair")
        left, right = wrong[:, W // 2:-1], wrong[:, W // 2 + 1:]
        same += np.sum(left & right)
        total += np.sum(left)
    assert same / total > 0.75
    # The predicted class keeps the configured confidence at this depth; the rest goes to one runner-up.
    top = np.sort(a, axis=-1)[..., ::-1]
    obj = semantic == class_id("chair")
    cfg = NoisySegmenterConfig()
    np.testing.assert_allclose(top[obj, 0], float(cfg.confidence(2.0)), atol=1e-6)
    np.testing.assert_allclose(top[obj, 0] + top[obj, 1], 1.0, atol=1e-6)


def test_spurious_blobs_appear_on_background_only_when_configured():
    semantic = np.full((H, W), class_id("wall"), np.int32)
    depth = np.full((H, W), 5.0, np.float32)
    off = make_segmenter("noisy", NoisySegmenterConfig(spurious_near=0.0, spurious_far=0.0))
    on = make_segmenter("noisy", NoisySegmenterConfig(spurious_near=0.3, spurious_far=0.3))
    keys = jax.random.PRNGKey(1)
    none = measure(off, {"semantic": semantic[None], "depth": depth[None]}, keys, repeats=8)
    some = measure(on, {"semantic": semantic[None], "depth": depth[None]}, keys, repeats=8)
    assert np.nansum(none["spurious"]) == 0.0
    assert 0.01 < np.nanmax(some["spurious"]) < 0.3


def _object_grid_frame(depth: float, bearing: float, cls: str = "chair", scene: int = 0, block: int = 2):
    """A frame of (H / block)^2 objects of class ``cls``, instances 1.., each a block of pixels at
    ``depth``, all seen along the world bearing ``bearing`` (every column's ``ray_yaw``)."""
    n = H // block
    instance = 1 + np.arange(n * n, dtype=np.int32).reshape(n, n).repeat(block, 0).repeat(block, 1)
    return {"semantic": np.full((H, W), class_id(cls), np.int32), "depth": np.full((H, W, 1), depth, np.float32),
            "instance": instance, "ray_yaw": np.full(W, bearing, np.float32),
            "world_pose": np.array([0.0, 0.0, bearing], np.float32), "scene": np.int32(scene)}


def _wrong_objects(segment, frame) -> np.ndarray:
    """(objects,) bool: the argmax label of each object's pixels is not its class (all its pixels agree)."""
    pred = np.asarray(segment(frame, jax.random.PRNGKey(0))).argmax(-1)
    truth = OBJECT_CATEGORIES.index(CLASS_NAMES[int(frame["semantic"][0, 0])])
    per_object = [np.unique(pred[frame["instance"] == k]) for k in np.unique(frame["instance"])]
    assert all(p.size == 1 for p in per_object)  # an object is judged whole
    return np.array([p[0] != truth for p in per_object])


def test_persistent_segmenter_repeats_a_view_and_redraws_from_another_side():
    cfg = PersistentSegmenterConfig()
    segment = jax.jit(make_segmenter("persistent", cfg))
    frame = _object_grid_frame(2.5, bearing=0.3)
    a = np.asarray(segment(frame, jax.random.PRNGKey(1)))
    np.testing.assert_array_equal(a, np.asarray(segment(frame, jax.random.PRNGKey(2))))  # same view, same mistakes
    np.testing.assert_allclose(a.sum(-1), 1.0, atol=1e-6)
    # Each object errs with the configured rate at its depth (256 objects: 4 sigma of that count).
    want = float(cfg.noise.error_rate(2.5))
    here = _wrong_objects(segment, frame)
    assert abs(here.mean() - want) < 4 * np.sqrt(want * (1 - want) / here.size), (here.mean(), want)
    # From the opposite side the draws are new: the objects wrong from both sides are about want^2.
    there = _wrong_objects(segment, _object_grid_frame(2.5, bearing=0.3 + np.pi))
    assert not np.array_equal(here, there)
    both = np.mean(here & there)
    assert abs(both - want ** 2) < 4 * np.sqrt(want ** 2 * (1 - want ** 2) / here.size), (both, want ** 2)
    # Coming closer within the band (1.5-3 m) only corrects: what is wrong at 1.6 m was wrong at 2.9 m.
    near, far = (_wrong_objects(segment, _object_grid_frame(d, bearing=0.3)) for d in (1.6, 2.9))
    assert np.all(far[near]) and far.sum() > near.sum()
    # Another scene, other objects: other draws.
    assert not np.array_equal(here, _wrong_objects(segment, _object_grid_frame(2.5, 0.3, scene=1)))


def test_persistent_segmenter_takes_clutter_for_objects_and_walls_only_when_asked():
    noise = NoisySegmenterConfig(spurious_near=0.3, spurious_far=0.3)
    raw = make_segmenter("persistent", PersistentSegmenterConfig(noise=noise))
    segment = jax.jit(raw)
    # Clutter, background to the segmenter, is judged whole and labelled an object with e(d) (1 - miss).
    clutter = _object_grid_frame(3.0, 1.0, cls="clutter")
    pred = np.asarray(segment(clutter, None)).argmax(-1)
    labelled = np.array([pred[clutter["instance"] == k][0] != BACKGROUND for k in np.unique(clutter["instance"])])
    want = float(noise.error_rate(3.0)) * (1 - noise.miss_weight)
    assert abs(labelled.mean() - want) < 4 * np.sqrt(want * (1 - want) / labelled.size), (labelled.mean(), want)
    # A wall 3 m ahead across a 70 degree view: no object labels, unless structure hallucinations are
    # on; then 0.5 m cells of it, some taken for objects, most not.
    wall = dict(clutter, semantic=np.full((H, W), class_id("wall"), np.int32), instance=np.zeros((H, W), np.int32),
                ray_yaw=(1.0 + np.linspace(0.6, -0.6, W)).astype(np.float32))
    assert np.all(np.asarray(segment(wall, None)).argmax(-1) == BACKGROUND)
    spurious = jax.jit(make_segmenter("persistent", PersistentSegmenterConfig(noise=noise, structure_spurious=True)))
    cells = np.asarray(spurious(wall, None)).argmax(-1) != BACKGROUND
    assert 0.05 < cells.mean() < 0.7 and np.all(cells == cells[:1])  # a cell's pixels share their column's fate
    with pytest.raises(ValueError, match="instance.*privileged_obs=True"):
        raw({"semantic": wall["semantic"], "depth": wall["depth"]}, None)
    with pytest.raises(ValueError, match="PersistentSegmenterConfig.distance_bands"):
        PersistentSegmenterConfig(distance_bands=(3.0, 1.5))
    assert PersistentSegmenterConfig.from_dict({"noise": {"error_far": 0.3}, "sides": 8}).noise.error_far == 0.3


def test_bad_segmenter_input_raises():
    with pytest.raises(ValueError, match="unknown segmenter 'mask_rcnn'.*noisy, oracle"):
        make_segmenter("mask_rcnn")
    with pytest.raises(ValueError, match=r"NoisySegmenterConfig.error_far=1.5: must be in \[0, 1\]"):
        NoisySegmenterConfig(error_far=1.5)
    with pytest.raises(ValueError, match="NoisySegmenterConfig.similar"):
        NoisySegmenterConfig(similar=(("chair", "sofa", 1.0),))
    with pytest.raises(ValueError, match="depth.shape"):
        oracle({"semantic": np.zeros((4, 4), np.int32), "depth": np.zeros((4, 5), np.float32)})


def test_segmenter_stats_summary_is_hand_computed_accuracy_and_recall():
    """segmenter_stats.py's JSON: overall pixel accuracy from the confusion matrix, each label's
    recall in the depth bin holding 1, 2 and 4 m, None where a bin holds none of a label."""
    import segmenter_stats

    labels = len(OBJECT_CATEGORIES) + 1
    bins = np.asarray([0.5, 1.5, 2.5, 3.5, 4.5, 5.01])
    by_bin = np.zeros((5, labels, labels), np.int64)
    by_bin[0, 0, 0], by_bin[0, 0, 1] = 3, 1              # chair at 1 m: 3 of 4 right
    by_bin[1, 0, 0], by_bin[1, -1, -1] = 2, 6            # chair at 2 m: 2 of 2; background 6 of 6
    by_bin[3, 1, 0], by_bin[3, 1, 1] = 1, 1              # couch at 4 m: 1 of 2
    stats = {"confusion": by_bin.sum(0), "confusion_by_bin": by_bin, "bins": bins,
             "pixel_accuracy": np.zeros(5)}
    out = segmenter_stats.summary(stats, {"segmenter": "test"})
    assert out["pixel_accuracy"] == pytest.approx(12 / 14)
    chair, couch = OBJECT_CATEGORIES[0], OBJECT_CATEGORIES[1]
    assert out["recall"]["1 m"][chair] == pytest.approx(0.75) and out["recall"]["2 m"][chair] == 1.0
    assert out["recall"]["4 m"][couch] == 0.5 and out["recall"]["1 m"][couch] is None
    assert out["recall"]["2 m"]["background"] == 1.0 and out["bins_m"] == list(bins)


def test_segmenter_stats_refuses_house_seeds_of_another_count():
    """segmenter_stats.py --split passes the split's scene seeds; a list that does not hold
    ``num_houses`` seeds is refused before any house is generated."""
    import segmenter_stats

    with pytest.raises(ValueError, match="num_houses=2"):
        segmenter_stats.render_frames(2, 4, 8, 8, house_seeds=[1])
