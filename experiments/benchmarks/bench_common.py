"""What the benchmark scripts beside this file share: the scene pool and env they time, the
pretraining trainer, a jitted random-action rollout, and the timing of it in steps (frames) per
second.

Used by ``benchmark.py`` (``time_call``) and the ``benchmark_env`` / ``_mapping`` / ``_agent`` /
``_ppo`` / ``_pretrain`` / ``_scaling`` suites; imported as a sibling module
(``experiments/benchmarks/`` on ``sys.path``, as when a script there is run). Every timing is
wall-clock seconds after a compiling call, with the device work waited for
(``jax.block_until_ready``).
"""

from __future__ import annotations

import dataclasses
import functools
import statistics
import time
from typing import Any, Callable

import jax

NUM_EPISODES = 2048  # episodes drawn for every benchmark pool (seed 0)


def parse_variant(text: str, flag: str = "--agent-variant") -> tuple[str, dict]:
    """``NAME:KEY=VALUE[,KEY=VALUE]`` -> (NAME, {KEY: VALUE}) (values as eval_objectnav.py's
    ``--agent-option``); ``flag`` names the option in the error."""
    from eval_objectnav import parse_option  # experiments/; imported only when a variant is given

    name, _, rest = text.partition(":")
    if not name:
        raise ValueError(f"{flag}={text!r}: needs NAME:KEY=VALUE[,KEY=VALUE]")
    return name, dict(parse_option(item) for item in filter(None, rest.split(",")))


def time_call(fn, *args, min_time: float = 1.0, min_reps: int = 3, max_reps: int = 100) -> float:
    """Median seconds per call of ``fn(*args)`` after one warm-up call (compile excluded)."""
    jax.block_until_ready(fn(*args))
    times, total = [], 0.0
    while len(times) < min_reps or (total < min_time and len(times) < max_reps):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
        total += times[-1]
    return statistics.median(times)


# --------------------------------------------------------------------------------------
# pool and env


@functools.lru_cache(maxsize=2)
def scene_pool(num_scenes: int, split: str = "train", num_episodes: int = NUM_EPISODES, preset: str = "easy"):
    """``(pool, episodes)``: the first ``num_scenes`` scenes of ``split`` (generated
    deterministically with ``HouseConfig.preset(preset)``, nothing downloaded) as a
    ``ScenePool``, and ``num_episodes`` episodes in it (seed 0, the preset's start distances).

    Cached (the pool is read-only), so suites run one after another in a process (the tests)
    build it once.
    """
    from ecl_jax.scenes.build import generate_split
    from ecl_jax.scenes.config import HouseConfig
    from ecl_jax.scenes.pool import make_pool
    from ecl_jax.sim.episodes import generate_episodes

    cfg = HouseConfig.preset(preset)
    houses, nav, _ = generate_split(split, num_scenes, cfg=cfg, progress=False)
    pool = make_pool(houses, cfg, navigation=nav)
    episodes = generate_episodes(pool.navigation, num_episodes, seed=0, min_start_distance=cfg.min_start_distance,
                                 max_start_distance=cfg.max_start_distance, pool_fingerprint=pool.fingerprint,
                                 max_reach=cfg.map_reach)
    return pool, episodes


def make_env(num_scenes: int, res: tuple[int, int], split: str = "train", preset: str = "easy"):
    """An unwrapped ``ObjectNavEnv`` on :func:`scene_pool` ``(num_scenes, split, preset=preset)``
    rendering ``res = (height, width)`` pixel frames (default ``EnvConfig`` otherwise; the
    preset's world-fixed texture, flat for easy); its pool is ``env.pool``. Batch it with
    ``wrap_for_training`` or ``VmapWrapper(AutoResetWrapper(env))``."""
    from ecl_jax.render import RenderConfig
    from ecl_jax.scenes.config import HouseConfig
    from ecl_jax.sim.env import EnvConfig, ObjectNavEnv

    pool, episodes = scene_pool(num_scenes, split, preset=preset)
    height, width = res
    texture = HouseConfig.preset(preset).texture_cell
    return ObjectNavEnv(pool, episodes, EnvConfig(height=height, width=width),
                        render_config=RenderConfig(texture_cell=texture) if texture else None)


def batch_keys(batch: int, seed: int = 0) -> jax.Array:
    """``batch`` PRNG keys, uint32[batch, 2], split from ``PRNGKey(seed)``: one per env."""
    return jax.random.split(jax.random.PRNGKey(seed), batch)


_latest_pretrain_trainer: dict = {}   # {(config JSON, mesh): (env, trainer)}: the latest one built


