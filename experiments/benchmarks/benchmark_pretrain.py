"""ECL pretraining benchmark: frames/s of the whole jitted update (E2-CL rollout, R_V/R_A, PPO +
L_CE + L_ECL) against the environment alone, measured in the same run.

    python experiments/benchmarks/benchmark_pretrain.py          # paper config: 256 envs, 128x128, R18/w32
    python experiments/benchmarks/benchmark_pretrain.py --envs=256,512 --width=32,64
    python experiments/benchmarks/benchmark_pretrain.py --preset=tiny --envs=8 --res=16x16 --width=8 \
        --scenes=1 --rollout=16 --minibatches=1      # CPU smoke run (the tests' tiny size)

Registered in ``experiments/benchmark.py`` as ``--suite=pretrain`` (``add_flags`` /
``run_from_args``; flags there are prefixed ``--pretrain-``). Columns: ``train_fps`` frames/s
of the full update (median over ``updates`` timed calls after the compiling one);
``env_fps`` the auto-resetting ObjectNav env alone (same batch, resolution and rollout length,
random actions); ``explore_env_fps`` the exploration env (segmenter, 512 points per frame,
area grid) alone; ``s_819k`` the paper's 819,200 frames at ``train_fps``;
``enc_gflop`` XLA's FLOP count of one F_theta forward pass on one frame; ``gflop_frame`` the
encoder work per trained frame, ``enc_gflop * (1 + 2 [R_V views] + 3 num_epochs [forward and
backward per PPO pass])`` (XLA's own count of the update is useless here: it counts each
``scan`` body once); ``tflops`` that work per second achieved, ``tflops_for_10k`` what 10,000
frames/s needs; ``peak_gb`` device memory.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import jax
import jax.numpy as jnp

import bench_common  # sibling module (experiments/benchmarks/ is on sys.path)

PAPER_FRAMES = 819_200


def _flops(compiled) -> "float | None":
    try:
        cost = compiled.cost_analysis()
    except Exception:  # noqa: BLE001 (not every backend reports costs)
        return None
    if isinstance(cost, (list, tuple)):
        cost = cost[0] if cost else None
    return float(cost["flops"]) if cost and "flops" in cost else None


def _peak_gb() -> "float | None":
    stats = jax.devices()[0].memory_stats()
    return None if not stats else stats.get("peak_bytes_in_use", 0) / 2**30


def _env_fps(env, states, num_envs: int, steps: int, reps: int) -> float:
    """Frames/s of ``steps`` vmapped steps of ``env`` with random moves (STOP excluded) from
    ``states``, a batch of ``num_envs`` of its states; median of ``reps`` calls."""
    rollout = bench_common.make_rollout(jax.vmap(env.step), num_envs, steps, first_action=1)
    return bench_common.time_steps(rollout, states, jax.random.key(2), steps=num_envs * steps,
                                   min_reps=reps).steps_per_s


def run(num_envs: int, res=(128, 128), rollout_length: int = 32, resnet: str = "resnet18",
        width: int = 32, num_epochs: int = 2, num_minibatches: int = 8, updates: int = 3,
        num_scenes: int = 25, segmenter: str = "noisy", overrides=(), preset: str = "paper") -> dict:
    """Times one configuration (the ``preset``'s config, the paper's by default, with these
    fields and ``overrides``)."""
    from ecl_jax.pretrain import E2CLNetwork, get_preset
    from ecl_jax.rl.configs import override_config

    h, w = res
    cfg = override_config(get_preset(preset), {
        "ppo.num_envs": num_envs, "ppo.rollout_length": rollout_length,
        "ppo.num_epochs": num_epochs, "ppo.num_minibatches": num_minibatches,
        "env.height": h, "env.width": w, "env.num_scenes": num_scenes,
        "env.segmenter": segmenter, "model.resnet": resnet, "model.width": width,
        "run.progress_bar": False, "run.tensorboard": False})
    cfg = override_config(cfg, list(overrides))
    env, trainer = bench_common.pretrain_trainer(cfg)
    state = trainer.init(jax.random.key(0))
    enc_flops = _flops(jax.jit(lambda p, x: trainer.network.apply(p, x, method=E2CLNetwork.encode))
                       .lower(state.params, jnp.zeros((1, h, w, 3), jnp.float32)).compile())
    passes = 1 + (2 if cfg.ecl.use_rv and cfg.ecl.explore == "e2cl" else 0) + 3 * num_epochs
    t0 = time.perf_counter()
    compiled = trainer.epoch.lower(state).compile()
    compile_s = time.perf_counter() - t0
    state, metrics = compiled(state)
    jax.block_until_ready(metrics)
    times = []
    for _ in range(updates):
        t0 = time.perf_counter()
        state, metrics = compiled(state)
        jax.block_until_ready(metrics)
        times.append(time.perf_counter() - t0)
    update_s = statistics.median(times)
    frames = num_envs * rollout_length
    gflop_frame = enc_flops * passes / 1e9 if enc_flops else None
    peak = _peak_gb()
    envs = state.actor.env_state  # the trainer's exploration-env states: no reset to compile
    env_fps = _env_fps(env.env, envs.pipeline_state, num_envs, rollout_length, max(updates, 2))
    explore_fps = _env_fps(env, envs, num_envs, rollout_length, max(updates, 2))
    train_fps = frames / update_s
    row = {"envs": num_envs, "res": f"{h}x{w}", "encoder": f"{resnet}/w{width}",
           "epochs x mb": f"{num_epochs}x{num_minibatches}", "train_fps": train_fps,
           "env_fps": env_fps, "explore_env_fps": explore_fps, "update_s": update_s,
           "s_819k": PAPER_FRAMES / train_fps, "compile_s": compile_s,
           "enc_gflop": enc_flops / 1e9 if enc_flops else None, "gflop_frame": gflop_frame,
           "tflops": gflop_frame * train_fps / 1e3 if gflop_frame else None,
           "tflops_for_10k": gflop_frame * 10.0 if gflop_frame else None, "peak_gb": peak,
           "loss": float(metrics["loss/total"])}
    line = (f"pretrain {num_envs} envs {h}x{w} {resnet}/w{width} {num_epochs}x{num_minibatches}: "
            f"{train_fps:10,.0f} frames/s trained (env alone {env_fps:10,.0f}, exploration env "
            f"{explore_fps:10,.0f}); {update_s:.3f} s/update; 819k frames in "
            f"{PAPER_FRAMES / train_fps:.0f} s")
    if gflop_frame:
        line += (f"; encoder {gflop_frame:.2f} GFLOP/frame = {row['tflops']:.1f} TFLOP/s "
                 f"(10k frames/s needs {row['tflops_for_10k']:.0f})")
    if peak:
        line += f"; peak {peak:.1f} GB"
    print(line, flush=True)
    return row


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x]


def add_flags(p: argparse.ArgumentParser, prefix: str = "pretrain-") -> None:
    g = p.add_argument_group("pretrain suite")
    g.add_argument(f"--{prefix}envs", default="256", help="comma-separated env batches")
    g.add_argument(f"--{prefix}res", default="128x128", help="frame HxW")
    g.add_argument(f"--{prefix}rollout", type=int, default=32, help="steps per env per update (ppo.rollout_length)")
    g.add_argument(f"--{prefix}resnet", default="resnet18", help="F_theta's ResNet (model.resnet)")
    g.add_argument(f"--{prefix}width", default="32", help="comma-separated ResNet widths")
    g.add_argument(f"--{prefix}epochs", type=int, default=2, help="PPO passes over each rollout")
    g.add_argument(f"--{prefix}minibatches", type=int, default=8, help="minibatches per pass")
    g.add_argument(f"--{prefix}updates", type=int, default=3, help="timed updates after the compiling one")
    g.add_argument(f"--{prefix}scenes", type=int, default=25, help="training scenes in the pool")
    g.add_argument(f"--{prefix}segmenter", default="noisy", help="oracle or noisy: labels of the points fed to F_phi")
    g.add_argument(f"--{prefix}preset", default="paper",
                   help="the config the flags above change (ecl_jax.pretrain's presets: paper, tiny, small, ...)")


def run_from_args(args, prefix: str = "pretrain_", overrides=()) -> list[dict]:
    a = lambda name: getattr(args, prefix + name)
    h, w = (int(x) for x in a("res").lower().split("x"))
    return [run(envs, (h, w), a("rollout"), a("resnet"), width, a("epochs"), a("minibatches"),
                a("updates"), a("scenes"), a("segmenter"), overrides, a("preset"))
            for envs in _ints(a("envs")) for width in _ints(a("width"))]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_flags(parser, prefix="")
    args, rest = parser.parse_known_args(argv)
    bad = [r for r in rest if not r.startswith("--config.")]
    if bad:
        parser.error(f"unrecognised arguments: {' '.join(bad)}")
    print(f"device: {jax.devices()[0].device_kind} x {jax.device_count()}")
    rows = run_from_args(args, prefix="", overrides=rest)
    keys = list(rows[0])
    print("\n| " + " | ".join(keys) + " |\n|" + "---|" * len(keys))
    for row in rows:
        print("| " + " | ".join(f"{v:,.1f}" if isinstance(v, float) and abs(v) >= 100 else
                                f"{v:.3g}" if isinstance(v, float) else str(v)
                                for v in row.values()) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
