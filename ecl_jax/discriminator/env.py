"""The discriminator's view and its semi-MDP training environment.

:func:`discriminator_view` turns what an agent may read (:func:`ecl_jax.sim.evaluate.agent_view`:
the fused M3D ``cloud``, the frame, the pose, the goal) and the agent's rejected cells into the
threshold policy's observation and Recog-3D's answer at every level:

* ``points`` (P, 3 + C) float32, ``points_valid`` (P,): the proposal O*'s points (goal-labelled
  M3D points within ``region_radius`` of the agent, rejected cells' points zeroed), those of
  highest goal probability first, xyz relative to the agent (m, map frame), then the class
  probabilities, as F_phi takes them;
* ``levels`` (N_D, 2) float32: per level, whether Recog-3D accepts (a point within
  ``stop_radius`` confirmed) and the share of tested proposal points it confirms;
* ``pending`` () float32: 1 when a decision is due (the agent arrived at a proposal);
* ``action_mask`` (N_D,) bool: every level when a decision is due, level 0 alone otherwise
  (a decision with nothing to decide then has one choice, so PPO learns nothing from it);
* ``goal`` () int32 and, with ``visual``, ``rgb`` (H, W, 3) uint8 for F_theta.

:class:`DiscriminatorEnv` is the semi-MDP the PPO trainer drives (as
:class:`~ecl_jax.explorer.env.ExplorerEnv` is the explorer's): one ``step`` is one decision. A
decision due at an arrival is applied first: accept takes STOP (the episode ends; +15 on
success), reject zeroes the semantics around the agent (-10 when the privileged geodesic
distance to the goal is below d_s, +5 otherwise). Then the local policy (FBE's rules, with the
rejected cells excluded from its goal cells) walks until it arrives at a proposal (it would
STOP: that STOP is not taken, a decision becomes due), the episode ends, or ``walk_steps`` steps
pass (a ``lax.scan``; steps after the walk ended leave the state as it was).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import State

from ecl_jax.agents.modular import ModularConfig, make_modular_agent
from ecl_jax.discriminator import recognition as rec
from ecl_jax.discriminator.config import DiscriminatorConfig
from ecl_jax.sim import motion
from ecl_jax.sim.evaluate import agent_view

METRICS = ("success", "spl", "steps", "accepts", "rejects_true", "rejects_false", "reward/decision")


def discriminator_view(view: dict, rejected: jax.Array, pool: int, map_cfg, cfg: DiscriminatorConfig,
                       pending: jax.Array, visual: bool = True):
    """(obs, accepts (N_D,) bool) of one environment (see the module docstring); ``rejected``
    (S / pool, S / pool) bool the agent's rejected cells."""
    pose, goal = view["pose"], view["goal"].astype(jnp.int32)
    cloud = view["cloud"]
    cloud = rec.zero_points(cloud, rec.points_in_cells(cloud, rejected, map_cfg, pool))
    candidates = rec.proposal_points(cloud, goal, pose[:2], cfg.region_radius)
    accepts, share = rec.level_accepts(cloud, candidates, goal, pose[:2], cfg.stop_radius, **cfg.recognition_args())
    p_goal = jnp.take(cloud.probs, goal, axis=-1)
    n = min(cfg.num_points, p_goal.shape[0])
    score, order = jax.lax.top_k(jnp.where(candidates, p_goal, -1.0), n)
    valid = score >= 0.0
    xyz = cloud.xyz[order] - jnp.concatenate([pose[:2], jnp.zeros((1,), pose.dtype)])
    points = jnp.where(valid[:, None], jnp.concatenate([xyz, cloud.probs[order]], -1), 0.0)
    pending = jnp.asarray(pending, bool)
    mask = pending | (jnp.arange(cfg.num_levels) == 0)
    obs = {"points": points.astype(jnp.float32), "points_valid": valid,
           "levels": jnp.stack([accepts.astype(jnp.float32), share], -1), "pending": pending.astype(jnp.float32),
           "action_mask": mask, "goal": goal}
    if visual:
        obs["rgb"] = view["rgb"]
    return obs, accepts


def _freeze(alive: jax.Array, new, old):
    return jax.tree.map(lambda n, o: jnp.where(alive, n, o), new, old)


