"""Tiny JAX environments with brax's ``Env`` interface, for tests and examples.

``TMaze``: a memory task. The agent starts at the foot of a corridor of ``length`` cells and
sees a cue (left or right) only in its first observation. In the corridor only FORWARD is
valid; at the junction only LEFT and RIGHT are (the action mask says so). Turning towards the
cued side gives +1, the other side -1, and ends the episode. A policy without memory scores 0
on average, one with memory 1. Invalid actions (possible only with masking off) leave the agent
in place and count in ``metrics["invalid_action"]``; ``max_steps`` truncates such episodes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State

FORWARD, LEFT, RIGHT = 0, 1, 2


class TMaze:
    """Cue-then-decide corridor. Observation: ``{"obs": [4], "action_mask": [3]}`` (or the
    mask in ``info`` with ``mask_in_info``); ``obs = (cue_left, cue_right, at_junction,
    position / length)``.

    Args:
      length: corridor cells before the junction (the memory horizon in steps).
      max_steps: time limit (truncation), default ``4 * (length + 1)``.
      mask_in_info: put ``action_mask`` in ``state.info`` instead of the observation.
    """

    num_actions = 3

    def __init__(self, length: int = 3, max_steps: int | None = None,
                 mask_in_info: bool = False):
        if not (isinstance(length, int) and length >= 1):
            raise ValueError(f"TMaze.length={length!r}: must be an int >= 1")
        self.length = length
        self.max_steps = 4 * (length + 1) if max_steps is None else max_steps
        self.mask_in_info = mask_in_info

    @property
    def observation_size(self) -> int:
        return 4

    @property
    def action_size(self) -> int:
        return self.num_actions

    def _mask(self, pos: jnp.ndarray) -> jnp.ndarray:
        at_junction = pos >= self.length
        return jnp.stack([~at_junction, at_junction, at_junction])

    def _obs(self, pos, goal, show_cue):
        cue = jnp.where(show_cue, jax.nn.one_hot(goal, 2), jnp.zeros(2))
        vec = jnp.concatenate([cue, jnp.stack([(pos >= self.length).astype(jnp.float32),
                                               pos / self.length])]).astype(jnp.float32)
        if self.mask_in_info:
            return {"obs": vec}
        return {"obs": vec, "action_mask": self._mask(pos)}

    def reset(self, rng: jnp.ndarray) -> State:
        goal = jax.random.bernoulli(rng).astype(jnp.int32)      # 0: left, 1: right
        pos = jnp.zeros((), jnp.int32)
        info = {"truncation": jnp.zeros(()), "elapsed": jnp.zeros((), jnp.int32)}
        if self.mask_in_info:
            info["action_mask"] = self._mask(pos)
        return State(pipeline_state={"pos": pos, "goal": goal},
                     obs=self._obs(pos, goal, True), reward=jnp.zeros(()), done=jnp.zeros(()),
                     metrics={"success": jnp.zeros(()), "invalid_action": jnp.zeros(())},
                     info=info)

    def step(self, state: State, action: jnp.ndarray) -> State:
        pos, goal = state.pipeline_state["pos"], state.pipeline_state["goal"]
        valid = self._mask(pos)[action]
        at_junction = pos >= self.length
        turned = at_junction & valid
        correct = turned & (action == goal + 1)
        reward = jnp.where(turned, jnp.where(correct, 1.0, -1.0), 0.0)
        new_pos = jnp.where(~at_junction & valid, pos + 1, pos)
        elapsed = state.info["elapsed"] + 1
        truncated = (~turned) & (elapsed >= self.max_steps)
        done = (turned | truncated).astype(jnp.float32)
        info = dict(state.info, truncation=truncated.astype(jnp.float32),
                    elapsed=elapsed)
        if self.mask_in_info:
            info["action_mask"] = self._mask(new_pos)
        return state.replace(
            pipeline_state={"pos": new_pos, "goal": goal},
            obs=self._obs(new_pos, goal, False), reward=reward, done=done,
            metrics={"success": correct.astype(jnp.float32),
                     "invalid_action": (~valid).astype(jnp.float32)},
            info=info)
