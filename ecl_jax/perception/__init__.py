"""Segmenter models: per-pixel class probabilities (C object classes + background).

    segment = make_segmenter("noisy")                  # or "oracle", "persistent"
    probs = jax.vmap(segment)(obs, keys)               # obs: the env's batched observation; (B, H, W, C + 1)
    segment = make_segmenter("learned", checkpoint="runs/recog/ecl")   # a fine-tuned detector

Column layout, error model and statistics are in :mod:`ecl_jax.perception.segmenter`; the
learned instance segmenter (CenterNet boxes, CondInst masks, a semantic head on F_theta) in
:mod:`ecl_jax.perception.detector`, its targets and losses in :mod:`~ecl_jax.perception.targets`
and :mod:`~ecl_jax.perception.losses`, COCO AP in :mod:`~ecl_jax.perception.coco`.
"""

from ecl_jax.perception.detector import (
    DETECTION_CLASSES,
    Detector,
    DetectorConfig,
    decode,
    load_detector,
    save_detector,
)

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
    "DETECTION_CLASSES",
    "Detector",
    "DetectorConfig",
    "NUM_LABELS",
    "NUM_OBJECT_CLASSES",
    "NoisySegmenterConfig",
    "PersistentSegmenterConfig",
    "Segmenter",
    "confusion_matrix",
    "decode",
    "expected_confusion",
    "format_stats",
    "label_names",
    "labels_of",
    "load_detector",
    "make_noisy_segmenter",
    "make_persistent_segmenter",
    "make_segmenter",
    "measure",
    "merge_stats",
    "oracle",
    "recall_at",
    "register_segmenter",
    "save_detector",
    "segmenter_reads",
]
