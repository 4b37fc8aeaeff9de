"""Batching and auto-reset for :class:`~ecl_jax.sim.env.ObjectNavEnv`.

brax's ``VmapWrapper`` batches the environment unchanged. brax's own
``AutoResetWrapper`` restarts a finished environment from *its own first state*
(the same episode again), so ObjectNav gets its own :class:`AutoResetWrapper`
that starts a *fresh* episode drawn from the set, and renders each step once:
the finished environments' new first frames replace their terminal frames in the
same render call. The time limit (``EnvConfig.max_steps``) lives in the
environment, so brax's ``EpisodeWrapper`` is not needed.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State, Wrapper
from brax.envs.wrappers.training import VmapWrapper

from ecl_jax.sim.env import ObjectNavEnv


class AutoResetWrapper(Wrapper):
    """On ``done``, the next observation is the first one of a new random episode.

    The finished episode's metrics stay in ``state.metrics`` for that step (with
    ``done`` = 1), as with brax; the rng for new episodes is carried in
    ``info['reset_key']``.
    """

    env: ObjectNavEnv

    def reset(self, rng: jax.Array) -> State:
        key, sub = jax.random.split(rng)
        state = self.env.reset(sub)
        state.info["reset_key"] = key
        return state

    def step(self, state: State, action: jax.Array) -> State:
        env = self.env
        agent, reward, done, terms, flags = env.transition(state.pipeline_state, action)
        key, sub = jax.random.split(state.info["reset_key"])
        fresh = env.initial_agent(jax.random.randint(sub, (), 0, env.episodes.num_episodes))
        shown = jax.tree.map(lambda new, old: jnp.where(done > 0, new, old), fresh, agent)
        obs, _ = env.observe(shown)
        state = env.finish_step(state, agent, reward, done, terms, flags, shown, obs)
        state.info["reset_key"] = key
        return state


def wrap_for_training(env: ObjectNavEnv) -> Wrapper:
    """Auto-reset into fresh episodes, then batch: ``reset(keys (B,))``, ``step(state, actions (B,))``."""
    return VmapWrapper(AutoResetWrapper(env))
