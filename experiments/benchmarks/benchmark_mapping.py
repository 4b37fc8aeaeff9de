"""Mapping benchmark: segmenter + M2D + M3D updates/s, and what mapping adds to an env step.

Called by ``experiments/benchmark.py --suite=mapping``; also runnable alone:

    python experiments/benchmarks/benchmark_mapping.py --batches=1024 --res=128x128
    python experiments/benchmarks/benchmark_mapping.py --batches=4 --res=16x16 --steps=2 --scenes=1 --map-size=512   # CPU smoke

Rows, per batch and resolution (all measured in the same run, random actions with
fresh-episode auto-reset, as ``--suite=env``):

* ``env_steps_per_s``: the environment alone (``wrap_for_training``);
* ``mapped_steps_per_s``: the same rollout through :class:`MappingWrapper` with the
  configured segmenter, map and cloud (fused every step; neighbours as configured),
  and ``overhead`` = (mapped step time) / (env step time) - 1 (the goal: <= 0.5);
* ``map_updates_per_s``: segmenter + M2D + M3D updates alone, on fixed observations,
  with ``segment_per_s``, ``map2d_per_s``, ``map3d_per_s`` for the pieces;
* ``variant_<name>_mapped_steps_per_s``, ``variant_<name>_overhead``, ``variant_<name>_map2d_per_s``:
  env + mapping and M2D alone again with MapConfig fields changed (``--map-variant``, e.g.
  ``bytes:packed_window=False``, the reference byte layout), in the same run;
* ``knn_grid_per_s`` / ``knn_brute_per_s``: 8-neighbour queries of whole fused
  clouds (Q = 512 h slots, every point) per second, on up to ``knn_batch`` of the
  final clouds, and whether the two agree (``knn_grid_equals_brute``).
"""

from __future__ import annotations

import argparse
import sys

import jax
import jax.numpy as jnp

import bench_common  # sibling module (experiments/benchmarks/ is on sys.path)
from ecl_jax import cli


