"""Agent benchmark: FBE steps/s (environment, segmenter, both maps, frontiers, planner).

Called by ``experiments/benchmark.py --suite=agent``; also runnable alone:

    python experiments/benchmark_agent.py --batches=1024 --res=128x128

Reference in the same run: the environment alone (random actions, same batch and
resolution), and the environment with mapping but a random agent.
"""

from __future__ import annotations

import argparse
import sys

import jax
import jax.numpy as jnp
import numpy as np


from benchmark_env import best_time as _time  # noqa: E402  (sibling script)


def agent_cfg_window() -> int:
    from ecl_jax.agents.modular import ModularConfig

    return ModularConfig().window


def planner_call(window: int, batch: int, cell: float = 0.1):
    """A jitted full (unwatched) geodesic solve on ``batch`` random-obstacle windows."""
    from ecl_jax.planning.geodesic import geodesic_distance

    rng = np.random.default_rng(0)
    free = rng.uniform(size=(batch, window, window)) > 0.05
    source = np.zeros_like(free)
    source[:, window // 2, window // 2] = True
    free |= source
    free, source = jnp.asarray(free), jnp.asarray(source)
    solve = jax.jit(jax.vmap(lambda f, s: geodesic_distance(f, s, cell)))
    return lambda: solve(free, source)


def run(batches, resolutions, steps: int = 16, num_scenes: int = 25, agent_name: str = "fbe",
        segmenter: str = "noisy") -> list[dict]:
    import ecl_jax.agents.modular  # noqa: F401
    from ecl_jax.agents import get_agent
    from ecl_jax.mapping import MappingWrapper
    from ecl_jax.perception.segmenter import make_segmenter
    from ecl_jax.scenes.build import generate_split
    from ecl_jax.scenes.config import HouseConfig
    from ecl_jax.scenes.pool import make_pool
    from ecl_jax.sim.env import EnvConfig, ObjectNavEnv
    from ecl_jax.sim.episodes import generate_episodes
    from ecl_jax.sim.evaluate import agent_view
    from ecl_jax.sim.wrappers import AutoResetWrapper

    cfg = HouseConfig()
    houses, nav, _ = generate_split("train", num_scenes, cfg=cfg, progress=False)
    pool = make_pool(houses, cfg, navigation=nav)
    episodes = generate_episodes(pool.navigation, 2048, seed=0, pool_fingerprint=pool.fingerprint)
    rows = []
    for (h, w) in resolutions:
        base = AutoResetWrapper(ObjectNavEnv(pool, episodes, EnvConfig(height=h, width=w)))
        mapped = MappingWrapper(base, make_segmenter(segmenter))
        agent = get_agent(agent_name, mapped)
        for batch in batches:
            def rollout_fn(env, use_agent):
                step = jax.vmap(env.step)

                @jax.jit
                def rollout(state, carry, key):
                    def body(loop, key):
                        state, carry = loop
                        keys = jax.random.split(key, batch)
                        if use_agent:
                            carry, action = jax.vmap(agent.act)(carry, agent_view(state), keys)
                        else:
                            action = jax.random.randint(key, (batch,), 1, 4)
                        state = step(state, action)
                        return (state, carry), state.reward.sum()
                    return jax.lax.scan(body, (state, carry), jax.random.split(key, steps))
                return rollout

            keys = jax.random.split(jax.random.PRNGKey(0), batch)
            carry = jax.vmap(agent.init)(keys)
            env_state = jax.jit(jax.vmap(base.reset))(keys)
            map_state = jax.jit(jax.vmap(mapped.reset))(keys)
            env_s = _time(rollout_fn(base, False), env_state, carry, jax.random.PRNGKey(1))
            map_s = _time(rollout_fn(mapped, False), map_state, carry, jax.random.PRNGKey(1))
            agent_s = _time(rollout_fn(mapped, True), map_state, carry, jax.random.PRNGKey(1))
            n = batch * steps
            plan_ms = 1e3 * _time(planner_call(agent_cfg_window(), batch))
            row = {"batch": batch, "res": f"{h}x{w}", "agent": agent_name, "segmenter": segmenter,
                   "agent_steps_per_s": n / agent_s, "env_mapping_steps_per_s": n / map_s, "env_steps_per_s": n / env_s,
                   "mapping_overhead": map_s / env_s - 1.0, "geodesic_ms_per_batch_call": plan_ms}
            rows.append(row)
            print(f"agent {agent_name} batch {batch} {h}x{w}: {row['agent_steps_per_s']:10,.0f} steps/s; env+maps "
                  f"{row['env_mapping_steps_per_s']:10,.0f}; env alone {row['env_steps_per_s']:10,.0f} "
                  f"(mapping adds {100 * row['mapping_overhead']:.0f}%); one full geodesic solve for the batch "
                  f"{plan_ms:.1f} ms", flush=True)
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--batches", default="1024")
    parser.add_argument("--res", default="128x128")
    parser.add_argument("--steps", type=int, default=16)
    parser.add_argument("--scenes", type=int, default=25)
    parser.add_argument("--agent", default="fbe")
    parser.add_argument("--segmenter", default="noisy")
    args = parser.parse_args(argv)
    print(f"device: {jax.devices()[0].device_kind}")
    run([int(b) for b in args.batches.split(",")], [tuple(int(v) for v in r.split("x")) for r in args.res.split(",")],
        args.steps, args.scenes, args.agent, args.segmenter)
    return 0


if __name__ == "__main__":
    sys.exit(main())
