"""A toy corridor in the explorer's semi-MDP form, for tests and examples (no rendering).

The agent stands on a corridor of ``length`` cells, the goal at its right end. Each decision
offers the explorer's N_E = 4 candidate slots in a random order: the right end (towards the
goal), the left end, the agent's own cell, and one masked slot (Eq. 6). The chosen candidate is
walked to for ``decide_every`` steps, one cell a step; each step earns the explorer's R_E terms
(slack and progress, the decrease of the distance to the goal), summed over the decision with
the per-step discount; ``info['elapsed_steps']`` gives the steps taken. Reaching the goal ends
the episode with success; ``max_steps`` steps truncate it. Observations have the shapes of
:func:`~ecl_jax.explorer.env.explorer_view`'s (a small map, a few points), so the explorer's
network runs on it unchanged; only the candidates' features tell the slots apart.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State

from ecl_jax.explorer.env import CANDIDATE_FEATURES


class Corridor:
    num_actions = 4

    def __init__(self, length: int = 12, decide_every: int = 3, discount: float = 0.99, max_steps: int = 24,
                 slack: float = -0.001, map_size: int = 16, num_points: int = 4, num_classes: int = 13):
        if not isinstance(length, int) or length < 3:
            raise ValueError(f"Corridor.length={length!r}: must be an integer >= 3")
        self.length, self.decide_every, self.discount, self.max_steps = length, decide_every, discount, max_steps
        self.slack, self.map_size, self.num_points, self.num_classes = slack, map_size, num_points, num_classes

    def _obs(self, pos, key):
        targets = jnp.stack([self.length - 1, 0, pos, pos]).astype(jnp.int32)   # right, left, here, masked
        valid = jnp.asarray([True, True, True, False])
        order = jax.random.permutation(key, 4)
        offset = (targets - pos).astype(jnp.float32)
        features = jnp.zeros((4, CANDIDATE_FEATURES), jnp.float32)
        features = features.at[:, 0].set(offset / 10.0).at[:, 2].set(jnp.abs(offset) / 10.0).at[:, 5].set(1.0)
        features = jnp.where(valid[:, None], features, 0.0)
        obs = {"map": jnp.zeros((self.map_size, self.map_size, 3), jnp.uint8),
               "candidates": features[order], "action_mask": valid[order],
               "points": jnp.zeros((self.num_points, 3 + self.num_classes), jnp.float32),
               "points_valid": jnp.zeros((self.num_points,), bool), "goal": jnp.zeros((), jnp.int32)}
        return obs, targets[order]

    def reset(self, rng):
        k_pos, k_obs, key = jax.random.split(rng, 3)
        pos = jax.random.randint(k_pos, (), 1, self.length - 1)
        obs, targets = self._obs(pos, k_obs)
        zero = jnp.zeros((), jnp.float32)
        info = {"pos": pos, "targets": targets, "steps": jnp.zeros((), jnp.int32), "key": key,
                "truncation": zero, "elapsed_steps": zero}
        return State(pipeline_state=None, obs=obs, reward=zero, done=zero,
                     metrics={"success": zero, "right": zero}, info=info)

    def step(self, state, action):
        info = state.info
        target = info["targets"][action]
        goal = self.length - 1

        def walk(loop, _):
            pos, steps, alive, ret, weight, k = loop
            new = pos + jnp.sign(target - pos)
            reward = self.slack + (jnp.abs(goal - pos) - jnp.abs(goal - new)).astype(jnp.float32)
            live = alive.astype(jnp.float32)
            ret, k = ret + live * weight * reward, k + live
            weight = weight * jnp.where(alive, self.discount, 1.0)
            steps = steps + alive.astype(jnp.int32)
            pos = jnp.where(alive, new, pos)
            alive = alive & (pos != goal) & (steps < self.max_steps)
            return (pos, steps, alive, ret, weight, k), None

        zero = jnp.zeros((), jnp.float32)
        loop = (info["pos"], info["steps"], jnp.ones((), bool), zero, jnp.ones(()), zero)
        (pos, steps, alive, ret, _, k), _ = jax.lax.scan(walk, loop, None, length=self.decide_every)
        success = pos == goal
        done = success | (steps >= self.max_steps)
        key, k_obs = jax.random.split(info["key"])
        obs, targets = self._obs(pos, k_obs)
        metrics = {"success": success.astype(jnp.float32), "right": (target == goal).astype(jnp.float32)}
        new_info = {"pos": pos, "targets": targets, "steps": steps, "key": key,
                    "truncation": (done & ~success).astype(jnp.float32), "elapsed_steps": k}
        return state.replace(obs=obs, reward=ret, done=done.astype(jnp.float32), metrics=metrics, info=new_info)
