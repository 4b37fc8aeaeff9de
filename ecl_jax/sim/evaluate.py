"""Running an agent over a set of episodes in one jitted loop on device.

Each environment of the batch plays exactly one episode; finished environments
are frozen (their state stops changing) until the longest episode ends, and the
metrics of the step where each one finished are kept.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from ecl_jax.sim.env import PRIVILEGED_OBS
from ecl_jax.sim.metrics import PER_EPISODE_KEYS


AGENT_VISIBLE_INFO = ("map2d", "map3d", "cloud", "neighbours", "labels", "steps")


def agent_view(state) -> dict:
    """What an agent may read: the observation (less its privileged entries, which only
    simulated segmenters read) plus the maps a mapping wrapper keeps (``info['map2d']``,
    ``info['labels']``, ...) and the step count, never privileged information."""
    view = {k: v for k, v in state.obs.items() if k not in PRIVILEGED_OBS}
    view.update({k: state.info[k] for k in AGENT_VISIBLE_INFO if k in state.info})
    return view


def make_rollout(env, agent, num_steps: int, record: bool = False, record_actions: bool = False,
                 tally=None):
    """Returns ``rollout(episode_indices (B,), key) -> (metrics {k: (B,)}, invalid (B,), frames)``.

    A ``lax.while_loop`` that stops as soon as every episode of the batch has
    ended (or after ``num_steps``). ``frames`` (with ``record``) holds the
    observations of environment 0 at every step, ``rgb`` (T, H, W, 3), ``depth``
    (T, H, W, 1), ``semantic`` (T, H, W), and every environment's world position
    ``xy`` (T, B, 2) and ``done`` (T, B) (steps after the loop stopped repeat the
    last values, with ``done`` set); otherwise it is empty. With ``record_actions`` it also holds
    every environment's ``actions`` (T, B) int8, -1 once its episode ended. With ``tally``, a
    function ``tally(state, carry, live) -> pytree`` of the batch's state, the agent's carry after
    its act on it (before the env steps) and the (B,) bool episodes still playing, ``frames`` also
    holds ``"tally"``: its values summed over the steps (counts of the agent's decisions, say).
    """
    step = jax.vmap(env.step)

    def rollout(episode_indices, key):
        batch = episode_indices.shape[0]
        key, init_key, reset_key = jax.random.split(key, 3)
        state = jax.vmap(env.reset_to)(episode_indices, jax.random.split(reset_key, batch))
        carry = jax.vmap(agent.init)(jax.random.split(init_key, batch))
        finished = jnp.zeros((batch,), bool)
        final = {k: jnp.zeros((batch,), jnp.float32) for k in PER_EPISODE_KEYS}
        invalid = jnp.zeros((batch,), bool)

        def snapshot(state, done):
            return {"rgb": state.obs["rgb"][0], "depth": state.obs["depth"][0], "semantic": state.obs["semantic"][0],
                    "xy": state.pipeline_state.xy, "done": done}

        frames = {}
        if record:
            frames = jax.tree.map(lambda x: jnp.broadcast_to(x, (num_steps,) + x.shape),
                                  snapshot(state, jnp.ones((batch,), bool)))

        actions = jnp.full((num_steps if record_actions else 0, batch), -1, jnp.int8)
        sums = None if tally is None else jax.tree.map(
            lambda x: jnp.zeros(x.shape, x.dtype), jax.eval_shape(tally, state, carry, finished))

        def body(loop):
            t, key, state, carry, finished, final, invalid, frames, actions, sums = loop
            key, sub = jax.random.split(key)
            view = agent_view(state)
            if getattr(agent, "plan", None) is not None:  # every episode of the batch starts at t = 0: t is its step
                plan_keys = jax.random.split(jax.random.fold_in(sub, 1), batch)
                carry = jax.lax.cond(t % agent.plan_every == 0, lambda c: jax.vmap(agent.plan)(c, view, plan_keys),
                                     lambda c: c, carry)
            carry_next, action = jax.vmap(agent.act)(carry, view, jax.random.split(sub, batch))
            if tally is not None:
                sums = jax.tree.map(jnp.add, sums, tally(state, carry_next, ~finished))
            new = step(state, action)
            keep = lambda old, nxt: jnp.where(finished.reshape(finished.shape + (1,) * (nxt.ndim - 1)), old, nxt)
            state_next = jax.tree.map(keep, state, new)
            carry_next = jax.tree.map(keep, carry, carry_next)
            ending = (new.done > 0) & ~finished
            final = {k: jnp.where(ending, new.metrics[k], final[k]) for k in final}
            invalid = invalid | (~finished & new.info["invalid_action"])
            done = finished | ending
            if record:
                frames = jax.tree.map(lambda buf, x: jax.lax.dynamic_update_index_in_dim(buf, x, t, 0),
                                      frames, snapshot(state_next, done))
            if record_actions:
                actions = actions.at[t].set(jnp.where(finished, -1, action).astype(jnp.int8))
            return t + 1, key, state_next, carry_next, done, final, invalid, frames, actions, sums

        def cond(loop):
            t, finished = loop[0], loop[4]
            return (t < num_steps) & ~jnp.all(finished)

        loop = (jnp.zeros((), jnp.int32), key, state, carry, finished, final, invalid, frames, actions, sums)
        t_end, _, _, _, finished, final, invalid, frames, actions, sums = jax.lax.while_loop(cond, body, loop)
        if record:  # rows after the loop stopped repeat the last step
            frames = jax.tree.map(lambda buf: jnp.where(
                (jnp.arange(num_steps) >= t_end).reshape((-1,) + (1,) * (buf.ndim - 1)), buf[jnp.maximum(t_end - 1, 0)][None], buf),
                frames)
        if record_actions:
            frames = {**frames, "actions": actions}
        return final, invalid, frames if tally is None else {**frames, "tally": sums}

    return jax.jit(rollout)


def evaluate(env, agent, episode_indices, key, batch_size: int = 64, record_first: bool = False, progress=None,
             timings: "dict | None" = None, on_batch=None):
    """Plays the given episodes in batches; returns (per-episode metrics as numpy, frames of episode 0).

    ``on_batch(played, per_episode)``, if given, is called after every batch with the indices
    of the episodes played so far and their metrics (numpy, in that order), so that a caller
    can save them before the last batch ends (a run cut off then keeps what it played).

    ``timings``, a dict if given, receives ``compile_s`` (seconds compiling the programs
    that play a batch, before any episode is played),
    ``play_s`` (seconds playing every batch, after compiling), ``episodes_per_s`` and
    ``agent_steps_per_s`` (the episodes' own steps, not those of the frozen environments
    that wait for a batch's longest episode).

    Raises ``ValueError`` if the agent chose an action outside the action set.
    """
    episode_indices = np.asarray(episode_indices, np.int32)
    if episode_indices.size == 0:
        raise ValueError("evaluate needs at least one episode")
    num_steps = env.config.max_steps
    chunks = [episode_indices[i:i + batch_size] for i in range(0, episode_indices.size, batch_size)]
    example = (jnp.zeros((batch_size,), jnp.int32), key)
    start = time.perf_counter()
    compiled = lambda record: make_rollout(env, agent, num_steps, record=record).lower(*example).compile()
    recorder = compiled(True) if record_first else None
    rollout = compiled(False) if recorder is None or len(chunks) > 1 else None  # only the programs it will run
    compile_s, start = time.perf_counter() - start, time.perf_counter()
    results = {k: [] for k in PER_EPISODE_KEYS}
    frames = None
    iterator = chunks if progress is None else progress(chunks)
    for n, chunk in enumerate(iterator):
        padded = np.concatenate([chunk, np.full(batch_size - chunk.size, chunk[0], np.int32)]) if chunk.size < batch_size else chunk
        key, sub = jax.random.split(key)
        fn = recorder if (n == 0 and recorder is not None) else rollout
        final, invalid, out = fn(jnp.asarray(padded), sub)
        if n == 0 and recorder is not None:
            frames = jax.tree.map(np.asarray, out)
        if np.any(np.asarray(invalid)[: chunk.size]):
            raise ValueError(f"the agent chose an action outside 0..{env.action_size - 1} in episodes "
                             f"{chunk[np.asarray(invalid)[: chunk.size]].tolist()}")
        for k in results:
            results[k].append(np.asarray(final[k])[: chunk.size])
        if on_batch is not None:
            on_batch(np.concatenate(chunks[:n + 1]), {k: np.concatenate(v) for k, v in results.items()})
    play_s = time.perf_counter() - start
    if timings is not None:
        steps = float(np.sum(np.concatenate(results["steps"])))
        timings.update(compile_s=compile_s, play_s=play_s, episodes_per_s=episode_indices.size / play_s,
                       agent_steps_per_s=steps / play_s)
    return {k: np.concatenate(v) for k, v in results.items()}, frames