class DiscriminatorEnv:
    """The discriminator's semi-MDP over a mapping env (one instance; the trainer vmaps it).

    ``env``: a :class:`~ecl_jax.mapping.wrapper.MappingWrapper` (fusing M3D every step) over
    an :class:`~ecl_jax.sim.env.ObjectNavEnv` without auto-reset (``ppo.autoreset='fresh'``).
    ``discount``: gamma per env step. ``modular``: the local policy's rules (default: the
    tuned FBE's). Proposal-2D must be on (its ablation is an evaluation switch).
    """

    def __init__(self, env, cfg: DiscriminatorConfig, discount: float, modular: "ModularConfig | None" = None,
                 visual: bool = True):
        if not cfg.use_proposal2d:
            raise ValueError("DiscriminatorConfig.use_proposal2d=False: the discriminator is trained at the "
                             "arrivals of Proposal-2D; switch it off in evaluation (the ecl agent's option)")
        if not env.cloud_cfg.fuse_every_step:
            raise ValueError("the discriminator reads info['cloud']: needs CloudConfig.fuse_every_step=True")
        self.env, self.cfg, self.discount, self.visual = env, cfg, float(discount), visual
        self.map_cfg = env.map_cfg
        self.modular_cfg = modular or ModularConfig()
        self.local = make_modular_agent(env, "fbe", self.modular_cfg, keep_rejected=True)
        self.num_actions = cfg.num_levels

    def _observe(self, inner: State, agent, pending):
        return discriminator_view(agent_view(inner), agent.rejected, self.modular_cfg.pool, self.map_cfg, self.cfg,
                                  pending, self.visual)

    @staticmethod
    def _local_view(inner: State, agent) -> dict:
        """The local policy's view. It restarts its carry where ``steps`` is 0, the rejected
        cells with it; :meth:`reset` gave it a fresh carry already, and a rejection at an
        arrival on the episode's first step (no env step taken) must hold, else it would STOP
        at the same proposal again and again: once a cell is rejected the episode has begun."""
        view = agent_view(inner)
        begun = jnp.any(agent.rejected)
        return dict(view, steps=jnp.where(begun, jnp.maximum(view["steps"], 1), view["steps"]))

    def reset(self, rng: jax.Array) -> State:
        k_env, k_agent, k_next = jax.random.split(rng, 3)
        inner = self.env.reset(k_env)
        agent = self.local.init(k_agent)
        pending = jnp.zeros((), bool)
        obs, accepts = self._observe(inner, agent, pending)
        zero = jnp.zeros((), jnp.float32)
        info = {"inner": inner, "agent": agent, "pending": pending, "accepts": accepts, "key": k_next,
                "truncation": zero, "elapsed_steps": zero}
        return State(pipeline_state=None, obs=obs, reward=zero, done=zero, metrics={k: zero for k in METRICS},
                     info=info)

    def step(self, state: State, action: jax.Array) -> State:
        cfg, info = self.cfg, state.info
        key, k_steps = jax.random.split(info["key"])
        inner, agent, pending = info["inner"], info["agent"], info["pending"]
        goal_distance = inner.info["privileged_goal_distance"]       # at the decision (R_D reads it)
        accept = info["accepts"][jnp.clip(action, 0, cfg.num_levels - 1)] if cfg.use_recog3d else jnp.ones((), bool)
        stop, reject = pending & accept, pending & ~accept
        stopped = self.env.step(inner, jnp.asarray(motion.STOP, jnp.int32))
        success = stop & (stopped.metrics["success"] > 0)
        cell = self.map_cfg.cell_size * self.modular_cfg.pool
        agent = agent.replace(rejected=jnp.where(
            reject, rec.reject_disc(agent.rejected, inner.obs["pose"][:2], cfg.reject_radius, cell), agent.rejected))
        reward = rec.decision_reward(reject, success, goal_distance, cfg.d_s,
                                     cfg.reject_true, cfg.reject_false, cfg.success_reward)
        inner = _freeze(stop, stopped, inner)
        zero = jnp.zeros((), jnp.float32)
        final = {"success": jnp.where(stop, stopped.metrics["success"], zero),
                 "spl": jnp.where(stop, stopped.metrics["spl"], zero)}
        truncation = jnp.where(stop, stopped.info["truncation"], zero)

        def walk(loop, step_key):
            inner, agent, alive, arrived, steps, final, truncation = loop
            agent_next, env_action = self.local.act(agent, self._local_view(inner, agent), step_key)
            arrive = alive & (env_action == motion.STOP)
            new = self.env.step(inner, env_action)
            live = alive & ~arrive
            ending = live & (new.done > 0)
            final = {k: jnp.where(ending, new.metrics[k], final[k]) for k in final}
            truncation = jnp.where(ending, new.info["truncation"], truncation)
            inner, agent = _freeze(live, new, inner), _freeze(live, agent_next, agent)
            return (inner, agent, live & ~ending, arrived | arrive, steps + live, final, truncation), None

        loop = (inner, agent, ~stop, jnp.zeros((), bool), stop.astype(jnp.float32), final, truncation)
        loop, _ = jax.lax.scan(walk, loop, jax.random.split(k_steps, cfg.walk_steps))
        inner, agent, alive, arrived, steps, final, truncation = loop
        done = stop | (inner.done > 0)
        obs, accepts = self._observe(inner, agent, arrived & ~done)
        f32 = lambda x: x.astype(jnp.float32)
        metrics = {"success": final["success"], "spl": final["spl"], "steps": steps, "accepts": f32(stop),
                   "rejects_true": f32(reject & (goal_distance < cfg.d_s)),
                   "rejects_false": f32(reject & ~(goal_distance < cfg.d_s)),
                   "reward/decision": reward}
        new_info = {"inner": inner, "agent": agent, "pending": arrived & ~done, "accepts": accepts, "key": key,
                    "truncation": truncation, "elapsed_steps": steps}
        return state.replace(obs=obs, reward=reward, done=f32(done), metrics=metrics, info=new_info)
