"""Measured statistics of a segmenter on rendered frames of generated houses.

    python experiments/analysis/segmenter_stats.py --segmenter=noisy --houses=2 --frames=64 --res=64x64
    python experiments/analysis/segmenter_stats.py --config='{"error_far": 0.6}'     # NoisySegmenterConfig overrides
    python experiments/analysis/segmenter_stats.py --segmenter=persistent --preset=hard --houses=2
    python experiments/analysis/segmenter_stats.py --segmenter=learned --checkpoint=runs/recog/ecl --preset=hard --split=val

Prints, per depth bin, the error rate of object pixels (with the configured rate at the
bin centre), the share of missed objects and of spurious labels on background and the pixel
accuracy, then each label's recall at 1, 2 and 4 m and the confusion matrix of (true label,
argmax label). ``--preset`` picks the houses (``HouseConfig.preset``: easy or hard), ``--split``
the first ``--houses`` of a split's scene seeds (default: seeds ``--seed``, ``--seed`` + 1, ...,
which mix the splits; a learned segmenter is measured on ``--split=val``);
``--config`` overrides the noisy segmenter's rates, which the persistent one shares; the learned
one reads the RGB frames (textured as the preset's houses are) through ``--checkpoint``, a
fine-tuning run's output (``experiments/finetune_recognition.py``). ``--json`` writes the
pixel accuracy and per-label recall at 1, 2 and 4 m.
"""

from __future__ import annotations

import json
import sys

import jax
import jax.numpy as jnp
import numpy as np

from ecl_jax import cli


def render_frames(num_houses: int, frames: int, height: int, width: int, seed: int = 0, preset: str = "easy",
                  house_seeds: "list[int] | None" = None):
    """Frames from random navigable poses of generated houses of ``preset`` (``house_seeds``,
    default ``seed``, ``seed`` + 1, ...; ``num_houses`` of them): a dict of (N, ...)
    arrays, ``semantic`` (N, H, W), ``depth`` (N, H, W) and the privileged entries of the env's
    observation (``instance``, ``ray_yaw``, ``world_pose``, ``scene``; ``ObjectNavEnv``)."""
    from ecl_jax.render import Camera, RenderConfig, make_renderer
    from ecl_jax.scenes.config import HouseConfig
    from ecl_jax.scenes.generator import generate_house
    from ecl_jax.scenes.pool import make_pool

    cfg = HouseConfig.preset(preset)
    camera = Camera(height=height, width=width)
    house_seeds = [seed + k for k in range(num_houses)] if house_seeds is None else list(house_seeds)
    if len(house_seeds) != num_houses:
        raise ValueError(f"house_seeds={house_seeds}: must hold num_houses={num_houses} seeds")
    pool = make_pool([generate_house(s, cfg) for s in house_seeds], cfg)
    render = jax.jit(jax.vmap(make_renderer(camera, pool.geometry.geom_type, RenderConfig(texture_cell=cfg.texture_cell))))
    bearing = np.arctan(camera.pixel_tangents()[0][0])
    rng = np.random.default_rng(seed)
    nav = pool.navigation
    out = {"semantic": [], "depth": [], "rgb": [], "instance": [], "ray_yaw": [], "world_pose": [], "scene": []}
    for s in range(num_houses):
        rows, cols = np.nonzero(np.asarray(nav.navigable[s]))
        pick = rng.integers(0, rows.size, frames)
        origin = np.asarray(nav.grid_origin[s])
        poses = np.stack([origin[0] + (cols[pick] + 0.5) * nav.cell_size, origin[1] + (rows[pick] + 0.5) * nav.cell_size,
                          rng.uniform(-np.pi, np.pi, frames)], -1).astype(np.float32)
        geometry = jax.tree.map(lambda x: jnp.broadcast_to(x[s], (frames,) + x.shape[1:]), pool.geometry)
        frame = render(geometry, jnp.asarray(poses))
        out["semantic"].append(np.asarray(frame.semantic))
        out["depth"].append(np.asarray(frame.depth))
        out["rgb"].append(np.asarray(frame.rgb))
        out["instance"].append(np.asarray(frame.instance))
        out["ray_yaw"].append((poses[:, 2:3] + bearing[None]).astype(np.float32))
        out["world_pose"].append(poses)
        out["scene"].append(np.full(frames, s, np.int32))
    return {name: np.concatenate(parts) for name, parts in out.items()}


