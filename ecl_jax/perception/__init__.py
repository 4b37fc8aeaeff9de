"""Segmenter models: per-pixel class probabilities (C object classes + background).

    segment = make_segmenter("noisy")                  # or "oracle", "persistent"
    probs = jax.vmap(segment)(obs, keys)               # obs: the env's batched observation; (B, H, W, C + 1)

Column layout, error model and statistics are in :mod:`ecl_jax.perception.segmenter`.
"""

from ecl_jax.perception.segmenter import (
    BACKGROUND,
    NUM_LABELS,
    NUM_OBJECT_CLASSES,
    NoisySegmenterConfig,
    PersistentSegmenterConfig,
    Segmenter,
    confusion_matrix,
    expected_confusion,
    format_stats,
    label_names,
    labels_of,
    make_noisy_segmenter,
    make_persistent_segmenter,
    make_segmenter,
    measure,
    merge_stats,
    oracle,
    recall_at,
    register_segmenter,
    segmenter_reads,
)

__all__ = [
    "BACKGROUND",
    "NUM_LABELS",
    "NUM_OBJECT_CLASSES",
    "NoisySegmenterConfig",
    "PersistentSegmenterConfig",
    "Segmenter",
    "confusion_matrix",
    "expected_confusion",
    "format_stats",
    "label_names",
    "labels_of",
    "make_noisy_segmenter",
    "make_persistent_segmenter",
    "make_segmenter",
    "measure",
    "merge_stats",
    "oracle",
    "recall_at",
    "register_segmenter",
    "segmenter_reads",
]
