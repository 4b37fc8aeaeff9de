"""M2D pixel-write variants, timed side by side and checked against the library's result.

    python experiments/benchmarks/m2d_variants.py --batch=1024 --res=128x128           # GPU
    python experiments/benchmarks/m2d_variants.py --batch=2 --res=32x32 --scenes=1     # CPU check

Each variant replaces ``map2d._write_pixels`` (obstacle hits and the top-k classes of every
pixel, max-written into the update window, less the writes another pixel's covers); the rest
of ``update_map2d`` is the library's. ``none`` writes nothing (what the pixel write costs at
all; its grid must differ). The others must leave the same grid as the first variant (a
per-env digest of the whole grid after the timed updates is compared); :func:`make_variant`
lists them.
"""

from __future__ import annotations

import argparse
import sys

import jax
import jax.numpy as jnp

import bench_common  # sibling module (experiments/benchmarks/ is on sys.path)
from ecl_jax.mapping import map2d as map2d_lib
from ecl_jax.mapping.map2d import FIRST_CLASS, OBSTACLE, _drop_covered, _max_write, _pixel_writes

LIB = map2d_lib._write_pixels


def _scatter(win, cell, obstacle, semantic, top_k, top_q, how: str):
    """The writes scattered ``how``: ``max`` (the library's :func:`_max_write`), ``split``
    (obstacles, all 255, by a plain store; classes by max) or ``int32`` (max into a 32-bit word
    per cell and channel, the GPU's native atomic max with no compare-and-swap loop)."""
    if how == "max":
        return _max_write(win, cell, obstacle, semantic, top_k, top_q)
    n, kc = win.shape[0], win.shape[-1]
    base, drop = cell * kc, n * n * kc
    obs_index = jnp.where(obstacle, base + OBSTACLE, drop).reshape(-1)
    sem_index = jnp.where(semantic, base[..., None] + FIRST_CLASS + top_k, drop).reshape(-1)
    flat = win.reshape(-1)
    if how == "split":
        flat = flat.at[obs_index].set(jnp.uint8(255), mode="drop")
        return flat.at[sem_index].max(top_q.reshape(-1), mode="drop").reshape(n, n, kc)
    index = jnp.concatenate([obs_index, sem_index])
    value = jnp.concatenate([jnp.full(obs_index.size, 255, jnp.int32), top_q.reshape(-1).astype(jnp.int32)])
    acc = jnp.zeros(drop, jnp.int32).at[index].max(value, mode="drop")
    return jnp.maximum(flat, acc.astype(jnp.uint8)).reshape(n, n, kc)


VARIANTS = ("lib", "none", "split", "int32", "every_pixel", "every_pixel_split", "every_pixel_int32")


def make_variant(name):
    """``lib``: the library's write (the writes no other pixel's covers, one uint8 max-scatter);
    ``none``: no write; ``split``, ``int32``: the same writes scattered so (:func:`_scatter`);
    ``every_pixel``, ``every_pixel_split``, ``every_pixel_int32``: every pixel's writes (no
    :func:`~ecl_jax.mapping.map2d._drop_covered`), one max-scatter or as ``split``, ``int32``."""
    if name not in VARIANTS:
        raise ValueError(f"variant {name!r}: must be one of {', '.join(VARIANTS)}")
    if name == "lib":
        return LIB
    if name == "none":
        return lambda win, *a: win
    how = name.removeprefix("every_pixel").strip("_") or "max"

    def write(win, start, depth, probs, pose, camera, cfg):
        writes = _pixel_writes(win.shape[0], start, depth, probs, pose, camera, cfg)
        if not name.startswith("every_pixel"):
            cell, obstacle, semantic, top_k, top_q = writes
            writes = (cell, *_drop_covered(cell, obstacle, semantic, top_k, top_q), top_k, top_q)
        return _scatter(win, *writes, how=how)
    return write


def digest(m):
    """(B,) uint32 weighted sum of every env's whole grid (equal grids, equal digests); one env
    at a time, so no batch-sized copy of the maps is made."""
    def one(mi):
        g = mi.grid.astype(jnp.uint32)
        w = (jnp.arange(g.size, dtype=jnp.uint32) * jnp.uint32(2654435761)).reshape(g.shape) | jnp.uint32(1)
        return jnp.sum(g * w, dtype=jnp.uint32)
    return jax.lax.map(one, m)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--res", default="128x128")
    p.add_argument("--steps", type=int, default=8)
    p.add_argument("--scenes", type=int, default=5)
    p.add_argument("--variants", default="lib,none,split,int32,every_pixel,every_pixel_split,every_pixel_int32,lib")
    args = p.parse_args(argv)
    from ecl_jax.mapping.config import MapConfig
    from ecl_jax.perception.segmenter import make_segmenter
    from ecl_jax.sim.wrappers import wrap_for_training

    h, w = (int(v) for v in args.res.lower().split("x"))
    batch, steps = args.batch, args.steps
    env = bench_common.make_env(args.scenes, (h, w))
    cfg = MapConfig(packed_window=False)  # the variants write into the byte layout's square window
    seg = make_segmenter("noisy")
    env_batched = wrap_for_training(env)
    state = jax.jit(env_batched.reset)(bench_common.batch_keys(batch))
    # A few random steps in, so the frames are not all start views.
    obs = bench_common.make_rollout(env_batched.step, batch, 5)(state, jax.random.PRNGKey(7)).obs
    del state
    probs = jax.jit(jax.vmap(seg))(obs, jax.random.split(jax.random.PRNGKey(4), batch))
    print(f"# device {jax.devices()[0].device_kind}; batch {batch}, {h}x{w}, {steps} updates per call", flush=True)
    rows, ref = [], None
    try:
        for name in args.variants.split(","):
            map2d_lib._write_pixels = make_variant(name)  # read by update_map2d when it is traced
            m2 = jax.jit(jax.vmap(lambda _: map2d_lib.init_map2d(cfg)))(jnp.arange(batch))
            t = bench_common.time_steps(bench_common.map2d_updates(obs, env.camera, cfg, steps), m2, probs,
                                        steps=batch * steps, min_reps=5, thread=True)
            d = jax.device_get(jax.jit(digest)(t.state))
            if ref is None:  # the first variant's grid is the reference
                ref = d
            same = "yes" if (d == ref).all() else "no"  # 'none' must read "no": the digest sees the writes
            ms = 1e3 * t.seconds / steps
            rows.append((name, ms, t.steps_per_s, same))
            print(f"{name:14s} {ms:8.3f} ms per batched update  {t.steps_per_s:12,.0f} updates/s  "
                  f"same grid as the first: {same}", flush=True)
            del t
    finally:
        map2d_lib._write_pixels = LIB
    print("\n| variant | ms per batched update | updates/s | same grid |\n|---|---|---|---|")
    for name, ms, ups, same in rows:
        print(f"| {name} | {ms:.3f} | {ups:,.0f} | {same} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
