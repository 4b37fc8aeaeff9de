"""The explorer's view of the maps and its semi-MDP training environment.

:func:`explorer_view` turns what an agent may read (the 2-D map, the fused 3-D cloud, the
frame, the goal; :func:`ecl_jax.sim.evaluate.agent_view`) into the policy's observation and the
N_E candidate goals (paper Section III-D):

* the map's obstacle and explored layers max-pooled ``select_pool`` x ``select_pool`` cells;
  obstacles inflated by the agent's radius; free = explored and not inflated; geodesic
  distances from the agent over the free cells; frontiers clustered, scored and selected by
  :func:`~ecl_jax.planning.frontiers.cluster_frontiers` and
  :func:`~ecl_jax.planning.frontiers.select_goals` (closer half, d_thre, masks, guides);
* ``obs``: ``map`` (X, X, K + 2) uint8, the north-up egocentric crop of M2D (K channels and
  the trajectory, :func:`~ecl_jax.mapping.map2d.egocentric_crop`) plus the goal category's
  channel again; ``candidates`` (N_E, 6) float32 per slot: its offset from the agent (x, y)
  and geodesic distance over 10 m (straight-line for a compass guide), its gain U over
  10 m^2, the global-mode flag and the slot's validity; ``action_mask`` (N_E,) bool (Eq. 6);
  ``points`` (P, 3 + C) float32 and ``points_valid`` (P,), P points of the fused cloud (xyz
  in the episode-start frame, then class probabilities, as ECL's F_phi takes them); ``rgb``
  (H, W, 3) uint8; ``goal`` () int32;
* ``candidates``: the N_E candidates, an :class:`~ecl_jax.planning.frontiers.ExplorerChoices`
  in 2-D map cells (5 cm cells): ``cell`` (N_E, 2) int32, ``mask``, ``global_mode`` and each
  frontier's ``score`` U(f) - alpha d_g.

:class:`ExplorerEnv` is the semi-MDP the PPO trainer drives: one ``step`` is one decision, the
chosen candidate becomes the goal of the modular agent's local policy (with FBE's goal
approach and STOP rule, :func:`~ecl_jax.agents.modular.make_modular_agent` in 'goal' mode),
which walks ``decide_every`` env steps (a ``lax.scan``; steps after the episode ends leave the
state as it was). The reward is the explorer's R_E summed over those steps with the per-step
discount, ``info['elapsed_steps']`` says how many steps the decision took (the trainer
discounts the next decision's value by gamma^k), and the metrics are what the training curves
show: success, SPL and coverage (m^2 explored) of an episode, at the decision that ends it,
and the reward terms.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State

from ecl_jax.agents.modular import ModularConfig, make_modular_agent, set_goal
from ecl_jax.explorer.config import ExplorerConfig
from ecl_jax.geodesic import geodesic_distance
from ecl_jax.mapping import map2d as map2d_lib
from ecl_jax.planning.frontiers import box_sum, cluster_frontiers, select_goals
from ecl_jax.sim.evaluate import agent_view

CANDIDATE_FEATURES = 6
METRICS = ("success", "spl", "coverage", "steps", "reward/slack", "reward/progress", "reward/novelty",
           "reward/success")


def _pooled_layers(m2: map2d_lib.Map2D, pool: int):
    """(obstacle, explored) (S / pool, S / pool) bool: the map's layers max-pooled (each read
    alone, whatever the storage: :func:`~ecl_jax.mapping.map2d.read_layer`)."""
    fresh = m2.stamp == m2.epoch.astype(jnp.uint8)
    s = fresh.shape[0] // pool

    def pooled(channel):
        layer = fresh & (map2d_lib.read_layer(m2, channel) > 0)
        return layer.reshape(s, pool, s, pool).any(axis=(1, 3))

    return pooled(map2d_lib.OBSTACLE), pooled(map2d_lib.EXPLORED)


def select_candidates(m2: map2d_lib.Map2D, pose: jax.Array, map_cfg, cfg: ExplorerConfig):
    """The N_E candidates of the map ``m2`` for an agent at ``pose`` (3,): (candidates, an
    :class:`~ecl_jax.planning.frontiers.ExplorerChoices` whose ``cell`` (N_E, 2) int32 are map
    cells, features (N_E, 6) float32)."""
    cell = map_cfg.cell_size * cfg.select_pool
    obstacle, explored = _pooled_layers(m2, cfg.select_pool)
    size = obstacle.shape[0]
    inflate = max(1, int(round(cfg.agent_radius / cell)))
    navigable = box_sum(obstacle, inflate) == 0
    agent_rc = map2d_lib.to_cell(pose[:2], map_cfg) // cfg.select_pool
    rows, cols = jnp.arange(size)[:, None], jnp.arange(size)[None, :]
    near = (jnp.abs(rows - agent_rc[0]) <= 1) & (jnp.abs(cols - agent_rc[1]) <= 1)
    free = (explored & navigable) | near
    here = (rows == agent_rc[0]) & (cols == agent_rc[1])
    distance = geodesic_distance(free, here, cell_size=cell, max_iters=cfg.select_iters)
    frontiers = cluster_frontiers(free, explored, distance, cell, cfg.block, cfg.gain_radius, cfg.alpha,
                                  navigable=navigable)
    choice = select_goals(frontiers, agent_rc, (size, size), cell, cfg.num_goals, cfg.d_thre,
                          guide_distance=cfg.guide_distance, use_frontiers=cfg.use_frontiers,
                          use_guides=cfg.use_guides)
    offset = (choice.cell - agent_rc).astype(jnp.float32) * cell               # (row: y, col: x) metres
    straight = jnp.linalg.norm(offset, axis=-1)
    geodesic = distance[choice.cell[:, 0], choice.cell[:, 1]]
    gain_area = box_sum(~explored & navigable, int(round(cfg.gain_radius / cell))) * cell ** 2
    gain = gain_area[choice.cell[:, 0], choice.cell[:, 1]]
    features = jnp.stack([offset[:, 1] / 10.0, offset[:, 0] / 10.0,
                          jnp.where(jnp.isfinite(geodesic), geodesic, straight) / 10.0, gain / 10.0,
                          jnp.broadcast_to(choice.global_mode, straight.shape).astype(jnp.float32),
                          choice.mask.astype(jnp.float32)], -1)
    features = jnp.where(choice.mask[:, None], features, 0.0)
    map_cells = choice.cell * cfg.select_pool + cfg.select_pool // 2
    return choice.replace(cell=map_cells.astype(jnp.int32)), features


def _sample_points(cloud, num_points: int, key: jax.Array):
    """``num_points`` of the fused cloud, valid ones first in random order: (points (P, 3 + C),
    valid (P,))."""
    order = jnp.argsort(jnp.where(cloud.valid, jax.random.uniform(key, cloud.valid.shape), 2.0))[:num_points]
    points = jnp.concatenate([cloud.xyz, cloud.probs], axis=-1)[order]
    return points, cloud.valid[order]


def explorer_view(view: dict, map_cfg, cfg: ExplorerConfig, key: jax.Array, visual: bool = True):
    """(obs, candidates) of one environment from the agent's view (see the module docstring)."""
    m2 = view["map2d"]
    candidates, features = select_candidates(m2, view["pose"], map_cfg, cfg)
    crop = map2d_lib.egocentric_crop(m2, map_cfg, cfg.map_crop, cfg.map_scale, rotate=False)
    goal_layer = jnp.take(crop, map2d_lib.FIRST_CLASS + view["goal"].astype(jnp.int32), axis=-1)[..., None]
    crop = jnp.round(jnp.concatenate([crop, goal_layer], -1) * 255.0).astype(jnp.uint8)
    points, valid = _sample_points(view["cloud"], cfg.num_points, key)
    obs = {"map": crop, "candidates": features, "action_mask": candidates.mask, "points": points,
           "points_valid": valid, "goal": view["goal"].astype(jnp.int32)}
    if visual:
        obs["rgb"] = view["rgb"]
    return obs, candidates