def pretrain_trainer(cfg, mesh=None):
    """``(env, trainer)``: the exploration env of the pretraining config ``cfg`` and its
    ``Trainer`` on ``mesh`` (all devices by default). The latest pair built is kept, so a suite
    that asks for the config and mesh the previous one timed (the scaling suite's one-device row
    at the pretrain suite's size, as in the tests) reuses its traced and compiled programs
    instead of tracing, lowering and compiling (or loading) them again."""
    from ecl_jax.pretrain import build_env, make_trainer
    from ecl_jax.rl.distributed import make_mesh

    mesh = make_mesh() if mesh is None else mesh
    key = (cfg.to_json_best_effort(sort_keys=True), mesh)
    if key not in _latest_pretrain_trainer:
        _latest_pretrain_trainer.clear()
        env = build_env(cfg)
        _latest_pretrain_trainer[key] = (env, make_trainer(cfg, env, mesh=mesh))
    return _latest_pretrain_trainer[key]


# --------------------------------------------------------------------------------------
# rollout


def make_rollout(step: Callable, batch: int, steps: int, *, first_action: int = 0,
                 policy: "Callable | None" = None, donate: bool = False):
    """A jitted ``rollout(state, key) -> state``: ``steps`` steps of a batch of ``batch`` envs
    under ``jax.lax.scan``, returning the final state (something to block on).

    ``step(state, actions int32[batch]) -> state`` steps the whole batch (``batched.step`` of a
    ``VmapWrapper``, or ``jax.vmap(env.step)``). Actions are uniform in
    ``[first_action, NUM_ACTIONS)``, drawn from ``key`` (0 = STOP included; 1 leaves it out), or
    with ``policy(carry, state, key) -> (carry, actions)`` given, the policy's: then the rolled
    state is the pair ``(env_state, carry)``. ``donate``: the input state is donated (thread the
    output into the next call; see :func:`time_steps` ``thread``).
    """
    from ecl_jax.sim.motion import NUM_ACTIONS

    def body(loop, key):
        if policy is None:
            return step(loop, jax.random.randint(key, (batch,), first_action, NUM_ACTIONS)), None
        state, carry = loop
        carry, actions = policy(carry, state, key)
        return (step(state, actions), carry), None

    def rollout(state, key):
        return jax.lax.scan(body, state, jax.random.split(key, steps))[0]

    return jax.jit(rollout, donate_argnums=0 if donate else ())


def map2d_updates(obs: dict, camera, map_cfg, steps: int) -> Callable:
    """A jitted ``run(maps, probs) -> maps`` (maps donated): ``steps`` M2D updates of a batch
    of maps (B, ...) on the fixed frames ``obs`` (``depth``, ``pose``: (B, ...)) and class
    probabilities ``probs`` (B, H, W, C + 1), threaded through ``jax.lax.scan``. The module's
    ``update_map2d`` is looked up when ``run`` is traced (variants may replace its pieces)."""
    from ecl_jax.mapping import map2d

    def run(maps, probs):
        def body(maps, _):
            return jax.vmap(lambda m, d, q, pose: map2d.update_map2d(m, d, q, pose, camera, map_cfg))(
                maps, obs["depth"], probs, obs["pose"]), None
        return jax.lax.scan(body, maps, None, length=steps)[0]

    return jax.jit(run, donate_argnums=0)


# --------------------------------------------------------------------------------------
# timing


@dataclasses.dataclass
class Timing:
    """What :func:`time_steps` measured."""

    seconds: float       # median wall-clock seconds per call (compile excluded)
    steps_per_s: float   # ``steps`` / ``seconds``: env steps (frames) or updates per second
    compile_s: float     # seconds to trace, lower and compile the call
    compiled: Any        # the compiled function (call it again without recompiling)
    state: Any = None    # with ``thread``: the last call's output (the state to go on with)


def time_steps(jitted, *args, steps: int = 1, min_time: float = 0.0, min_reps: int = 3,
               thread: "bool | Callable[[Any], Any]" = False) -> Timing:
    """Compiles ``jitted`` (a ``jax.jit`` function) for ``args``, then times it with
    :func:`time_call`: the median of at least ``min_reps`` calls and ``min_time`` seconds of
    calls after a warm-up one; ``steps`` is what one call does (e.g. batch x rollout steps),
    so ``steps_per_s = steps / seconds``.

    ``thread``: ``jitted(state, *rest)`` returns the next state, which is fed into the next
    call (so the state may be donated); the last one is returned as ``Timing.state``. A
    callable picks the next state out of the output instead (e.g. ``lambda out: out[0]`` for
    a trainer epoch's ``(state, metrics)``).
    """
    start = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    compile_s = time.perf_counter() - start
    box = list(args)

    next_state = thread if callable(thread) else (lambda out: out)

    def call():
        out = compiled(*box)
        if thread:
            box[0] = next_state(out)
        return out

    seconds = time_call(call, min_time=min_time, min_reps=min_reps)
    return Timing(seconds, steps / seconds, compile_s, compiled, box[0] if thread else None)
