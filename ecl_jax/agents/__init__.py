"""Agents that act in :class:`~ecl_jax.sim.env.ObjectNavEnv`, looked up by name."""

from ecl_jax.agents.registry import Agent, get_agent, register_agent, registered_agents

__all__ = ["Agent", "get_agent", "register_agent", "registered_agents"]