def run(batches, resolutions, steps: int = 16, num_scenes: int = 5, split: str = "train", map_size=None,
        segmenter: str = "noisy", neighbours_every_step: bool = False, knn: bool = True, brute: bool = True,
        window: int = 16, repeats: int = 3, knn_batch: int = 128, min_time: float = 0.0,
        variants: "dict[str, dict] | None" = None) -> list[dict]:
    """The rows of the module docstring. The goal's pair (env alone, then env + mapping) is
    timed and printed first at each batch and resolution, each line as soon as it is measured
    (with its compile seconds), before the pieces compile. ``repeats``: timed calls at least
    per figure, ``min_time``: seconds of them at least. ``variants``: name -> MapConfig fields
    timed again (env + mapping, M2D alone) after the default maps."""
    import dataclasses

    from brax.envs.wrappers.training import VmapWrapper

    from ecl_jax.mapping import cloud as cloud_lib
    from ecl_jax.mapping.config import CloudConfig, MapConfig
    from ecl_jax.mapping.neighbours import grid_pass, knn_brute, knn_grid
    from ecl_jax.mapping.wrapper import MappingWrapper
    from ecl_jax.perception.segmenter import make_segmenter
    from ecl_jax.sim.wrappers import AutoResetWrapper, wrap_for_training

    map_cfg = MapConfig() if map_size is None else MapConfig(size=map_size)
    cloud_cfg = CloudConfig(window=window, neighbours_every_step=neighbours_every_step)
    seg = make_segmenter(segmenter)
    print(f"# map {map_cfg.size}x{map_cfg.size}x{map_cfg.num_channels} uint8, cell {map_cfg.cell_size} m; "
          f"cloud {cloud_cfg.points_per_frame} x {cloud_cfg.window} points; segmenter {segmenter}", flush=True)
    timing = dict(min_time=min_time, min_reps=repeats)
    rows = []
    for (h, w) in resolutions:
        env = bench_common.make_env(num_scenes, (h, w), split)
        plain = wrap_for_training(env)
        mapper = MappingWrapper(AutoResetWrapper(env), seg, map_cfg, cloud_cfg)
        mapped = VmapWrapper(mapper)
        for batch in batches:
            row = {"batch": batch, "res": f"{h}x{w}", "map": map_cfg.size}
            frames = batch * steps
            label = f"# mapping batch {batch} {h}x{w}:"
            compile_s = {}

            def timed(name, fn, *args, thread=False, reps=None):
                t = bench_common.time_steps(fn, *args, steps=frames, thread=thread,
                                            **(timing if reps is None else dict(timing, min_reps=reps)))
                compile_s[name] = t.compile_s
                return t

            # The env alone: the program of --suite=env (each call from the same reset state).
            keys = bench_common.batch_keys(batch)
            state = jax.jit(plain.reset)(keys)
            env_t = timed("env", bench_common.make_rollout(plain.step, batch, steps), state, jax.random.PRNGKey(1))
            row["env_steps_per_s"], env_s = env_t.steps_per_s, env_t.seconds
            print(f"{label} env alone {env_t.steps_per_s:,.0f} steps/s (compile {env_t.compile_s:.1f} s)", flush=True)
            obs = state.obs
            del state, env_t
            mstate = jax.jit(mapped.reset)(keys)
            mapped_t = timed("mapped", bench_common.make_rollout(mapped.step, batch, steps, donate=True),
                             mstate, jax.random.PRNGKey(1), thread=True)
            row["mapped_steps_per_s"] = mapped_t.steps_per_s
            row["overhead"] = mapped_t.seconds / env_s - 1.0
            print(f"{label} env + segmenter + M2D + M3D {mapped_t.steps_per_s:,.0f} steps/s "
                  f"(compile {mapped_t.compile_s:.1f} s): mapping adds {100 * row['overhead']:.0f}% to the env step "
                  f"(goal <= 50%)", flush=True)
            mstate = mapped_t.state
            del mapped_t
            maps = {"map2d": mstate.info["map2d"], "map3d": mstate.info["map3d"]}
            fused = mstate.info.get("cloud")
            del mstate

            # Mapping alone on fixed observations (the first frames; the maps are threaded through a scan).
            obs_b = obs

            def vm_full(maps, key):
                def body(maps, key):
                    ks = jax.random.split(key, batch)
                    out = jax.vmap(lambda m, o, k: {n: v for n, v in mapper.update_maps(m, o, k).items()
                                                    if n in ("map2d", "map3d")})(maps, obs_b, ks)
                    return out, None
                return jax.lax.scan(body, maps, jax.random.split(key, steps))[0]

            full_t = timed("map_updates", jax.jit(vm_full, donate_argnums=0), maps, jax.random.PRNGKey(2), thread=True)
            row["map_updates_per_s"] = full_t.steps_per_s
            maps = full_t.state
            del full_t

            def vm_segment(key):
                def body(c, key):
                    p = jax.vmap(seg)(obs_b, jax.random.split(key, batch))
                    return c + p[:, 0, 0, 0].sum(), None
                return jax.lax.scan(body, 0.0, jax.random.split(key, steps))[0]

            row["segment_per_s"] = timed("segment", jax.jit(vm_segment), jax.random.PRNGKey(3)).steps_per_s
            probs = jax.jit(jax.vmap(seg))(obs_b, jax.random.split(jax.random.PRNGKey(4), batch))

            row["map2d_per_s"] = timed("map2d", bench_common.map2d_updates(obs_b, env.camera, map_cfg, steps),
                                       maps["map2d"], probs, thread=True).steps_per_s
            del maps
            for name, fields in (variants or {}).items():
                cfg_v = dataclasses.replace(map_cfg, **fields)
                mapped_v = VmapWrapper(MappingWrapper(AutoResetWrapper(env), seg, cfg_v, cloud_cfg))
                var_t = timed(f"mapped_{name}", bench_common.make_rollout(mapped_v.step, batch, steps, donate=True),
                              jax.jit(mapped_v.reset)(keys), jax.random.PRNGKey(1), thread=True)
                row[f"variant_{name}_mapped_steps_per_s"] = var_t.steps_per_s
                row[f"variant_{name}_overhead"] = var_t.seconds / env_s - 1.0
                m2_v = var_t.state.info["map2d"]
                del var_t
                row[f"variant_{name}_map2d_per_s"] = timed(
                    f"map2d_{name}", bench_common.map2d_updates(obs_b, env.camera, cfg_v, steps), m2_v, probs,
                    thread=True).steps_per_s
                del m2_v
                print(f"{label} variant {name} ({fields}): env + mapping "
                      f"{row[f'variant_{name}_mapped_steps_per_s']:,.0f} steps/s (mapping adds "
                      f"{100 * row[f'variant_{name}_overhead']:.0f}%), M2D alone "
                      f"{row[f'variant_{name}_map2d_per_s']:,.0f} updates/s against {row['map2d_per_s']:,.0f}",
                      flush=True)

            def vm_map3d(w3, probs, key):
                def body(w3, key):
                    def one(w, d, p, q, k):
                        w = cloud_lib.update_window(w, d, p, q, k, env.camera, cloud_cfg)
                        return w, cloud_lib.fused_cloud(w, cloud_cfg).xyz[0, 0]
                    w3, x = jax.vmap(one)(w3, obs_b["depth"], probs, obs_b["pose"], jax.random.split(key, batch))
                    return w3, x.sum()
                return jax.lax.scan(body, w3, jax.random.split(key, steps))[0]

            w3 = jax.vmap(lambda _: cloud_lib.init_window(cloud_cfg))(jnp.arange(batch))
            row["map3d_per_s"] = timed("map3d", jax.jit(vm_map3d, donate_argnums=0), w3, probs, jax.random.PRNGKey(5),
                                       thread=True).steps_per_s

            if knn and fused is not None:
                k = cloud_cfg.neighbours
                nk = min(batch, knn_batch)  # the brute force's memory is nk x block x Q floats
                fused = jax.tree.map(lambda x: x[:nk], fused)
                grid_t = timed("knn_grid", jax.jit(jax.vmap(lambda x, v: knn_grid(x, v, k, cell=cloud_cfg.knn_cell))),
                               fused.xyz, fused.valid)
                row["knn_grid_per_s"] = nk / grid_t.seconds
                nb = grid_t.compiled(fused.xyz, fused.valid)
                row["cloud_points"] = float(jnp.mean(fused.num_valid))
                cert = jax.jit(jax.vmap(lambda x, v: grid_pass(x, v, k, cloud_cfg.knn_cell)[3]))(fused.xyz, fused.valid)
                row["knn_certified"] = float(jnp.sum(cert) / jnp.maximum(jnp.sum(fused.valid), 1))
                if brute:
                    brute_t = timed("knn_brute", jax.jit(jax.vmap(lambda x, v: knn_brute(x, v, k, block=128))),
                                    fused.xyz, fused.valid, reps=1)
                    row["knn_brute_per_s"] = nk / brute_t.seconds
                    ref = brute_t.compiled(fused.xyz, fused.valid)
                    row["knn_grid_equals_brute"] = bool(jnp.all(jnp.where(ref.valid, jnp.abs(ref.distance - nb.distance) <= 1e-6, True))
                                                        & jnp.all(ref.valid == nb.valid))
            rows.append(row)
            print("# " + ", ".join(f"{k}={v:,.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()),
                  flush=True)
            print(f"{label} compile seconds " + ", ".join(f"{k} {v:.1f}" for k, v in compile_s.items()), flush=True)
    return rows


def add_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("mapping suite")
    g.add_argument("--map-batches", dest="map_batches", default="1024", help="comma-separated batch sizes")
    g.add_argument("--map-res", dest="map_res", default="128x128", help="comma-separated HxW")
    g.add_argument("--map-steps", dest="map_steps", type=int, default=16, help="steps per timed rollout")
    g.add_argument("--map-scenes", dest="map_scenes", type=int, default=5, help="scenes in the pool")
    g.add_argument("--map-size", dest="map_size", type=int, default=None,
                   help="MapConfig.size in cells (default: MapConfig's)")
    g.add_argument("--segmenter", default="noisy", help="oracle or noisy: the segmenter the maps read")
    g.add_argument("--neighbours-every-step", action="store_true",
                   help="CloudConfig.neighbours_every_step: 8-neighbour search at every fused step")
    g.add_argument("--no-knn", action="store_true", help="skip timing the neighbour queries")
    g.add_argument("--no-brute", action="store_true", help="skip the brute-force neighbour reference")
    g.add_argument("--map-knn-batch", dest="map_knn_batch", type=cli.positive_int, default=128,
                   help="final clouds the neighbour queries time (the first of the batch; the brute force's "
                   "memory is this x 128 x 512 floats)")
    g.add_argument("--map-variant", dest="map_variant", action="append", default=[], metavar="NAME:FIELD=VALUE[,...]",
                   help="also time env + mapping and M2D alone with these MapConfig fields, in the same run "
                   "(e.g. bytes:packed_window=False, the reference byte layout); repeatable")


def run_from_args(args: argparse.Namespace) -> list[dict]:
    """The ``--suite=mapping`` entry point of ``experiments/benchmark.py`` (flags from :func:`add_flags`)."""
    return run([int(b) for b in args.map_batches.split(",")],
               [tuple(int(v) for v in r.lower().split("x")) for r in args.map_res.split(",")],
               args.map_steps, args.map_scenes, map_size=args.map_size, segmenter=args.segmenter,
               neighbours_every_step=args.neighbours_every_step, knn=not args.no_knn, brute=not args.no_brute,
               knn_batch=args.map_knn_batch, min_time=args.min_time,
               variants=dict(bench_common.parse_variant(v, "--map-variant") for v in args.map_variant))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batches", default="1024")
    parser.add_argument("--res", default="128x128")
    parser.add_argument("--steps", type=int, default=16)
    parser.add_argument("--scenes", type=int, default=5)
    parser.add_argument("--map-size", type=int, default=None)
    parser.add_argument("--window", type=int, default=16)
    parser.add_argument("--segmenter", default="noisy")
    parser.add_argument("--neighbours-every-step", action="store_true")
    parser.add_argument("--no-knn", action="store_true")
    parser.add_argument("--no-brute", action="store_true")
    args = parser.parse_args(argv)
    batches = [int(b) for b in args.batches.split(",")]
    resolutions = [tuple(int(v) for v in r.split("x")) for r in args.res.split(",")]
    print(f"device: {jax.devices()[0].device_kind}")
    run(batches, resolutions, args.steps, args.scenes, map_size=args.map_size, segmenter=args.segmenter,
        neighbours_every_step=args.neighbours_every_step, knn=not args.no_knn, brute=not args.no_brute,
        window=args.window)
    return 0


if __name__ == "__main__":
    sys.exit(main())
