"""The full ECL ObjectNav agent ``ecl`` (paper Fig. 4): the explorer's goals, the local policy,
and the coarse-to-fine discriminator between the local policy and STOP.

Every step the local policy (the modular agent in 'goal' mode, toward the trained explorer's
goal of the last u steps, or FBE's nearest frontier without an explorer) approaches the 2-D
proposal: the goal class's cells in M2D, less the rejected ones (Proposal-2D, coarse). When it
arrives and would STOP, the discriminator picks a level b (its trained policy, or a fixed
``level``) and Recog-3D tests the proposal's M3D points at eta_b (fine): accepted, the agent
STOPs; rejected, it turns instead, and the cells around it lose their semantics for the rest of
the episode (the local policy plans to the next proposal or explores on). So the agent never
STOPs on a rejected proposal. Its policy's GRU steps at the training env's cadence: at each
arrival and every ``walk_steps`` steps without one.

Table VII switches (evaluation only, no retraining): ``use_recog3d=False`` accepts every
arrival; ``use_proposal2d=False`` gives the local policy no goal cells, and a STOP comes only
from Recog-3D accepting the M3D goal points around the agent (tested every step);
``use_frontiers`` / ``use_guides`` (Guid-F / Guid-G) restrict the explorer's candidates.

    python experiments/eval_objectnav.py --agent=ecl --agent-option=checkpoint=runs/objectnav ...
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from ecl_jax.agents.modular import make_modular_agent
from ecl_jax.agents.registry import Agent, register_agent
from ecl_jax.discriminator import recognition as rec
from ecl_jax.discriminator.config import DiscriminatorConfig
from ecl_jax.discriminator.env import discriminator_view
from ecl_jax.sim import motion


@struct.dataclass
class Discrimination:
    """The discriminator at the latest step, kept for inspection (it changes no action):
    ``arrived`` () bool a proposal was due for Recog-3D (the local policy would STOP, or
    without Proposal-2D goal points of M3D were within reach); ``level`` () int32 b, the
    level its policy (or the fixed ``level``) picked, and ``eta`` () float32 its threshold
    eta_b; ``accepts`` (N_D,) bool Recog-3D's answer at every level; ``accepted`` and
    ``rejected`` () bool what happened to the due proposal (both False when none was due)."""

    arrived: jax.Array
    level: jax.Array
    eta: jax.Array
    accepts: jax.Array
    accepted: jax.Array
    rejected: jax.Array


@struct.dataclass
class ECLCarry:
    """``inner`` the explorer agent's carry (or the modular agent's without an explorer);
    ``core`` (H,) the discriminator's GRU state ((0,) without a network); ``since`` () steps
    since its last decision; ``rejections`` () proposals rejected this episode;
    ``discrimination`` the latest step's :class:`Discrimination`."""

    inner: object
    core: jax.Array
    since: jax.Array
    rejections: jax.Array
    discrimination: Discrimination