def explored_area(m2: map2d_lib.Map2D, map_cfg) -> jax.Array:
    """() m^2 explored this episode."""
    return jnp.sum(m2.grid[..., map2d_lib.EXPLORED] > 0).astype(jnp.float32) * map_cfg.cell_size ** 2


def step_rewards(cfg: ExplorerConfig, prev: State, new: State) -> dict:
    """The explorer's reward terms of one env step from ``prev`` to ``new`` (paper Sec. III-F):
    ``slack`` lambda, ``progress`` R_d = d_{t-1} - d_t of the privileged geodesic distance to
    the goal (0 where either is unreachable), ``novelty`` R_n = ``novelty_scale`` (r^n_t -
    r^n_{t-1}) from the map's observation counts, ``success``; a switched-off term is 0."""
    d0, d1 = prev.info["privileged_goal_distance"], new.info["privileged_goal_distance"]
    progress = jnp.where(jnp.isfinite(d0) & jnp.isfinite(d1), d0 - d1, 0.0)
    novelty = cfg.novelty_scale * (new.info["map2d"].novelty - prev.info["map2d"].novelty)
    zero = jnp.zeros((), jnp.float32)
    return {"reward/slack": jnp.asarray(cfg.slack, jnp.float32),
            "reward/progress": progress.astype(jnp.float32) if cfg.use_progress else zero,
            "reward/novelty": novelty.astype(jnp.float32) if cfg.use_novelty else zero,
            "reward/success": cfg.success_reward * new.info["success"].astype(jnp.float32)}


