"""A small registry of agents, so evaluation takes an agent by name.

An agent is a pair of pure functions over one environment (batch them with
``vmap``): ``init(key) -> carry`` and ``act(carry, obs, key) -> (carry, action)``; an agent
that decides less often than it acts (a learned explorer picking a goal every u steps) also
has ``plan(carry, obs, key) -> carry``, which the evaluation loop calls before ``act`` at
every ``plan_every``-th step of the episode (the whole batch at once: the branch is not
traced per environment, so the planning costs nothing on the other steps).
Learned agents close over their parameters in the factory. ``settings`` holds every option
the factory resolved, defaults included, so that a saved evaluation says which rule ran.
``reads_cloud``: whether the agent reads the 3-D map (``map3d``, ``cloud``, ``neighbours``);
one that does not is played on a mapping wrapper without it
(:meth:`~ecl_jax.mapping.wrapper.MappingWrapper.with_cloud`), which then skips M3D's work.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Mapping

import jax
import jax.numpy as jnp

from ecl_jax.sim import motion


@dataclasses.dataclass(frozen=True)
class Agent:
    name: str
    init: Callable[[jax.Array], Any]
    act: Callable[[Any, dict, jax.Array], tuple[Any, jax.Array]]
    settings: Mapping[str, Any] = dataclasses.field(default_factory=dict, compare=False)
    plan: "Callable[[Any, dict, jax.Array], Any] | None" = None
    plan_every: int = 0
    reads_cloud: bool = True


_REGISTRY: dict[str, Callable[..., Agent]] = {}


def register_agent(name: str):
    """Decorator: registers ``factory(env, **kwargs) -> Agent`` under ``name``."""

    def wrap(factory):
        if name in _REGISTRY:
            raise ValueError(f"agent {name!r} is registered twice")
        _REGISTRY[name] = factory
        return factory

    return wrap


def registered_agents() -> tuple[str, ...]:
    return tuple(sorted(_REGISTRY))


def get_agent(name: str, env, **kwargs) -> Agent:
    """Builds the agent ``name`` for ``env``; unknown names raise listing the valid ones."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown agent {name!r}; registered agents are {', '.join(registered_agents())}")
    return _REGISTRY[name](env, **kwargs)


@register_agent("random")
def random_actions(env, stop_prob: float = 0.01, forward_prob: float = 0.6) -> Agent:
    """Random actions: MOVE_FORWARD with ``forward_prob``, STOP with ``stop_prob``, turns otherwise."""
    if not 0.0 <= stop_prob <= 1.0 or not 0.0 <= forward_prob <= 1.0 - stop_prob:
        raise ValueError(f"stop_prob={stop_prob}, forward_prob={forward_prob}: need 0 <= stop_prob and stop_prob + forward_prob <= 1")
    turn = 0.5 * (1.0 - stop_prob - forward_prob)
    logits = jnp.log(jnp.asarray([stop_prob, forward_prob, turn, turn]) + 1e-12)
    logits = logits.at[motion.STOP].set(jnp.log(stop_prob + 1e-12))

    def init(key):
        return ()

    def act(carry, obs, key):
        return carry, jax.random.categorical(key, logits).astype(jnp.int32)

    return Agent("random", init, act, {"stop_prob": stop_prob, "forward_prob": forward_prob}, reads_cloud=False)
