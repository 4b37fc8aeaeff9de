"""The linear probe of ecl_jax.pretrain.probe: AP against hand-computed values, the probe
against features that do and do not carry the labels, and the random-walk frames it reads."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from ecl_jax.perception.segmenter import NUM_OBJECT_CLASSES
from ecl_jax.pretrain import build_env, tiny_config
from ecl_jax.pretrain.probe import average_precision, collect_probe_frames, probe


def test_average_precision_hand_computed():
    # Ranked: + - + -  -> precisions at the positives 1/1 and 2/3.
    assert average_precision(np.array([0.9, 0.8, 0.7, 0.6]), np.array([1, 0, 1, 0], bool)) == pytest.approx(5 / 6)
    # Ranked: - + + -> 1/2 and 2/3; the order of the inputs does not matter.
    assert average_precision(np.array([0.2, 0.9, 0.5]), np.array([1, 0, 1], bool)) == pytest.approx((1 / 2 + 2 / 3) / 2)
    assert average_precision(np.arange(5.0), np.arange(5) >= 3) == 1.0
    assert np.isnan(average_precision(np.arange(3.0), np.zeros(3, bool)))
    with pytest.raises(ValueError, match="scores"):
        average_precision(np.arange(3.0), np.zeros(4, bool))


def test_probe_finds_labels_that_features_carry():
    rng = np.random.default_rng(0)
    labels = rng.random((600, 5)) < 0.3
    carried = labels @ rng.normal(size=(5, 16)) + 0.1 * rng.normal(size=(600, 16))
    unrelated = rng.normal(size=(600, 16))
    train, test = slice(0, 400), slice(400, 600)
    good = probe(carried[train], labels[train], carried[test], labels[test])
    bad = probe(unrelated[train], labels[train], unrelated[test], labels[test])
    assert good["map"] > 0.95, good
    assert abs(bad["map"] - bad["prevalence"]) < 0.12 and good["map"] > bad["map"] + 0.4, bad
    np.testing.assert_array_equal(good["positives"], labels[test].sum(0))


def test_collect_probe_frames_shapes_counts_and_determinism():
    cfg = tiny_config()
    env = build_env(cfg)
    key = jax.random.key(3)
    rgb, counts = collect_probe_frames(env, num_envs=2, steps=12, stride=3, key=key)
    h, w = cfg.env.height, cfg.env.width
    assert rgb.shape == (2 * 4, h, w, 3) and rgb.dtype == np.uint8
    assert counts.shape == (8, NUM_OBJECT_CLASSES)
    assert (counts >= 0).all() and (counts.sum(1) <= h * w).all() and counts.sum() > 0
    again = collect_probe_frames(env, num_envs=2, steps=12, stride=3, key=key)
    np.testing.assert_array_equal(again[0], rgb)
    np.testing.assert_array_equal(again[1], counts)
    with pytest.raises(ValueError, match="stride"):
        collect_probe_frames(env, num_envs=2, steps=2, stride=3, key=key)
    with pytest.raises(ValueError, match="num_envs"):
        collect_probe_frames(env, num_envs=0, steps=2, stride=1, key=key)