def _freeze(alive: jax.Array, new, old):
    return jax.tree.map(lambda n, o: jnp.where(alive, n, o), new, old)


class ExplorerEnv:
    """The explorer's semi-MDP over a mapping env (one instance; the trainer vmaps it).

    ``env``: a :class:`~ecl_jax.mapping.wrapper.MappingWrapper` over an
    :class:`~ecl_jax.sim.env.ObjectNavEnv` without auto-reset (the trainer resets finished
    environments, ``ppo.autoreset='fresh'``), whose map counts observations
    (``MapConfig.count_observations``) when R_n is on. ``discount``: gamma, per env step.
    ``modular``: the local policy's rules (default: the tuned FBE's).
    """

    def __init__(self, env, cfg: ExplorerConfig, discount: float, modular: "ModularConfig | None" = None,
                 visual: bool = True):
        self.env, self.cfg, self.discount, self.visual = env, cfg, float(discount), visual
        self.map_cfg = env.map_cfg
        cfg.check_map(self.map_cfg.size)
        if cfg.use_novelty and not self.map_cfg.count_observations:
            raise ValueError("ExplorerConfig.use_novelty=True needs MapConfig.count_observations=True "
                             "(R_n reads the map's observation counts)")
        self.modular_cfg = modular or ModularConfig()
        self.local = make_modular_agent(env, "goal", self.modular_cfg)
        self.num_actions = cfg.num_goals

    def _observe(self, inner: State, key: jax.Array):
        """(obs, cells (N_E, 2)) of the candidates."""
        obs, candidates = explorer_view(agent_view(inner), self.map_cfg, self.cfg, key, self.visual)
        return obs, candidates.cell

    def reset(self, rng: jax.Array) -> State:
        k_env, k_agent, k_view, k_next = jax.random.split(rng, 4)
        inner = self.env.reset(k_env)
        obs, cells = self._observe(inner, k_view)
        zero = jnp.zeros((), jnp.float32)
        info = {"inner": inner, "agent": self.local.init(k_agent), "cells": cells, "key": k_next,
                "truncation": zero, "elapsed_steps": zero}
        return State(pipeline_state=None, obs=obs, reward=zero, done=zero, metrics={k: zero for k in METRICS},
                     info=info)

    def step(self, state: State, action: jax.Array) -> State:
        cfg, info = self.cfg, state.info
        key, k_steps, k_view = jax.random.split(info["key"], 3)
        goal = info["cells"][jnp.clip(action, 0, cfg.num_goals - 1)]
        agent = set_goal(info["agent"], goal, self.modular_cfg.pool)

        def one_step(loop, step_key):
            inner, agent, alive, ret, weight, steps, sums, final, ended_trunc = loop
            agent_next, env_action = self.local.act(agent, agent_view(inner), step_key)
            new = self.env.step(inner, env_action)
            terms = step_rewards(cfg, inner, new)
            live = alive.astype(jnp.float32)
            ret = ret + live * weight * sum(terms.values())
            weight = weight * jnp.where(alive, self.discount, 1.0)
            sums = {k: sums[k] + live * v for k, v in terms.items()}
            ending = alive & (new.done > 0)
            final = {"success": jnp.where(ending, new.metrics["success"], final["success"]),
                     "spl": jnp.where(ending, new.metrics["spl"], final["spl"])}
            ended_trunc = jnp.where(ending, new.info["truncation"], ended_trunc)
            inner = _freeze(alive, new, inner)
            agent = _freeze(alive, agent_next, agent)
            return (inner, agent, alive & ~ending, ret, weight, steps + live, sums, final, ended_trunc), None

        zero = jnp.zeros((), jnp.float32)
        loop = (info["inner"], agent, jnp.ones((), bool), zero, jnp.ones((), jnp.float32), zero,
                {k: zero for k in METRICS if k.startswith("reward/")}, {"success": zero, "spl": zero}, zero)
        loop, _ = jax.lax.scan(one_step, loop, jax.random.split(k_steps, cfg.decide_every))
        inner, agent, alive, ret, _, steps, sums, final, truncation = loop
        done = (~alive).astype(jnp.float32)
        obs, cells = self._observe(inner, k_view)
        metrics = {"success": final["success"], "spl": final["spl"],
                   "coverage": done * explored_area(inner.info["map2d"], self.map_cfg), "steps": steps, **sums}
        new_info = {"inner": inner, "agent": agent, "cells": cells, "key": key, "truncation": truncation,
                    "elapsed_steps": steps}
        return state.replace(obs=obs, reward=ret, done=done, metrics=metrics, info=new_info)
