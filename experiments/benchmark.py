"""The project's benchmark: one suite per subsystem, each against a reference measured in
the same run, printed as a Markdown table ready for BENCHMARKS.md.

    python experiments/benchmark.py --suite=render
    python experiments/benchmark.py --suite=render --batches=8 --res=16x16 --min-time=0   # CPU smoke run

Suites register themselves with @suite(name); an unknown --suite lists the valid ones.
A suite takes the parsed flags and returns rows (dicts) of the table.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import shlex
import sys
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ecl_jax import cli
from ecl_jax.files import write_json

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "benchmarks"))  # the suites' modules
from bench_common import time_call  # noqa: E402

SUITES: dict[str, Callable[[argparse.Namespace], list[dict]]] = {}
SUITE_FLAGS: dict[str, Callable[[argparse.ArgumentParser], None]] = {}


def suite(name: str, flags: "Callable[[argparse.ArgumentParser], None] | None" = None):
    """Registers a benchmark suite under ``name`` (with an optional flag-adding function)."""
    def register(fn):
        if name in SUITES:
            raise ValueError(f"benchmark suite {name!r} is registered twice")
        SUITES[name] = fn
        if flags is not None:
            SUITE_FLAGS[name] = flags
        return fn
    return register


def parse_res(text: str) -> list[tuple[int, int]]:
    out = []
    for item in text.split(","):
        try:
            h, w = (int(x) for x in item.lower().split("x"))
        except ValueError:
            raise ValueError(f"--res item {item!r}: expected HxW, e.g. 64x64") from None
        out.append((h, w))
    return out


def parse_ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x]


def device_name() -> str:
    dev = jax.devices()[0]
    return f"{dev.platform}:{getattr(dev, 'device_kind', '?')}"


def peak_memory_bytes() -> "int | None":
    stats = jax.devices()[0].memory_stats()
    return None if not stats else int(stats.get("peak_bytes_in_use", 0))


# --------------------------------------------------------------------------------------
# render suite


def _render_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("render suite")
    g.add_argument("--batches", default="256,1024,4096", help="comma-separated batch sizes")
    g.add_argument("--res", default="64x64,128x128", help="comma-separated HxW resolutions")
    g.add_argument("--house-seed", type=int, default=0, help="seed of the default house (generate_house)")
    g.add_argument("--scenes", default=None, help="a saved scene directory; its scene --scene is used instead")
    g.add_argument("--scene", type=int, default=0, help="scene index in --scenes")
    g.add_argument("--pose-seed", type=int, default=0, help="seed of the random camera poses")
    g.add_argument("--no-reference", action="store_true", help="skip mjx.ray")
    g.add_argument("--ref-batches", default=None, help="batch sizes for mjx.ray (default: all of --batches)")
    g.add_argument("--ref-chunk-rays", type=int, default=1 << 17,
                   help="rays per vmapped mjx.ray chunk (lax.map over chunks bounds its memory)")
    g.add_argument("--mode", default=None, help="RenderConfig.mode (reduce or unroll)")
    g.add_argument("--chunk", type=int, default=None, help="RenderConfig.chunk: geoms per work item")
    g.add_argument("--page-tests", type=int, default=None, help="RenderConfig.page_tests")
    g.add_argument("--page-items-per-tile", type=float, default=None, help="RenderConfig.page_items_per_tile")
    g.add_argument("--tiles", default=None, help="RenderConfig.tiles: culling tile grid RxC, e.g. 8x8")
    g.add_argument("--no-cull", action="store_true", help="RenderConfig(cull=False)")
    g.add_argument("--no-rgb", action="store_true", help="skip timing full frames (with RGB)")


def _render_setup(args):
    from ecl_jax.scenes import navigation
    from ecl_jax.scenes.config import HouseConfig
    from ecl_jax.scenes.generator import generate_house
    from ecl_jax.scenes.mjcf import compile_house, layout_of
    from ecl_jax.scenes.pool import geometry_from_models

    if args.scenes:
        from ecl_jax.scenes.io import load_scenes

        houses, _, cfg, meta = load_scenes(args.scenes)
        house, layout = houses[args.scene], meta["layout"]
        label = f"{args.scenes} scene {args.scene}"
    else:
        cfg = HouseConfig()
        house = generate_house(args.house_seed, cfg)
        layout = layout_of(house)
        label = f"generate_house({args.house_seed})"
    model = compile_house(house, layout)
    mx, geometry = geometry_from_models([model], [house], layout)
    free = navigation.main_component(navigation.free_cells(house, cfg))
    xs, ys = navigation.cell_centers(house, cfg)
    rows, cols = np.nonzero(free)
    counts = house.type_counts()
    kinds = ", ".join(f"{n} {k}" for k, n in counts.items() if n)
    label += f": {house.num_geoms} geoms ({kinds}), {model.ngeom} slots"
    return label, model, mx, geometry, (xs, ys, rows, cols), counts


def _poses(nav, batch: int, seed: int) -> np.ndarray:
    xs, ys, rows, cols = nav
    rng = np.random.default_rng(seed)
    k = rng.integers(0, rows.size, batch)
    return np.stack([xs[cols[k]], ys[rows[k]], rng.uniform(-np.pi, np.pi, batch)], axis=-1).astype(np.float32)


@suite("render", _render_flags)
def render_suite(args) -> list[dict]:
    """Frames/s and Mrays/s of the raycaster against vmapped ``mjx.ray`` on the same poses."""
    import mujoco
    from mujoco import mjx

    from ecl_jax.render import Camera, RenderConfig, make_renderer
    from ecl_jax.render.reference import make_mjx_ray_renderer

    label, model, mx, geometry, nav, counts = _render_setup(args)
    print(f"# scene: {label}", flush=True)
    overrides = {}
    if args.mode:
        overrides["mode"] = args.mode
    if args.chunk:
        overrides["chunk"] = args.chunk
    if args.page_tests:
        overrides["page_tests"] = args.page_tests
    if args.page_items_per_tile:
        overrides["page_items_per_tile"] = args.page_items_per_tile
    if args.tiles:
        overrides["tiles"] = tuple(parse_res(args.tiles)[0])
    if args.no_cull:
        overrides["cull"] = False
    config = RenderConfig(**overrides)
    print(f"# {config}", flush=True)
    batches, resolutions = parse_ints(args.batches), parse_res(args.res)
    ref_batches = set(batches if args.ref_batches is None else parse_ints(args.ref_batches))
    mx0 = jax.tree.map(lambda x: x[0], mx)
    cylinder_slots = np.nonzero(np.asarray(geometry.geom_type) == int(mujoco.mjtGeom.mjGEOM_CYLINDER))[0]
    dx0 = jax.jit(lambda m: mjx.kinematics(m, mjx.make_data(m)))(mx0)

    # Ours first, every configuration, so that the process's peak memory is ours alone.
    rows, jobs = [], []
    for height, width in resolutions:
        camera = Camera(height=height, width=width)
        render = make_renderer(camera, geometry.geom_type, config)

        def ours(geo, idx, poses, render=render):
            f = jax.vmap(lambda i, p: render(jax.tree.map(lambda x: x[i], geo), p))(idx, poses)
            return f.depth, f.semantic, f.instance, f.geom

        def ours_rgb(geo, idx, poses, render=render):
            return jax.vmap(lambda i, p: render(jax.tree.map(lambda x: x[i], geo), p))(idx, poses)

        ours_jit, ours_rgb_jit = jax.jit(ours), jax.jit(ours_rgb)
        for batch in batches:
            poses = jnp.asarray(_poses(nav, batch, args.pose_seed))
            idx = jnp.zeros((batch,), jnp.int32)
            row = {"res": f"{height}x{width}", "batch": batch}
            start = time.perf_counter()
            compiled = ours_jit.lower(geometry, idx, poses).compile()
            row["compile_s"] = time.perf_counter() - start
            mem = compiled.memory_analysis()
            if mem is not None:
                parts = ("temp", "argument", "output")
                row["exe_gb"] = sum(getattr(mem, f"{k}_size_in_bytes", 0) for k in parts) / 2**30
            sec = time_call(compiled, geometry, idx, poses, min_time=args.min_time)
            row["fps"], row["mrays"] = batch / sec, batch * height * width / sec / 1e6
            peak = peak_memory_bytes()
            if peak is not None:
                row["peak_gb"] = peak / 2**30
            if not args.no_rgb:
                sec = time_call(ours_rgb_jit, geometry, idx, poses, min_time=args.min_time)
                row["fps_rgb"] = batch / sec
                peak = peak_memory_bytes()
                if peak is not None:
                    row["peak_rgb_gb"] = peak / 2**30
            geom_head = np.asarray(compiled(geometry, idx, poses)[3][:64])
            rows.append(row)
            jobs.append((camera, poses, geom_head))
            print("# " + json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()}),
                  flush=True)

    # mjx.ray on the same poses; lax.map over chunks of frames bounds its memory.
    refs = {}
    for row, (camera, poses, geom_head) in zip(rows, jobs):
        if args.no_reference or row["batch"] not in ref_batches:
            continue
        if camera not in refs:
            ref_one = make_mjx_ray_renderer(camera)
            ref_chunk = max(1, args.ref_chunk_rays // (camera.height * camera.width))
            refs[camera] = jax.jit(lambda m, d, p, ref_one=ref_one, ref_chunk=ref_chunk: jax.lax.map(
                lambda q: ref_one(m, d, q), p, batch_size=min(ref_chunk, p.shape[0])))
        sec = time_call(refs[camera], mx0, dx0, poses, min_time=args.min_time, min_reps=2)
        rays = row["batch"] * camera.height * camera.width
        row["ref_fps"], row["ref_mrays"] = row["batch"] / sec, rays / sec / 1e6
        row["speedup"] = row["fps"] / row["ref_fps"]
        # Same geom as mjx.ray where ours hits a non-cylinder (mjx.ray skips cylinders).
        ref_geom = np.asarray(refs[camera](mx0, dx0, poses[:64])[1])
        check = (geom_head >= 0) & ~np.isin(geom_head, cylinder_slots)
        row["ref_agree"] = float(np.mean(geom_head[check] == ref_geom[check])) if check.any() else 1.0
        print("# " + json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()}),
              flush=True)
    if counts.get("cylinder"):
        print(f"# note: mjx.ray has no cylinder test and skips this scene's {counts['cylinder']} cylinders")
    return rows


# --------------------------------------------------------------------------------------
# env and ppo suites (their code lives in benchmark_env.py / benchmark_ppo.py beside this file)


def _env_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("env suite")
    g.add_argument("--env-batches", default="1024,4096", help="comma-separated batch sizes")
    g.add_argument("--env-res", default="64x64,128x128", help="comma-separated HxW resolutions")
    g.add_argument("--env-steps", type=int, default=32, help="steps per timed rollout")
    g.add_argument("--env-scenes", type=int, default=25, help="train scenes in the pool")
    g.add_argument("--env-presets", default="easy",
                   help="comma-separated house presets (HouseConfig.preset), each timed in the same run: easy,hard "
                        "gives the hard houses beside the easy ones (default easy)")


@suite("env", _env_flags)
def env_suite(args) -> list[dict]:
    import benchmark_env

    return benchmark_env.run(parse_ints(args.env_batches), parse_res(args.env_res), args.env_steps, args.env_scenes,
                             min_time=args.min_time, presets=args.env_presets.split(","))


def _ppo_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("ppo suite")
    g.add_argument("--ppo-envs", type=int, default=1024, help="envs per update")
    g.add_argument("--ppo-res", default="128x128", help="frame HxW")
    g.add_argument("--ppo-rollout", type=int, default=32, help="steps per env per update")
    g.add_argument("--ppo-resnet", default="resnet18", help="the policy's ResNet")
    g.add_argument("--ppo-width", default="64", help="comma-separated ResNet widths to time")
    g.add_argument("--ppo-epochs", type=int, default=2, help="PPO passes over each rollout")
    g.add_argument("--ppo-minibatches", type=int, default=8, help="minibatches per pass")
    g.add_argument("--ppo-updates", type=int, default=3, help="timed updates after the compiling one")
    g.add_argument("--ppo-scenes", type=int, default=25, help="training scenes in the pool")
    g.add_argument("--ppo-dtype", default="float32",
                   help="comma-separated ResNet compute dtypes to time (float32, bfloat16)")


@suite("ppo", _ppo_flags)
def ppo_suite(args) -> list[dict]:
    import benchmark_ppo

    return [benchmark_ppo.run(args.ppo_envs, parse_res(args.ppo_res)[0], args.ppo_rollout, args.ppo_resnet, width,
                              args.ppo_epochs, args.ppo_minibatches, args.ppo_updates, args.ppo_scenes,
                              min_time=args.min_time, dtype=dtype)
            for width in parse_ints(args.ppo_width) for dtype in args.ppo_dtype.split(",")]


def _agent_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("agent suite")
    g.add_argument("--agent-batches", default="1024", help="comma-separated batch sizes")
    g.add_argument("--agent-res", default="128x128", help="comma-separated HxW resolutions")
    g.add_argument("--agent-steps", type=int, default=16, help="steps per timed rollout")
    g.add_argument("--agent-scenes", type=int, default=25, help="scenes in the pool")
    g.add_argument("--agent-name", default="fbe", help="the registered agent to time (fbe, random_sample, random)")
    g.add_argument("--agent-segmenter", default="noisy", help="oracle or noisy: labels the agent's maps read")
    g.add_argument("--agent-option", type=parse_agent_option, action="append", default=[], metavar="KEY=VALUE",
                   help="a setting of the agent (as eval_objectnav.py's --agent-option); repeatable")
    g.add_argument("--agent-reference-option", type=parse_agent_option, action="append", default=None,
                   metavar="KEY=VALUE", help="also time the agent with this setting changed, in the same run "
                   "(e.g. verify_goal_pixels=0: without the check before STOP); repeatable")
    g.add_argument("--agent-variant", action="append", default=[], metavar="NAME:KEY=VALUE[,KEY=VALUE]",
                   help="also time the agent with these settings under NAME, in the same run; keys map.FIELD "
                   "set MapConfig fields (e.g. map.packed_window=False, the byte-layout M2D), wrapper.cloud=True "
                   "plays it on the wrapper with M3D (for an agent that reads none); repeatable")
    g.add_argument("--agent-preset", default="easy", help="house preset (HouseConfig.preset): easy or hard")
    g.add_argument("--agent-rounds", type=cli.positive_int, default=1,
                   help="time the agent, its reference and variants this many times in turn, each figure the median "
                        "(a shared CPU's load then falls on all alike; every state is kept, so not for the GPU)")


def parse_agent_option(text: str) -> tuple[str, object]:
    from eval_objectnav import parse_option  # sibling module; imported only when the flag is given

    return parse_option(text)


@suite("agent", _agent_flags)
def agent_suite(args) -> list[dict]:
    import benchmark_agent

    reference = None if args.agent_reference_option is None else dict(args.agent_reference_option)
    return benchmark_agent.run(parse_ints(args.agent_batches), parse_res(args.agent_res), args.agent_steps,
                               args.agent_scenes, args.agent_name, args.agent_segmenter, min_time=args.min_time,
                               options=dict(args.agent_option), reference_options=reference,
                               variants=dict(parse_agent_variant(v) for v in args.agent_variant), preset=args.agent_preset,
                               rounds=args.agent_rounds)


def parse_agent_variant(text: str) -> tuple[str, dict]:
    """``NAME:KEY=VALUE[,KEY=VALUE]`` -> (NAME, {KEY: VALUE}) (values as --agent-option's)."""
    import bench_common  # experiments/benchmarks/

    return bench_common.parse_variant(text)


def _scatter_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("scatter suite")
    g.add_argument("--scatter-batch", type=int, default=1024, help="maps updated at once (vmap)")
    g.add_argument("--scatter-updates", type=int, default=49152, help="cells written per map")
    g.add_argument("--scatter-cells", type=int, default=None,
                   help="cells per map (default: M2D's update window for the default camera and MapConfig, "
                        "view_window^2 x K = 181 x 181 x 15)")
    g.add_argument("--scatter-distinct", type=int, default=2000,
                   help="distinct cells hit per map in the 'clustered' pattern")


@suite("scatter", _scatter_flags)
def scatter_suite(args) -> list[dict]:
    """``zeros(cells).at[idx].max(1)`` per map, by dtype: M2D's scatter-max is uint8; int32 and
    float32 are the references. 'clustered' indices repeat ``--scatter-distinct`` cells (the
    contended case: many rays hit the same wall cells), 'spread' ones are uniform."""
    from ecl_jax.mapping.config import MapConfig
    from ecl_jax.mapping.map2d import view_window
    from ecl_jax.render import Camera

    if args.scatter_cells is None:
        map_cfg = MapConfig()
        args.scatter_cells = view_window(Camera(), map_cfg) ** 2 * map_cfg.num_channels
    b, u, c = args.scatter_batch, args.scatter_updates, args.scatter_cells
    for flag in ("batch", "updates", "cells"):
        if getattr(args, f"scatter_{flag}") <= 0:
            raise ValueError(f"--scatter-{flag}={getattr(args, f'scatter_{flag}')}: must be > 0")
    if not 0 < args.scatter_distinct <= c:
        raise ValueError(f"--scatter-distinct={args.scatter_distinct}: must be > 0 and <= --scatter-cells={c}")
    key_a, key_b = jax.random.split(jax.random.key(0))
    patterns = {"clustered": (jax.random.randint(key_a, (b, u), 0, args.scatter_distinct) * 7) % c,
                "spread": jax.random.randint(key_b, (b, u), 0, c)}
    rows = []
    for name, index in patterns.items():
        for dtype in (jnp.uint8, jnp.int32, jnp.float32):
            fn = jax.jit(jax.vmap(lambda i, v, dt=dtype: jnp.zeros((c,), dt).at[i].max(v)))
            seconds = time_call(fn, index, jnp.ones((b, u), dtype), min_time=args.min_time)
            rows.append({"pattern": name, "dtype": jnp.dtype(dtype).name, "batch": b, "updates": u,
                         "cells": c, "ms": 1e3 * seconds, "gupdates_per_s": b * u / seconds / 1e9})
            print(f"scatter-max {name:9s} {rows[-1]['dtype']:7s}: {rows[-1]['ms']:.2f} ms", flush=True)
    return rows


def _mapping_suite():
    import benchmark_mapping

    suite("mapping", benchmark_mapping.add_flags)(benchmark_mapping.run_from_args)


_mapping_suite()


def _pretrain_suite():
    import benchmark_pretrain

    def flags(p: argparse.ArgumentParser) -> None:
        benchmark_pretrain.add_flags(p)
        p.add_argument("--pretrain-config", action="append", default=[], metavar="FIELD=VALUE",
                       help="override of the pretraining config (repeatable), as benchmark_pretrain.py's "
                            "--config.FIELD=VALUE, e.g. --pretrain-config=model.stage_sizes='(1,1)'")

    suite("pretrain", flags)(lambda args: benchmark_pretrain.run_from_args(args, overrides=args.pretrain_config))


_pretrain_suite()


def _scaling_suite():
    import benchmark_scaling

    suite("scaling", benchmark_scaling.add_flags)(benchmark_scaling.run_from_args)


_scaling_suite()


# --------------------------------------------------------------------------------------


def markdown_table(rows: list[dict], date: str, card: str, command: str) -> str:
    keys = [k for k in rows[0]] if rows else []
    for row in rows[1:]:
        keys += [k for k in row if k not in keys]
    head = ["date", "card", "command"] + keys
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        cells = [date, card, f"`{command}`"]
        for k in keys:
            v = row.get(k, "")
            cells.append(f"{v:,.1f}" if isinstance(v, float) and abs(v) >= 100 else
                         f"{v:.3g}" if isinstance(v, float) else str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def build_parser():
    parser = cli.parser(__doc__)
    parser.add_argument("--suite", required=True, choices=sorted(SUITES), help="the suite to run")
    parser.add_argument("--min-time", type=cli.nonnegative_float, default=1.0,
                        help="seconds of timed calls per measurement")
    parser.add_argument("--json", default=None, help="also write the rows to this JSON file")
    for add in SUITE_FLAGS.values():
        add(parser)
    return parser


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser().parse_args(argv)
    command = "python experiments/benchmark.py " + " ".join(shlex.quote(a) for a in argv)
    date = datetime.date.today().isoformat()
    card = device_name()
    print(f"# {date} {card} jax {jax.__version__}: {command}", flush=True)
    rows = SUITES[args.suite](args)
    print(markdown_table(rows, date, card, command))
    if args.json:
        write_json(cli.output_file(args.json),
                   {"date": date, "card": card, "command": command, "suite": args.suite, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
