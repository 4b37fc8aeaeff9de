"""Environment benchmark: ObjectNav steps/s with random actions (auto-reset on).

Called by ``experiments/benchmark.py --suite=env``; also runnable alone:

    python experiments/benchmarks/benchmark_env.py --batches=1024,4096 --res=64x64,128x128
    python experiments/benchmarks/benchmark_env.py --batches=4096 --res=128x128 --presets=easy,hard

Reference in the same run: the renderer alone on the same poses and scenes; with several
house presets (``HouseConfig.preset``), each preset's rows beside the first's (easy, the
recorded figures' houses).
"""

from __future__ import annotations

import argparse
import sys

import jax
import jax.numpy as jnp

import bench_common  # sibling module (experiments/benchmarks/ is on sys.path)


def run(batches, resolutions, steps: int = 32, num_scenes: int = 25, split: str = "train",
        min_time: float = 0.0, presets=("easy",)) -> list[dict]:
    """One row per preset, resolution and batch: ``env_steps_per_s`` (steps of the whole batch
    per second, ``steps``-step rollouts) and ``render_frames_per_s`` (the renderer alone, same
    scenes and poses, with the env's texture). ``min_time``: seconds of timed calls per figure
    (at least 3 calls). Rows name their ``preset`` when ``presets`` is not just easy."""
    from ecl_jax.render import make_renderer
    from ecl_jax.sim.wrappers import wrap_for_training

    rows = []
    named = tuple(presets) != ("easy",)
    for preset in presets:
        for (h, w) in resolutions:
            env = bench_common.make_env(num_scenes, (h, w), split, preset)
            pool = env.pool
            batched = wrap_for_training(env)
            render = make_renderer(env.camera, pool.geometry.geom_type, env.render_config)
            for batch in batches:
                rollout = bench_common.make_rollout(batched.step, batch, steps)

                @jax.jit
                def render_only(scenes, poses):
                    def body(carry, pose):
                        geometry = jax.tree.map(lambda x: x[scenes], pool.geometry)
                        frame = jax.vmap(render)(geometry, pose)
                        return carry + frame.depth.sum(), None
                    return jax.lax.scan(body, 0.0, poses)[0]

                state = jax.jit(batched.reset)(bench_common.batch_keys(batch))
                env_t = bench_common.time_steps(rollout, state, jax.random.PRNGKey(1), steps=batch * steps,
                                                min_time=min_time)
                scenes = state.pipeline_state.scene
                poses = jnp.broadcast_to(jnp.concatenate([state.pipeline_state.xy, state.pipeline_state.yaw[:, None]],
                                                         -1), (steps, batch, 3))
                render_t = bench_common.time_steps(render_only, scenes, poses, steps=batch * steps, min_time=min_time)
                row = {"preset": preset} if named else {}
                row.update({"batch": batch, "res": f"{h}x{w}", "env_steps_per_s": env_t.steps_per_s,
                            "render_frames_per_s": render_t.steps_per_s})
                rows.append(row)
                print(f"env  {preset + ' ' if named else ''}batch {batch:5d} {h}x{w}: {row['env_steps_per_s']:12,.0f} "
                      f"steps/s   (renderer alone {row['render_frames_per_s']:12,.0f} frames/s)", flush=True)
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--batches", default="1024,4096")
    parser.add_argument("--res", default="64x64,128x128")
    parser.add_argument("--steps", type=int, default=32)
    parser.add_argument("--scenes", type=int, default=25)
    parser.add_argument("--presets", default="easy", help="comma-separated house presets, e.g. easy,hard")
    args = parser.parse_args(argv)
    batches = [int(b) for b in args.batches.split(",")]
    resolutions = [tuple(int(v) for v in r.split("x")) for r in args.res.split(",")]
    print(f"device: {jax.devices()[0].device_kind}")
    run(batches, resolutions, args.steps, args.scenes, presets=args.presets.split(","))
    return 0


if __name__ == "__main__":
    sys.exit(main())
