"""Agent benchmark: FBE steps/s (environment, segmenter, both maps, frontiers, planner).

Called by ``experiments/benchmark.py --suite=agent``; also runnable alone:

    python experiments/benchmarks/benchmark_agent.py --batches=1024 --res=128x128

Reference in the same run: the environment alone (random actions, same batch and
resolution), and the environment with mapping but a random agent. ``reference_options``
adds one more: the same agent with other settings (e.g. ``{"verify_goal_pixels": 0}``, the
agent without its check before STOP), timed right after it on the same states.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys

import jax
import jax.numpy as jnp
import numpy as np

import bench_common  # sibling module (experiments/benchmarks/ is on sys.path)


def agent_cfg_window() -> int:
    from ecl_jax.agents.modular import ModularConfig

    return ModularConfig().window


def planner_call(window: int, batch: int, cell: float = 0.1):
    """A jitted full (unwatched) geodesic solve on ``batch`` random-obstacle windows."""
    from ecl_jax.geodesic import geodesic_distance

    rng = np.random.default_rng(0)
    free = rng.uniform(size=(batch, window, window)) > 0.05
    source = np.zeros_like(free)
    source[:, window // 2, window // 2] = True
    free |= source
    free, source = jnp.asarray(free), jnp.asarray(source)
    solve = jax.jit(jax.vmap(lambda f, s: geodesic_distance(f, s, cell)))
    return lambda: solve(free, source)


def run(batches, resolutions, steps: int = 16, num_scenes: int = 25, agent_name: str = "fbe",
        segmenter: str = "noisy", min_time: float = 0.0, options: "dict | None" = None,
        reference_options: "dict | None" = None, segmenter_checkpoint: "str | None" = None,
        variants: "dict[str, dict] | None" = None, preset: str = "easy", rounds: int = 1) -> list[dict]:
    """One row per resolution and batch. The goal's pair is timed and printed first: the
    environment alone, then the agent (each line as soon as it is measured, with its compile
    seconds); then, with ``reference_options``, the agent with ``{**options,
    **reference_options}``; then the environment with mapping under random moves and one
    geodesic solve. ``options``: the agent's settings (``get_agent`` keywords). ``min_time``:
    seconds of timed calls per figure (at least 3 calls). ``segmenter_checkpoint``: the
    detector of ``segmenter="learned"``. ``variants``: name -> settings of more agents timed after
    it the same way (row key ``variant_<name>_steps_per_s``); ``wrapper.cloud=True`` plays it on
    the wrapper with M3D (the agent's own plays on the maps it reads: ``Agent.reads_cloud``);
    settings ``map.FIELD`` change the
    agent's MapConfig instead (its own mapped env, e.g. ``map.packed_window=False``), and that env
    with its maps is timed under random moves too (``variant_<name>_env_mapping_steps_per_s``, as
    ``env_mapping_steps_per_s``). ``preset``: the houses
    (``HouseConfig.preset``), with the map size eval_objectnav.py gives them. ``rounds`` > 1: the agent,
    its reference and variants are timed again, one after another, ``rounds - 1`` more times, and
    each figure is the median of its rounds (on a shared machine, a load that comes and goes then
    falls on all of them alike; every program's state is kept until the end)."""
    from brax.envs.wrappers.training import VmapWrapper

    import ecl_jax.agents.modular  # noqa: F401
    from ecl_jax.agents import get_agent
    from ecl_jax.mapping import MapConfig, MappingWrapper, map_size_for
    from ecl_jax.scenes.config import HouseConfig
    from ecl_jax.perception.segmenter import make_segmenter
    from ecl_jax.sim.evaluate import agent_view
    from ecl_jax.sim.wrappers import AutoResetWrapper

    rows = []
    options = dict(options or {})
    for (h, w) in resolutions:
        base = AutoResetWrapper(bench_common.make_env(num_scenes, (h, w), preset=preset))
        map_cfg = MapConfig(size=max(map_size_for(HouseConfig.preset(preset), MapConfig().cell_size), MapConfig().size))
        mapped = MappingWrapper(base, make_segmenter(segmenter, checkpoint=segmenter_checkpoint), map_cfg)
        agent = get_agent(agent_name, mapped, **options)
        played = mapped.with_cloud(agent.reads_cloud)  # the maps the agent reads; env + maps below keeps both
        reference = None if reference_options is None else get_agent(agent_name, mapped,
                                                                      **{**options, **reference_options})
        for batch in batches:
            n = batch * steps
            label = f"agent {agent_name} batch {batch} {h}x{w}:"

            def rollout(env, use_agent=None):
                def policy(carry, state, key):
                    return jax.vmap(use_agent.act)(carry, agent_view(state), jax.random.split(key, batch))
                return bench_common.make_rollout(VmapWrapper(env).step, batch, steps, first_action=1,
                                                 policy=policy if use_agent is not None else None)

            keys = bench_common.batch_keys(batch)
            carry = jax.vmap(agent.init)(keys)
            env_state = jax.jit(VmapWrapper(base).reset)(keys)
            env_t = bench_common.time_steps(rollout(base), env_state, jax.random.PRNGKey(1), steps=n,
                                            min_time=min_time)
            print(f"# {label} env alone {env_t.steps_per_s:,.0f} steps/s (compile {env_t.compile_s:.1f} s)", flush=True)
            del env_state
            map_state = jax.jit(VmapWrapper(mapped).reset)(keys)
            play_state = map_state if played.cloud == mapped.cloud else jax.jit(VmapWrapper(played).reset)(keys)
            agent_t = bench_common.time_steps(rollout(played, agent), (play_state, carry), jax.random.PRNGKey(1),
                                              steps=n, min_time=min_time)
            timed = {"agent": (agent_t, ((play_state, carry), jax.random.PRNGKey(1)))}  # re-timed with ``rounds``
            print(f"# {label} {agent_t.steps_per_s:,.0f} steps/s (compile {agent_t.compile_s:.1f} s) beside env alone "
                  f"{env_t.steps_per_s:,.0f} steps/s", flush=True)
            ref_t = None
            if reference is not None:
                ref_args = ((play_state, jax.vmap(reference.init)(keys)), jax.random.PRNGKey(1))
                ref_t = bench_common.time_steps(rollout(played, reference), *ref_args, steps=n, min_time=min_time)
                timed["reference"] = (ref_t, ref_args)
                print(f"# {label} with {reference_options}: {ref_t.steps_per_s:,.0f} steps/s "
                      f"(compile {ref_t.compile_s:.1f} s)", flush=True)
            variant_rows = {}
            for name, settings in (variants or {}).items():
                fields = {k[4:]: v for k, v in settings.items() if k.startswith("map.")}
                cloud = settings.get("wrapper.cloud", played.cloud)
                env_v, state_v = played, play_state
                if fields or cloud != played.cloud:
                    env_v = MappingWrapper(base, mapped.segmenter, dataclasses.replace(map_cfg, **fields), cloud=cloud)
                    state_v = jax.jit(VmapWrapper(env_v).reset)(keys)
                other = get_agent(agent_name, env_v, **{**options, **{k: v for k, v in settings.items()
                                                                      if not k.startswith(("map.", "wrapper."))}})
                var_args = ((state_v, jax.vmap(other.init)(keys)), jax.random.PRNGKey(1))
                var_t = bench_common.time_steps(rollout(env_v, other), *var_args, steps=n, min_time=min_time)
                if rounds > 1:
                    timed[name] = (var_t, var_args)
                variant_rows[f"variant_{name}_steps_per_s"] = var_t.steps_per_s
                variant_rows[f"variant_{name}_options"] = format_options(settings)
                print(f"# {label} variant {name} ({format_options(settings)}): {var_t.steps_per_s:,.0f} steps/s "
                      f"(compile {var_t.compile_s:.1f} s)", flush=True)
                if fields:  # the env with this variant's maps under random moves, as env + maps below
                    env_m = env_v.with_cloud(True)
                    state_m = state_v if env_m.cloud == env_v.cloud else jax.jit(VmapWrapper(env_m).reset)(keys)
                    maps_v = bench_common.time_steps(rollout(env_m), state_m, jax.random.PRNGKey(1), steps=n,
                                                     min_time=min_time)
                    variant_rows[f"variant_{name}_env_mapping_steps_per_s"] = maps_v.steps_per_s
                    print(f"# {label} variant {name}: env + its maps {maps_v.steps_per_s:,.0f} steps/s "
                          f"(compile {maps_v.compile_s:.1f} s)", flush=True)
                del state_v, var_args
            if rounds > 1:
                agent_t, ref_t, variant_rows = retime(timed, rounds, n, min_time, label, agent_t, ref_t, variant_rows)
            del timed, play_state
            map_t = bench_common.time_steps(rollout(mapped), map_state, jax.random.PRNGKey(1), steps=n,
                                            min_time=min_time)
            plan_ms = 1e3 * bench_common.time_call(planner_call(agent_cfg_window(), batch), min_time=min_time)
            row = {"batch": batch, "res": f"{h}x{w}", "agent": agent_name, "segmenter": segmenter, "preset": preset,
                   "map_size": map_cfg.size, **variant_rows,
                   "agent_steps_per_s": agent_t.steps_per_s,
                   **({} if ref_t is None else {"reference_options": format_options(reference_options),
                                                "reference_agent_steps_per_s": ref_t.steps_per_s}),
                   "env_mapping_steps_per_s": map_t.steps_per_s,
                   "env_steps_per_s": env_t.steps_per_s, "mapping_overhead": map_t.seconds / env_t.seconds - 1.0,
                   "geodesic_ms_per_batch_call": plan_ms}
            rows.append(row)
            reference_text = "" if ref_t is None else f" (with {row['reference_options']}: {ref_t.steps_per_s:,.0f})"
            print(f"{label} {row['agent_steps_per_s']:10,.0f} steps/s{reference_text}; env+maps "
                  f"{row['env_mapping_steps_per_s']:10,.0f}; env alone {row['env_steps_per_s']:10,.0f} "
                  f"(mapping adds {100 * row['mapping_overhead']:.0f}%); one full geodesic solve for the batch "
                  f"{plan_ms:.1f} ms", flush=True)
    return rows


def retime(timed: dict, rounds: int, steps: int, min_time: float, label: str, agent_t, ref_t, variant_rows: dict):
    """The agent's, its reference's and its variants' timings (``timed``: name -> (Timing, its
    arguments)) as the median over ``rounds``: the first (already made) and ``rounds - 1`` more,
    each round timing every program once in turn. Returns (agent_t, ref_t, variant_rows) updated."""
    seconds = {name: [t.seconds] for name, (t, _) in timed.items()}
    for _ in range(rounds - 1):
        for name, (t, args) in timed.items():
            seconds[name].append(bench_common.time_call(t.compiled, *args, min_time=min_time))
    median = {name: statistics.median(s) for name, s in seconds.items()}
    for name, s in seconds.items():
        print(f"# {label} {name} over {rounds} rounds: " + ", ".join(f"{steps / x:,.0f}" for x in s)
              + f" steps/s (median {steps / median[name]:,.0f})", flush=True)
    agent_t = dataclasses.replace(agent_t, seconds=median["agent"], steps_per_s=steps / median["agent"])
    if ref_t is not None:
        ref_t = dataclasses.replace(ref_t, seconds=median["reference"], steps_per_s=steps / median["reference"])
    variant_rows = {**variant_rows, **{f"variant_{name}_steps_per_s": steps / median[name] for name in median
                                       if name not in ("agent", "reference")}, "rounds": rounds}
    return agent_t, ref_t, variant_rows


def format_options(options: dict) -> str:
    """``{"verify_goal_pixels": 0}`` -> ``"verify_goal_pixels=0"`` (a table cell)."""
    return " ".join(f"{k}={v}" for k, v in options.items())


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
