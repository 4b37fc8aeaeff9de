"""Environment benchmark: ObjectNav steps/s with random actions (auto-reset on).

Called by ``experiments/benchmark.py --suite=env``; also runnable alone:

    python experiments/benchmark_env.py --batches=1024,4096 --res=64x64,128x128

Reference in the same run: the renderer alone on the same poses and scenes.
"""

from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np


def best_time(fn, *args, repeats: int = 3) -> float:
    """Best of ``repeats`` wall-clock seconds of ``fn(*args)`` after a warm-up call."""
    out = fn(*args)
    jax.block_until_ready(out)
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - start)
    return best


def run(batches, resolutions, steps: int = 32, num_scenes: int = 25, split: str = "train") -> list[dict]:
    from ecl_jax.render import make_renderer
    from ecl_jax.scenes.build import generate_split
    from ecl_jax.scenes.config import HouseConfig
    from ecl_jax.scenes.pool import make_pool
    from ecl_jax.sim.env import EnvConfig, ObjectNavEnv
    from ecl_jax.sim.episodes import generate_episodes
    from ecl_jax.sim.wrappers import wrap_for_training

    cfg = HouseConfig()
    houses, nav, _ = generate_split(split, num_scenes, cfg=cfg, progress=False)
    pool = make_pool(houses, cfg, navigation=nav)
    episodes = generate_episodes(pool.navigation, 2048, seed=0, pool_fingerprint=pool.fingerprint)
    rows = []
    for (h, w) in resolutions:
        env = ObjectNavEnv(pool, episodes, EnvConfig(height=h, width=w))
        batched = wrap_for_training(env)
        render = make_renderer(env.camera, pool.geometry.geom_type)
        for batch in batches:
            @jax.jit
            def rollout(state, key):
                def body(state, key):
                    actions = jax.random.randint(key, (batch,), 0, 4)
                    state = batched.step(state, actions)
                    return state, state.reward.sum()
                return jax.lax.scan(body, state, jax.random.split(key, steps))

            @jax.jit
            def render_only(scenes, poses):
                def body(carry, pose):
                    geometry = jax.tree.map(lambda x: x[scenes], pool.geometry)
                    frame = jax.vmap(render)(geometry, pose)
                    return carry + frame.depth.sum(), None
                return jax.lax.scan(body, 0.0, poses)[0]

            state = jax.jit(batched.reset)(jax.random.split(jax.random.PRNGKey(0), batch))
            seconds = best_time(rollout, state, jax.random.PRNGKey(1))
            scenes = state.pipeline_state.scene
            poses = jnp.broadcast_to(jnp.concatenate([state.pipeline_state.xy, state.pipeline_state.yaw[:, None]], -1),
                                     (steps, batch, 3))
            render_s = best_time(render_only, scenes, poses)
            rows.append({"batch": batch, "res": f"{h}x{w}", "env_steps_per_s": batch * steps / seconds,
                         "render_frames_per_s": batch * steps / render_s})
            print(f"env  batch {batch:5d} {h}x{w}: {rows[-1]['env_steps_per_s']:12,.0f} steps/s   "
                  f"(renderer alone {rows[-1]['render_frames_per_s']:12,.0f} frames/s)", flush=True)
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--batches", default="1024,4096")
    parser.add_argument("--res", default="64x64,128x128")
    parser.add_argument("--steps", type=int, default=32)
    parser.add_argument("--scenes", type=int, default=25)
    args = parser.parse_args(argv)
    batches = [int(b) for b in args.batches.split(",")]
    resolutions = [tuple(int(v) for v in r.split("x")) for r in args.res.split(",")]
    print(f"device: {jax.devices()[0].device_kind}")
    run(batches, resolutions, args.steps, args.scenes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
