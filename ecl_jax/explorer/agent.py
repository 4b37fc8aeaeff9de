"""The ``explorer`` agent: a trained explorer's decisions every u steps (its ``plan``) and the
modular agent's local policy, goal approach and STOP rule between them (its ``act``, the tuned
FBE's rules, or the paper FBE's with ``rules="fbe_paper"``), so that against ``fbe`` only the
choice of where to explore differs.

    python experiments/eval_objectnav.py --agent=explorer --agent-option=checkpoint=runs/explorer ...
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from ecl_jax.agents.modular import make_modular_agent, set_goal
from ecl_jax.agents.registry import Agent, register_agent
from ecl_jax.explorer.env import explorer_view
from ecl_jax.planning.frontiers import ExplorerChoices


@struct.dataclass
class ExplorerDecision:
    """The explorer's latest decision, kept for inspection (it changes no action):
    ``candidates`` the N_E candidates it chose among (map cells, masks, scores U(f) - alpha
    d_g); ``logits`` (N_E,) its policy's, masked (Eq. 6); ``choice`` () int32 the slot it
    chose, -1 before the first decision."""

    candidates: ExplorerChoices
    logits: jax.Array
    choice: jax.Array


@struct.dataclass
class ExplorerCarry:
    """``local`` the modular agent's carry; ``core`` (H,) the GRU state; ``decision`` the
    latest :class:`ExplorerDecision`."""

    local: object
    core: jax.Array
    decision: ExplorerDecision


def make_explorer_agent(env, network, params, cfg, explorer, modular, greedy: bool = True,
                        local: "Agent | None" = None) -> Agent:
    """``env`` a MappingWrapper env; ``network``, ``params`` a trained explorer's; ``explorer``
    its :class:`ExplorerConfig`; ``modular`` the local policy's ModularConfig. ``greedy``: the
    most probable candidate, else a sample. ``local``: the 'goal'-mode modular agent to use
    (default: ``make_modular_agent(env, 'goal', modular)``)."""
    if not getattr(env, "cloud", True):
        raise ValueError("the explorer reads info['cloud'] (its point-cloud input): needs a MappingWrapper "
                         "with cloud=True")
    local = local or make_modular_agent(env, "goal", modular)
    map_cfg = env.map_cfg
    explorer.check_map(map_cfg.size)

    n = explorer.num_goals
    no_decision = ExplorerDecision(
        candidates=ExplorerChoices(cell=jnp.zeros((n, 2), jnp.int32), mask=jnp.zeros((n,), bool),
                                   global_mode=jnp.zeros((), bool), score=jnp.full((n,), -jnp.inf, jnp.float32)),
        logits=jnp.zeros((n,), jnp.float32), choice=jnp.int32(-1))

    def init(key):
        return ExplorerCarry(local=local.init(key), core=network.initialize_carry(1)[0], decision=no_decision)

    def plan(carry: ExplorerCarry, obs, key):
        k_view, k_pick = jax.random.split(key)
        view, candidates = explorer_view(obs, map_cfg, explorer, k_view, visual=network.config.visual)
        reset = (obs["steps"] == 0)[None]
        core, (logits, _, _) = network.apply(params, carry.core[None], jax.tree.map(lambda x: x[None], view), reset)
        choice = jnp.argmax(logits[0]) if greedy else jax.random.categorical(k_pick, logits[0])
        decision = ExplorerDecision(candidates=candidates, logits=logits[0].astype(jnp.float32),
                                    choice=choice.astype(jnp.int32))
        return ExplorerCarry(local=set_goal(carry.local, candidates.cell[choice], modular.pool), core=core[0],
                             decision=decision)

    def act(carry: ExplorerCarry, obs, key):
        local_carry, action = local.act(carry.local, obs, key)
        return carry.replace(local=local_carry), action

    settings = {"greedy": greedy, "decide_every": explorer.decide_every,
                "rules": cfg.rules, **{f"explorer.{k}": v for k, v in cfg.explorer.to_dict().items()}}
    return Agent("explorer", init, act, settings, plan=plan, plan_every=explorer.decide_every)


@register_agent("explorer")
def explorer_agent(env, checkpoint: str = "", greedy: bool = True) -> Agent:
    """The explorer trained in ``checkpoint`` (an experiments/train_explorer.py workdir)."""
    from ecl_jax.explorer.train import explorer_config, load_explorer, modular_rules

    if not checkpoint:
        raise ValueError("the explorer agent needs checkpoint=<a train_explorer.py workdir> "
                         "(--agent-option=checkpoint=PATH)")
    cfg, network, params, update = load_explorer(checkpoint)
    agent = make_explorer_agent(env, network, params, cfg, explorer_config(cfg), modular_rules(cfg.rules), greedy)
    settings = dict(agent.settings, checkpoint=checkpoint, update=update)
    return Agent(agent.name, agent.init, agent.act, settings, plan=agent.plan, plan_every=agent.plan_every)
