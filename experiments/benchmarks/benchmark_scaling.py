"""Data-parallel scaling of pretraining: end-to-end frames/s on 1, 2, 4, ... devices of one
host with the per-device batch fixed, parameters checked identical on every device.

Called by ``experiments/benchmark.py --suite=scaling``; also runnable alone:

    python experiments/benchmarks/benchmark_scaling.py --devices=1,2,4 --envs-per-device=256
    XLA_FLAGS=--xla_force_host_platform_device_count=2 python experiments/benchmarks/benchmark_scaling.py --tiny   # CPU smoke
    ... benchmark_scaling.py --tiny --config.model.stage_sizes="(1,)"   # any config field, as benchmark_pretrain.py's

Efficiency on n devices = frames/s(n) / (n * frames/s(1)). The reference is the
one-device run of the same call.
"""

from __future__ import annotations

import argparse
import sys

import jax
import numpy as np

import bench_common  # sibling module (experiments/benchmarks/ is on sys.path)


def _replicas_identical(params) -> bool:
    for leaf in jax.tree.leaves(params):
        shards = [np.asarray(s.data) for s in leaf.addressable_shards]
        if any(not np.array_equal(shards[0], s) for s in shards[1:]):
            return False
    return True


def run(device_counts, envs_per_device: int = 256, res=(128, 128), width: int = 32, updates: int = 3,
        tiny: bool = False, overrides=()) -> list[dict]:
    from ecl_jax.pretrain import default_config, make_trainer, tiny_config
    from ecl_jax.rl.configs import override_config
    from ecl_jax.rl.distributed import make_mesh

    available = len(jax.devices())
    rows, base_fps, env = [], None, None
    for n in device_counts:
        if n > available:
            print(f"scaling: {n} devices asked, {available} available: skipped", flush=True)
            continue
        cfg = tiny_config() if tiny else override_config(default_config(), {
            "env.height": res[0], "env.width": res[1], "model.width": width})
        cfg = override_config(cfg, {"ppo.num_envs": envs_per_device * n, "run.progress_bar": False,
                                    "run.tensorboard": False})
        cfg = override_config(cfg, list(overrides))
        mesh = make_mesh(jax.devices()[:n])
        if env is None:                      # the env depends on cfg.env alone: build it once
            env, trainer = bench_common.pretrain_trainer(cfg, mesh)   # the pretrain suite's if it timed cfg
        else:
            trainer = make_trainer(cfg, env, mesh=mesh)
        state = trainer.init(jax.random.key(0))
        timing = bench_common.time_steps(trainer.epoch, state, steps=cfg.ppo.num_envs * cfg.ppo.rollout_length,
                                         min_reps=updates, thread=lambda out: out[0])
        state, fps = timing.state, timing.steps_per_s
        base_fps = fps if n == 1 else base_fps
        row = {"devices": n, "envs": cfg.ppo.num_envs, "frames_per_s": fps,
               "efficiency": fps / (n * base_fps) if base_fps else None,
               "params_identical": _replicas_identical(state.params)}
        rows.append(row)
        eff = f"{100 * row['efficiency']:.0f}%" if row["efficiency"] is not None else "n/a (no 1-device run)"
        print(f"scaling {n} device(s), {cfg.ppo.num_envs} envs: {fps:10,.0f} frames/s, efficiency {eff}, "
              f"parameters identical on all devices: {row['params_identical']}", flush=True)
    return rows


def add_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("scaling suite")
    g.add_argument("--scaling-devices", default="1,2,4", help="comma-separated device counts to time")
    g.add_argument("--scaling-envs-per-device", type=int, default=256, help="envs on each device (fixed)")
    g.add_argument("--scaling-res", default="128x128", help="frame HxW")
    g.add_argument("--scaling-width", type=int, default=32, help="F_theta's ResNet width")
    g.add_argument("--scaling-updates", type=int, default=3, help="timed updates after the compiling one")
    g.add_argument("--scaling-tiny", action="store_true", help="the CPU test configuration")


def run_from_args(args) -> list[dict]:
    return run([int(v) for v in args.scaling_devices.split(",")], args.scaling_envs_per_device,
               tuple(int(v) for v in args.scaling_res.split("x")), args.scaling_width, args.scaling_updates,
               args.scaling_tiny)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--devices", default="1,2,4")
    parser.add_argument("--envs-per-device", type=int, default=256)
    parser.add_argument("--res", default="128x128")
    parser.add_argument("--width", type=int, default=32)
    parser.add_argument("--updates", type=int, default=3)
    parser.add_argument("--tiny", action="store_true")
    args, rest = parser.parse_known_args(argv)
    bad = [r for r in rest if not r.startswith("--config.")]
    if bad:
        parser.error(f"unrecognised arguments: {' '.join(bad)}")
    print(f"devices: {jax.devices()}")
    run([int(v) for v in args.devices.split(",")], args.envs_per_device if not args.tiny else 4,
        tuple(int(v) for v in args.res.split("x")), args.width, args.updates, args.tiny, overrides=rest)
    return 0


if __name__ == "__main__":
    sys.exit(main())