def make_ecl_agent(env, cfg: DiscriminatorConfig, modular, explorer=None, discriminator=None, level: int = 0,
                   greedy: bool = True) -> Agent:
    """``env`` a MappingWrapper env fusing M3D every step; ``cfg`` the discriminator's rule and
    switches; ``modular`` the local policy's ModularConfig; ``explorer`` ``(network, params,
    run config, ExplorerConfig)`` of a trained explorer or None (FBE's frontiers);
    ``discriminator`` ``(network, params)`` of a trained threshold policy or None (the fixed
    ``level``); ``greedy``: the most probable level and candidate, else samples."""
    from ecl_jax.explorer.agent import make_explorer_agent

    if not isinstance(level, int) or not 0 <= level < cfg.num_levels:
        raise ValueError(f"level={level!r}: must be an integer in [0, num_levels={cfg.num_levels})")
    if not env.cloud_cfg.fuse_every_step or not getattr(env, "cloud", True):
        raise ValueError("the ecl agent reads info['cloud']: needs a MappingWrapper with cloud=True and "
                         "CloudConfig.fuse_every_step=True")
    map_cfg, pool = env.map_cfg, modular.pool
    cell = map_cfg.cell_size * pool
    local = make_modular_agent(env, "goal" if explorer else "fbe", modular, keep_rejected=True,
                               seek_goal=cfg.use_proposal2d)
    if explorer is not None:
        net, params, run_cfg, explorer_cfg = explorer
        inner = make_explorer_agent(env, net, params, run_cfg, explorer_cfg, modular, greedy, local=local)
    else:
        inner = local
    get_local = (lambda c: c.local) if explorer is not None else (lambda c: c)
    set_local = (lambda c, l: c.replace(local=l)) if explorer is not None else (lambda c, l: l)
    core_size = discriminator[0].config.core_size if discriminator else 0

    no = jnp.zeros((), bool)
    idle = Discrimination(arrived=no, level=jnp.int32(level), eta=rec.threshold(level, cfg.num_levels, cfg.eta_low),
                          accepts=jnp.zeros((cfg.num_levels,), bool), accepted=no, rejected=no)

    def init(key):
        return ECLCarry(inner=inner.init(key), core=jnp.zeros((core_size,), jnp.float32),
                        since=jnp.zeros((), jnp.int32), rejections=jnp.zeros((), jnp.int32), discrimination=idle)

    def plan(carry: ECLCarry, obs, key):
        return carry.replace(inner=inner.plan(carry.inner, obs, key))

    def act(carry: ECLCarry, obs, key):
        k_inner, k_level = jax.random.split(key)
        inner_carry, action = inner.act(carry.inner, obs, k_inner)
        rejected = get_local(inner_carry).rejected
        d_obs, accepts = discriminator_view(obs, rejected, pool, map_cfg, cfg, jnp.zeros((), bool),
                                            visual=bool(discriminator) and discriminator[0].config.visual)
        if cfg.use_proposal2d:
            arrived = action == motion.STOP
        else:  # no 2-D proposal: any goal point of M3D within reach is one
            near = d_obs["points_valid"] & (jnp.linalg.norm(d_obs["points"][:, :2], axis=-1) <= cfg.stop_radius)
            arrived = jnp.any(near)
        d_obs = dict(d_obs, pending=arrived.astype(jnp.float32),
                     action_mask=arrived | (jnp.arange(cfg.num_levels) == 0))
        core, since = carry.core, carry.since + 1
        if discriminator:
            net, params = discriminator
            decide = arrived | (since >= cfg.walk_steps)
            reset = (obs["steps"] == 0)[None]
            new_core, (logits, _, _) = net.apply(params, carry.core[None], jax.tree.map(lambda x: x[None], d_obs),
                                                 reset)
            pick = jnp.argmax(logits[0]) if greedy else jax.random.categorical(k_level, logits[0])
            chosen = pick
            core = jnp.where(decide, new_core[0], jnp.where(obs["steps"] == 0, 0.0, carry.core))
            since = jnp.where(decide, 0, since)
        else:
            chosen = jnp.int32(level)
        accept = accepts[chosen] if cfg.use_recog3d else jnp.ones((), bool)
        reject = arrived & ~accept
        if cfg.use_proposal2d:
            action = jnp.where(reject, motion.TURN_LEFT, action)
        else:
            action = jnp.where(arrived & accept, motion.STOP, action)
        rejected = jnp.where(reject, rec.reject_disc(rejected, obs["pose"][:2], cfg.reject_radius, cell), rejected)
        inner_carry = set_local(inner_carry, get_local(inner_carry).replace(rejected=rejected))
        rejections = jnp.where(obs["steps"] == 0, 0, carry.rejections) + reject.astype(jnp.int32)
        chosen = jnp.asarray(chosen, jnp.int32)
        discrimination = Discrimination(arrived=arrived, level=chosen,
                                        eta=rec.threshold(chosen, cfg.num_levels, cfg.eta_low), accepts=accepts,
                                        accepted=arrived & accept, rejected=reject)
        return (ECLCarry(inner=inner_carry, core=core, since=since, rejections=rejections,
                         discrimination=discrimination), action.astype(jnp.int32))

    settings = {"greedy": greedy, "level": level if discriminator is None else "policy",
                "explorer": explorer is not None, **{f"discriminator.{k}": v for k, v in dataclasses.asdict(cfg).items()},
                **{f"rules.{k}": v for k, v in dataclasses.asdict(modular).items()}}
    if explorer is not None:
        return Agent("ecl", init, act, settings, plan=plan, plan_every=inner.plan_every)
    return Agent("ecl", init, act, settings)


@register_agent("ecl")
def ecl_agent(env, checkpoint: str = "", explorer: "str | None" = None, level: int = 0, greedy: bool = True,
              use_recog3d: bool = True, use_proposal2d: bool = True, use_frontiers: bool = True,
              use_guides: bool = True, rules: str = "") -> Agent:
    """The ECL agent: ``checkpoint`` an experiments/train_objectnav.py workdir (its threshold
    policy, and the explorer of its ``explorer_run``); ``explorer`` another train_explorer.py
    workdir ('' for FBE's frontiers); without ``checkpoint`` the fixed ``level``, FBE's rules.
    Table VII's switches: ``use_recog3d``, ``use_proposal2d``, ``use_frontiers`` (Guid-F),
    ``use_guides`` (Guid-G). ``rules`` ('fbe' or 'fbe_paper') gives the local policy other
    rules than the checkpoint trained with ('': the checkpoint's), at evaluation only."""
    from ecl_jax.discriminator.train import default_config, discriminator_config, load_discriminator
    from ecl_jax.explorer.train import RULES, explorer_config, load_explorer, modular_rules

    if rules and rules not in RULES:
        raise ValueError(f"rules={rules!r}: must be one of {RULES}, or '' for the checkpoint's")

    if checkpoint:
        cfg, net, params, update = load_discriminator(checkpoint)
        discriminator = (net, params)
    else:
        cfg, discriminator, update = default_config(), None, None
    run = cfg.explorer_run if explorer is None else explorer
    loaded = None
    if run:
        run_cfg, ex_net, ex_params, _ = load_explorer(run)
        ex_cfg = dataclasses.replace(explorer_config(run_cfg), use_frontiers=use_frontiers, use_guides=use_guides)
        loaded = (ex_net, ex_params, run_cfg, ex_cfg)
    elif not (use_frontiers and use_guides):
        raise ValueError("use_frontiers / use_guides switch the explorer's candidates: the ecl agent has no explorer "
                         "(pass explorer=<a train_explorer.py workdir> or a checkpoint whose explorer_run names one)")
    d_cfg = dataclasses.replace(discriminator_config(cfg), use_recog3d=use_recog3d, use_proposal2d=use_proposal2d)
    agent = make_ecl_agent(env, d_cfg, modular_rules(rules or cfg.rules), loaded, discriminator, level, greedy)
    settings = dict(agent.settings, checkpoint=checkpoint, explorer_run=run, update=update)
    return dataclasses.replace(agent, settings=settings)