def main(argv=None) -> int:
    from ecl_jax.perception import (NoisySegmenterConfig, PersistentSegmenterConfig, format_stats, make_segmenter,
                                    measure, merge_stats)

    parser = cli.parser(__doc__)
    parser.add_argument("--segmenter", default="noisy", help="oracle, noisy, persistent or learned")
    parser.add_argument("--checkpoint", default=None, help="the learned segmenter's fine-tuning run (or its detector/)")
    parser.add_argument("--json", default=None, help="also write accuracy and recall at 1, 2 and 4 m here")
    parser.add_argument("--config", default=None, help="JSON object of NoisySegmenterConfig overrides")
    parser.add_argument("--preset", default="easy", help="house preset (HouseConfig.preset): easy or hard")
    parser.add_argument("--split", default=None, choices=("train", "val", "test"),
                        help="measure on this split's first --houses scenes (default: seeds --seed, --seed + 1, ...)")
    parser.add_argument("--houses", type=int, default=2)
    parser.add_argument("--frames", type=int, default=64, help="frames per house")
    parser.add_argument("--repeats", type=int, default=4,
                        help="segmenter keys per frame (persistent: detector seeds, PersistentSegmenterConfig.seed)")
    parser.add_argument("--res", default="64x64")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if (args.checkpoint is None) == (args.segmenter == "learned"):
        parser.error("--checkpoint goes with --segmenter=learned, and only with it")
    if args.segmenter == "learned":
        args.repeats = 1  # deterministic: one pass
    h, w = (int(v) for v in args.res.lower().split("x"))
    cfg = None
    if args.segmenter in ("noisy", "persistent"):
        cfg = NoisySegmenterConfig(**json.loads(args.config)) if args.config else NoisySegmenterConfig()
    house_seeds = None
    if args.split is not None:
        from ecl_jax.scenes.splits import scene_seeds
        house_seeds = scene_seeds(args.split, args.houses)
    frames = render_frames(args.houses, args.frames, h, w, args.seed, args.preset, house_seeds)
    key = jax.random.PRNGKey(args.seed)
    if args.segmenter == "persistent":  # its draws ignore the key: one detector seed per repeat
        stats = merge_stats([measure(make_segmenter("persistent", PersistentSegmenterConfig(noise=cfg, seed=r)), frames,
                                     key) for r in range(args.repeats)])
    elif args.segmenter == "learned":
        stats = measure(make_segmenter("learned", checkpoint=args.checkpoint), frames, key)
    else:
        stats = measure(make_segmenter(args.segmenter, cfg), frames, key, repeats=args.repeats)
    print(f"{args.segmenter} segmenter on {len(frames['semantic'])} frames {h}x{w} x {args.repeats} "
          f"{'detector seeds' if args.segmenter == 'persistent' else 'keys'} "
          f"({args.houses} {args.preset} houses: " +
          (f"the first of the {args.split} split)" if args.split else f"seeds from {args.seed})"))
    print(format_stats(stats, cfg))
    if args.json:
        from ecl_jax.files import write_json
        write_json(args.json, summary(stats, vars(args)))
    return 0


def summary(stats: dict, args: dict) -> dict:
    """Pixel accuracy overall and per depth bin, and each label's recall at 1, 2 and 4 m
    (:func:`~ecl_jax.perception.segmenter.recall_at`), JSON-ready (NaN: no pixels, as None)."""
    from ecl_jax.perception.segmenter import label_names, recall_at
    conf = np.asarray(stats["confusion"], np.float64)
    names = label_names()
    recall = {f"{d:g} m": {name: (None if np.isnan(v) else float(v)) for name, v in zip(names, values)}
              for d, values in recall_at(stats).items()}
    return {"args": args, "pixel_accuracy": float(np.trace(conf) / conf.sum()),
            "pixel_accuracy_by_bin": [float(v) for v in np.asarray(stats["pixel_accuracy"])],
            "bins_m": [float(v) for v in np.asarray(stats["bins"])], "recall": recall}

if __name__ == "__main__":
    sys.exit(cli.run(main))
