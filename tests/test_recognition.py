"""Learned recognition: COCO AP through pycocotools, instances from hand-built renderer images,
backbone checkpoints that do not fit, a tiny fine-tune, the learned segmenter, SimCLR's loss."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ecl_jax.perception import NUM_LABELS, make_segmenter, oracle
from ecl_jax.perception.coco import evaluate
from ecl_jax.perception.detector import DETECTION_CLASSES, DetectorConfig, save_detector
from ecl_jax.perception.targets import frame_targets, instance_slots, slot_boxes, slot_masks
from ecl_jax.scenes.classes import OBJECT_CATEGORIES, class_id

# The fine-tuning test's detector (tiny_config at 32x32, narrower heads, RGB-D): one init compile.
TINY = {"width": 8, "num_groups": 4, "stage_sizes": (1, 1), "small_stem": True, "neck_width": 8,
        "head_width": 8, "top_k": 16, "in_channels": 4}
HW = (32, 32)


def _random_instances(rng, frames: int, size: int = 32):
    truth = []
    for _ in range(frames):
        objs = []
        for _ in range(int(rng.integers(1, 4))):
            mask = np.zeros((size, size), bool)
            y, x = rng.integers(0, size - 8, 2)
            mask[y:y + rng.integers(3, 8), x:x + rng.integers(3, 8)] = True
            objs.append({"class": int(rng.integers(0, len(DETECTION_CLASSES))), "mask": mask})
        truth.append(objs)
    return truth


def _box(mask):
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    return (cols[0], rows[0], cols[-1] + 1, rows[-1] + 1)


def test_coco_ap_is_one_for_perfect_predictions_and_near_zero_for_shuffled_ones():
    rng = np.random.default_rng(0)
    truth = _random_instances(rng, 40)
    perfect = [[{"class": o["class"], "score": 0.9, "box": _box(o["mask"]), "mask": o["mask"]} for o in f]
               for f in truth]
    scores = evaluate(truth, perfect, (32, 32))
    for iou_type in ("bbox", "segm"):
        assert scores[iou_type]["AP"] == pytest.approx(1.0)
        assert scores[iou_type]["AP50"] == pytest.approx(1.0) and scores[iou_type]["AP75"] == pytest.approx(1.0)
        for name, row in scores[iou_type]["per_class"].items():
            present = any(o["class"] == DETECTION_CLASSES.index(name) for f in truth for o in f)
            assert row["AP"] == pytest.approx(1.0) if present else np.isnan(row["AP"])
    # Each frame gets another frame's predictions: boxes and masks land on nothing.
    shuffled = [perfect[(i + 7) % len(perfect)] for i in range(len(perfect))]
    scores = evaluate(truth, shuffled, (32, 32))
    assert scores["bbox"]["AP"] < 0.1 and scores["segm"]["AP"] < 0.1
    # A right box with the wrong class scores nothing either; no detections score 0.
    wrong = [[dict(d, **{"class": (d["class"] + 1) % len(DETECTION_CLASSES)}) for d in f] for f in perfect]
    assert evaluate(truth, wrong, (32, 32))["segm"]["AP"] == 0.0
    assert evaluate(truth, [[] for _ in truth], (32, 32))["bbox"]["AP"] == 0.0


def test_instances_boxes_masks_and_targets_from_hand_built_images():
    h, w = 16, 16
    instance = np.zeros((h, w), np.int32)
    semantic = np.full((h, w), class_id("floor"), np.int32)

    def put(rows, cols, inst, name):
        instance[rows, cols] = inst
        semantic[rows, cols] = class_id(name)

    put(slice(0, 8), slice(0, 8), 2, "tv")             # 64 px
    put(slice(8, 12), slice(4, 8), 3, "chair")         # two parts split by a table: 16 + 8 px
    put(slice(8, 12), slice(8, 10), 7, "table")        # a distractor: never a slot
    put(slice(8, 12), slice(10, 12), 3, "chair")
    put(slice(14, 16), slice(0, 2), 5, "couch")        # 4 px: under min_pixels
    slots, slot_class = jax.jit(lambda i, s: instance_slots(i, s, 4, 5, 9))(instance, semantic)
    slots, slot_class = np.asarray(slots), np.asarray(slot_class)
    goal = {n: DETECTION_CLASSES.index(n) for n in ("tv", "chair")}
    np.testing.assert_array_equal(slot_class, [goal["tv"], goal["chair"], -1, -1])
    expected = np.zeros((h, w), np.uint8)
    expected[instance == 2], expected[instance == 3] = 1, 2
    np.testing.assert_array_equal(slots, expected)
    boxes, nonempty = slot_boxes(slot_masks(jnp.asarray(slots), 4))
    np.testing.assert_array_equal(np.asarray(nonempty), [True, True, False, False])
    # Pixel edges: the chair spans columns 4..11 (the table's columns inside) and rows 8..11.
    np.testing.assert_array_equal(np.asarray(boxes)[:2], [[0, 0, 8, 8], [4, 8, 12, 12]])

    t = jax.jit(lambda s, c: frame_targets(s, c, 4))(slots, slot_class)
    np.testing.assert_array_equal(np.asarray(t["valid"]), [True, True, False, False])
    # Centres (4, 4) and (8, 10) px are cells (1, 1) and (2, 2) at stride 4 (row, column).
    np.testing.assert_array_equal(np.asarray(t["cells"])[:2], [[1, 1], [2, 2]])
    np.testing.assert_allclose(np.asarray(t["offset"])[:2], [[0.0, 0.0], [0.0, 0.5]])
    np.testing.assert_allclose(np.asarray(t["size"])[:2], [[2.0, 2.0], [2.0, 1.0]])
    heat, centres = np.asarray(t["heatmap"]), np.asarray(t["centres"])
    assert heat[1, 1, goal["tv"]] == 1.0 and heat[2, 2, goal["chair"]] == 1.0
    assert np.argwhere(centres).tolist() == [[1, 1, goal["tv"]], [2, 2, goal["chair"]]]
    assert heat[..., [k for k in range(len(DETECTION_CLASSES)) if k not in goal.values()]].max() == 0.0
    # The chair's share of each 4x4 cell: all of cell (2, 1), half of (2, 2) (the table beside it).
    masks = np.asarray(t["masks"])
    np.testing.assert_allclose(masks[1, 2, 1:4], [1.0, 0.5, 0.0])
    np.testing.assert_allclose(masks[0, :2, :2], 1.0)
    assert masks[1].sum() * 16 == 24 and masks[2:].sum() == 0


def _save_f_theta(path, **fields):
    from ecl_jax.pretrain.encoders import save_encoder
    from ecl_jax.pretrain.network import VisualEncoder

    module = VisualEncoder(**{"resnet": "resnet18", "width": 8, "num_groups": 4, "small_stem": True,
                              "stage_sizes": (1, 1), "grid": 2, **fields})
    variables = jax.eval_shape(module.init, jax.random.key(0), jnp.zeros((1, *HW, 4)))
    variables = jax.tree.map(lambda s: np.full(s.shape, 0.5, s.dtype), variables)
    save_encoder(str(path), module, variables)


def test_backbone_loading_refuses_a_checkpoint_that_does_not_fit(tmp_path):
    from ecl_jax.recognition.backbones import check_backbone, init_detector, load_backbone

    _save_f_theta(tmp_path / "rgbd")
    config = DetectorConfig(**TINY)
    loaded = load_backbone(f"ecl:{tmp_path / 'rgbd'}")
    variables = init_detector(config, jax.random.key(1), HW, loaded)
    kernel = variables["params"]["backbone"]["trunk"]["stem"]["kernel"]
    np.testing.assert_array_equal(np.asarray(kernel), 0.5)            # F_theta's weights, not the random ones
    assert not np.allclose(np.asarray(variables["params"]["heatmap_out"]["kernel"]), 0.5)
    with pytest.raises(ValueError, match=r"width=8 where the detector's backbone has 16"):
        check_backbone(DetectorConfig(**{**TINY, "width": 16}), *loaded[:2], HW)
    with pytest.raises(ValueError, match=r"input channels 4 \(RGB-D\) where the detector takes 3 \(RGB\)"):
        check_backbone(DetectorConfig(**{**TINY, "in_channels": 3}), *loaded[:2], HW)
    with pytest.raises(ValueError, match=r"resnet='resnet18' where the detector's backbone has 'resnet50'"):
        check_backbone(DetectorConfig(**{**TINY, "resnet": "resnet50"}), *loaded[:2], HW)
    _save_f_theta(tmp_path / "bf16", dtype="bfloat16")
    with pytest.raises(ValueError, match=r"dtype='bfloat16' where the detector's backbone has 'float32'"):
        init_detector(config, jax.random.key(1), HW, load_backbone(f"simclr:{tmp_path / 'bf16'}"))
    with pytest.raises(ValueError, match="holds no F_theta"):
        load_backbone(f"ecl:{tmp_path / 'nothing'}")
    with pytest.raises(ValueError, match="must be scratch, ecl:PATH or simclr:PATH"):
        load_backbone("imagenet:x")


def _rectangle_frames(n: int, size: int = 32, seed: int = 0) -> dict:
    """Frames whose instances are rectangles coloured by class on a grey floor."""
    from ecl_jax.perception.segmenter import BACKGROUND

    rng = np.random.default_rng(seed)
    colours = rng.integers(0, 256, (len(DETECTION_CLASSES), 3))
    rgb = np.full((n, size, size, 3), 128, np.uint8)
    slots = np.zeros((n, size, size), np.uint8)
    slot_class = np.full((n, 4), -1, np.int8)
    labels = np.full((n, size, size), BACKGROUND, np.uint8)
    for i in range(n):
        for m in range(2):
            y, x = rng.integers(0, size - 10, 2)
            k = int(rng.integers(0, len(DETECTION_CLASSES)))
            rows, cols = slice(y, y + rng.integers(4, 10)), slice(x, x + rng.integers(4, 10))
            rgb[i, rows, cols], slots[i, rows, cols], labels[i, rows, cols] = colours[k], m + 1, k
            slot_class[i, m] = k                                       # the second may cover the first
    depth = np.where(slots[..., None] > 0, 100, 200).astype(np.uint8)
    return {"rgb": rgb, "depth": depth, "labels": labels, "slots": slots, "slot_class": slot_class}


def test_a_tiny_fine_tune_lowers_the_loss():
    from ecl_jax.recognition.backbones import init_detector
    from ecl_jax.recognition.config import detector_config, tiny_config
    from ecl_jax.recognition.finetune import TrainState, device_frames, make_optimizer, make_train_chunk
    from ecl_jax.rl.configs import override_config

    cfg = override_config(tiny_config(), {"model.neck_width": 8, "model.head_width": 8, "backbone.rgbd": True,
                                          "train.steps": 48, "train.chunk": 24, "train.batch_size": 8,
                                          "train.lr": 5e-3})
    config = detector_config(cfg, HW)
    assert config == DetectorConfig(**TINY)
    optimizer = make_optimizer(cfg)
    params = init_detector(config, jax.random.key(0), HW)["params"]
    state = TrainState(step=jnp.zeros((), jnp.int32), params=params, opt_state=optimizer.init(params),
                       key=jax.random.key(1))
    chunk = make_train_chunk(config, cfg, optimizer)
    data = device_frames(_rectangle_frames(64), config.rgbd)
    state, first = chunk(state, data)
    state, last = chunk(state, data)
    first, last = jax.device_get((first, last))
    assert int(state.step) == 48
    for values in (first, last):
        assert all(np.all(np.isfinite(v)) for v in values.values())
    assert np.mean(last["loss"][-8:]) < 0.7 * np.mean(first["loss"][:8])
    for term in ("loss/heatmap", "loss/semantic"):
        assert np.mean(last[term]) < np.mean(first[term])


def test_goal_fraction_draws_that_share_of_each_batch_from_frames_holding_a_goal_instance(tmp_path):
    from ecl_jax.recognition.config import tiny_config, validate
    from ecl_jax.recognition.finetune import batch_index, device_frames, goal_batch_size, train_and_evaluate
    from ecl_jax.rl.configs import override_config

    frames = _rectangle_frames(10)
    frames["slot_class"][[0, 1, 2, 4, 5, 6, 8, 9]] = -1               # goal instances in frames 3 and 7 only
    data = device_frames(frames, rgbd=False, goal_frames=True)
    np.testing.assert_array_equal(data["goal_frames"], [3, 7])
    cfg = override_config(tiny_config(), {"train.batch_size": 16, "train.goal_fraction": 0.5})
    assert goal_batch_size(cfg) == 8
    picks = np.stack([np.asarray(batch_index(data, jax.random.key(k), 16, 8)) for k in range(8)])
    assert set(picks[:, :8].ravel()) == {3, 7}                         # the goal half
    assert len(set(picks[:, 8:].ravel())) > 5                         # the rest from all ten frames
    assert set(np.asarray(batch_index(data, jax.random.key(0), 16)).ravel()) - {3, 7}   # 0: all frames alike
    with pytest.raises(ValueError, match="train.goal_fraction"):
        validate(override_config(tiny_config(), {"train.goal_fraction": 1.5}))
    frames["slot_class"][:] = -1
    with pytest.raises(ValueError, match="no training frame holds a goal-category instance"):
        train_and_evaluate(cfg, frames, {}, "scratch", str(tmp_path))


def test_label_weights_and_the_weighted_semantic_loss_by_hand():
    from ecl_jax.perception.losses import label_weights, semantic_loss
    from ecl_jax.recognition.config import tiny_config, validate
    from ecl_jax.recognition.finetune import device_frames
    from ecl_jax.rl.configs import override_config

    labels = np.array([[[0, 2, 2, 2], [2, 2, 2, 2]]])                 # label 0 once, 2 seven times, 1 never
    w = label_weights(labels, 3, 0.5)
    counts = np.array([1, 0, 7]) + 1.0                                # one pixel added to every label
    freq = counts / counts.sum()
    np.testing.assert_allclose(w, freq ** -0.5 / np.sum(freq * freq ** -0.5), rtol=1e-6)
    assert w[0] > w[2] and np.isclose(np.sum(freq * w), 1.0)
    np.testing.assert_array_equal(label_weights(labels, 3, 0.0), np.ones(3, np.float32))
    with pytest.raises(ValueError, match="power"):
        label_weights(labels, 3, 1.5)

    # logits at the labels' size (the upsampling is then the identity): the weighted mean by hand
    logits = np.random.default_rng(0).normal(size=(1, 2, 4, 3)).astype(np.float32)
    nll = -(logits - np.log(np.exp(logits).sum(-1, keepdims=True)))
    nll = np.take_along_axis(nll, labels[..., None], -1)[..., 0]
    np.testing.assert_allclose(semantic_loss(jnp.asarray(logits), jnp.asarray(labels)), nll.mean(), rtol=1e-5)
    np.testing.assert_allclose(semantic_loss(jnp.asarray(logits), jnp.asarray(labels), jnp.asarray(w)),
                               np.sum(w[labels] * nll) / np.sum(w[labels]), rtol=1e-5)

    frames = _rectangle_frames(4)
    data = device_frames(frames, rgbd=False, label_power=1.0)
    np.testing.assert_allclose(data["label_weights"], label_weights(frames["labels"], NUM_LABELS, 1.0))
    assert "label_weights" not in device_frames(frames, rgbd=False)
    with pytest.raises(ValueError, match="loss.semantic_balance"):
        validate(override_config(tiny_config(), {"loss.semantic_balance": 2.0}))


def test_learned_segmenter_gives_probabilities_of_the_pixels_in_the_other_segmenters_shape(tmp_path):
    from ecl_jax.recognition.backbones import init_detector

    config = DetectorConfig(**TINY)
    save_detector(str(tmp_path / "detector"), config, init_detector(config, jax.random.key(0), HW))
    segment = make_segmenter("learned", checkpoint=str(tmp_path))          # a run's folder, detector/ inside
    rng = np.random.default_rng(0)
    frames = {"rgb": rng.integers(0, 256, (2, *HW, 3), np.uint8),
              "depth": rng.uniform(0.5, 5.0, (2, *HW, 1)).astype(np.float32),
              "semantic": rng.integers(0, 17, (2, *HW)).astype(np.int32)}
    keys = jax.random.split(jax.random.key(0), 2)
    batched = jax.jit(jax.vmap(segment))
    probs = np.asarray(batched(frames, keys))
    reference = np.asarray(jax.vmap(oracle)(frames, keys))
    assert probs.shape == reference.shape == (2, *HW, NUM_LABELS) and probs.dtype == np.float32
    assert np.all(probs >= 0)
    np.testing.assert_allclose(probs.sum(-1), 1.0, atol=1e-5)
    # The ground truth is never read: other labels, or none, give the same probabilities.
    other = dict(frames, semantic=np.zeros_like(frames["semantic"]))
    np.testing.assert_array_equal(np.asarray(batched(other, keys)), probs)
    no_truth = {k: v for k, v in frames.items() if k != "semantic"}
    np.testing.assert_array_equal(np.asarray(batched(no_truth, keys)), probs)
    # The pixels are: another depth image changes them.
    far = dict(frames, depth=np.full_like(frames["depth"], 4.0))
    assert not np.allclose(np.asarray(batched(far, keys)), probs)
    with pytest.raises(ValueError, match="needs checkpoint"):
        make_segmenter("learned")
    with pytest.raises(ValueError, match="only the learned segmenter takes a checkpoint"):
        make_segmenter("noisy", checkpoint=str(tmp_path))


def test_a_half_precision_detector_export_is_half_the_bytes_and_segments_alike(tmp_path):
    import export_params
    from ecl_jax.perception.detector import load_detector
    from ecl_jax.recognition.backbones import init_detector

    config = DetectorConfig(**TINY)
    variables = init_detector(config, jax.random.key(0), HW)
    save_detector(str(tmp_path / "run" / "detector"), config, variables, {"backbone": "scratch"})
    (tmp_path / "run" / "metrics.json").write_text("{}")
    assert export_params.main([str(tmp_path / "run"), str(tmp_path / "half"), "--dtype=float16"]) == 0
    full, half = (tmp_path / "run" / "detector" / "params.msgpack"), (tmp_path / "half" / "detector" / "params.msgpack")
    assert half.stat().st_size < 0.6 * full.stat().st_size and (tmp_path / "half" / "metrics.json").exists()
    loaded_config, widened = load_detector(str(tmp_path / "half" / "detector"))
    assert loaded_config == config
    for a, b in zip(jax.tree.leaves(variables), jax.tree.leaves(widened)):
        assert b.dtype == a.dtype
        np.testing.assert_allclose(b, np.asarray(a, np.float16).astype(a.dtype))     # rounded once, widened back
    frame = {"rgb": np.random.default_rng(0).integers(0, 256, (*HW, 3), np.uint8),
             "depth": np.full((*HW, 1), 2.0, np.float32)}
    probs = [np.asarray(jax.jit(make_segmenter("learned", checkpoint=str(tmp_path / run)))(frame))
             for run in ("run", "half")]
    np.testing.assert_allclose(probs[1], probs[0], atol=2e-3)
    with pytest.raises(ValueError, match="dtype='bfloat16'"):
        save_detector(str(tmp_path / "bf16"), config, variables, dtype="bfloat16")


def test_nt_xent_is_simclr_loss_by_hand():
    from ecl_jax.recognition.simclr import nt_xent

    rng = np.random.default_rng(0)
    z = rng.normal(size=(8, 5))
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    z1, z2, tau = z[:4], z[4:], 0.5
    views = np.concatenate([z1, z2])
    s = views @ views.T / tau
    total = 0.0
    for i in range(8):
        partner = (i + 4) % 8
        others = [j for j in range(8) if j != i]
        total += -(s[i, partner] - np.log(np.sum(np.exp(s[i, others]))))
    np.testing.assert_allclose(float(nt_xent(jnp.asarray(z1), jnp.asarray(z2), tau)), total / 8, rtol=1e-5)


def test_object_categories_start_with_the_detection_classes():
    assert OBJECT_CATEGORIES[:len(DETECTION_CLASSES)] == DETECTION_CLASSES


def test_fine_tuning_config_errors_name_the_field(tmp_path, capsys):
    from ecl_jax.recognition.config import tiny_config, validate
    from ecl_jax.rl.configs import override_config

    for override, field in (({"train.lr": -1.0}, "train.lr=-1.0"), ({"train.steps": 50}, "train.steps=50"),
                            ({"model.out_stride": 3}, "model.out_stride=3"),
                            ({"backbone.resnet": "vgg"}, "backbone.resnet='vgg'")):
        with pytest.raises(ValueError, match=field):
            validate(override_config(tiny_config(), override))
    import finetune_recognition

    from ecl_jax import cli

    out = tmp_path / "out"
    status = cli.run(finetune_recognition.main, ["--backbone=scratch", f"--frames={tmp_path / 'none.npz'}",
                                                 f"--out={out}", "--preset=tiny", "--config.eval.min_score=2.0"])
    assert status == 2 and "eval.min_score=2.0: must be in [0, 1)" in capsys.readouterr().err
    assert not out.exists()

