"""What does E2-CL's curiosity reward R_V (Eq. 1) pay for? A diagnostic: random-walk rollouts
of the pretraining env, R_V of every frame computed exactly as the trainer does (two
augmentations, F_theta embeddings, InfoNCE among the ``rv_group_envs * T`` frames of a group),
averaged by the move that produced the frame: a forward step that moved, a forward step that
collided (pose unchanged), a turn.

    python experiments/analysis/rv_by_action.py                                  # 64x64, T = 32 and 128
    python experiments/analysis/rv_by_action.py --rollouts=32,128,256 --config.env.height=128 --config.env.width=128

If turns outscore forward steps, PPO on R_V learns to turn, and covers less floor than a random
walk. F_theta is freshly initialised (the reward at the start of training), or, with
``--encoders=<workdir>/<run>/encoders``, a trained one (pass that run's config overrides too).

A second table (``--policies``) scores whole behaviours: scripted policies run for one full
episode each, their frames cut into the trainer's ``T = ppo.rollout_length`` rollouts, and for
each policy the mean R_V and R_A (what PPO on R_Exp maximises) next to the area it explores per
episode (what the issue's coverage goal measures). If the policy that explores most does not
also score the highest R_Exp, no optimiser of R_Exp will beat the random walk on coverage.
``--checkpoint=<workdir>/<run>`` scores that run's trained pi_theta too (row ``learned``, also
with ``--policies=``; actions sampled from its logits, from the same starts as the scripted
policies), with F_theta and the whole config (env, network, R_V groups; flags still override)
from that checkpoint.
If the learned policy out-scores the best explorer while seeing less floor, R_Exp's optimum
is not coverage; if it scores lower, PPO has not found the better behaviour. With ``walk``
among the policies (scored first), the last column is each policy's area minus the walk's,
episode by episode from the same starts, with its standard error: whether a lead is more than
noise. ``--areas=FILE`` saves every scored policy's per-episode areas (JSON, with what fixes the
starts), and ``--walk-areas=FILE`` pairs the policies against a walk saved so, instead of
running it again: score the walk once (on the CPU, say), then only the learned policy on the GPU.

    python experiments/analysis/rv_by_action.py --checkpoint=runs/ecl/e2cl --rollouts=32 --episodes=64
    python experiments/analysis/rv_by_action.py --checkpoint=runs/ecl/e2cl --rollouts= --episodes=64 \
        --policies= --walk-areas=walk_areas.json     # the walk of an earlier --areas=walk_areas.json
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

from ecl_jax.pretrain.network import encoder_input
from ecl_jax.pretrain.scripted import POLICIES, learned_act_fn


VIEW_KEYS = ("rgb", "depth", "aug_seed")   # what R_V's views of a frame are made from


def scripted_episode(env, policy: str, num_envs: int, steps: int, seed: int, act_fn=None, params=None):
    """One full episode (``steps = env.max_steps`` steps, from a fresh reset) of a scripted policy
    (:mod:`ecl_jax.pretrain.scripted`: ``walk``, ``spin``, ``forward``, ``bounce``). Returns
    ``[T, B]`` views (the observations R_V reads: ``rgb``, ``aug_seed`` and, with ``env.rgbd``,
    ``depth``), action, pose (the frame *after* each action: ``obs[t]`` is produced by ``action[t]``),
    explored-area gain (m^2), a collided flag and done.
    ``policy="learned"`` samples from ``act_fn(params, obs, key) -> action [B]``
    (:func:`~ecl_jax.pretrain.scripted.learned_act_fn`). The scripted policies of one
    ``(env, num_envs, steps)`` share one compiled rollout, and the learned policy one per
    ``act_fn``, whatever its ``params``."""
    from ecl_jax.pretrain.scripted import POLICIES, check_policy

    check_policy(policy, act_fn)
    index = -1 if policy == "learned" else POLICIES.index(policy)
    run = _episode_fn(env, num_envs, steps, act_fn)
    return run(jax.random.key(seed), jnp.int32(index), params)


@functools.lru_cache(maxsize=None)
def _episode_fn(env, num_envs: int, steps: int, act_fn=None):
    """``run(key, policy index, params) -> episode`` of :func:`scripted_episode`, jitted
    (``act_fn`` given: the learned policy under ``params``, the index unused; else ``params``
    unused). The params are an argument, not constants of the program, so a program compiled
    for one checkpoint serves another (also from the persistent compilation cache)."""
    from ecl_jax.pretrain.scripted import scripted_step

    @jax.jit
    def run(key, index, params):
        k_reset, k_act = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(k_reset, num_envs))
        turns = jnp.zeros(num_envs, jnp.int32)
        policy = "learned" if act_fn is not None else index
        act = None if act_fn is None else functools.partial(act_fn, params)

        def step(carry, k):
            state, turns, action, collided = scripted_step(env, policy, *carry, k, act)
            obs = state.obs
            views = {k: v for k, v in obs.items() if k in VIEW_KEYS}
            return (state, turns), (views, action, obs["pose"], state.metrics["explored_area"], collided,
                                    state.done)

        _, out = jax.lax.scan(step, (state, turns), jax.random.split(k_act, steps))
        return out

    return run


def policy_reward_fn(cfg, network, use_ra: bool = True):
    """The trainer's R_V / R_A hook without centring, jitted once for every policy
    :func:`score_policy` scores (and once in a process for each config and network). R_V and
    (with ``use_ra``) R_A are on whatever the run's switches were (a random-walk run or a
    coverage-only one has neither), so every run is scored on the paper's R_Exp under its own
    F_theta."""
    from ecl_jax.pretrain.objectives import make_intrinsic_reward_fn
    from ecl_jax.rl.configs import override_config

    paper_terms = {"ecl.center_rewards": False, "ecl.explore": "e2cl", "ecl.use_rv": True,
                   "ecl.use_ra": use_ra}
    cfg = override_config(cfg, paper_terms)
    return _once(("reward_fn", _config_key(cfg), network),
                 lambda: jax.jit(make_intrinsic_reward_fn(cfg, network, axis_name=None)))


def score_policy(cfg, reward_fn, params, episode) -> dict:
    """R_V and alpha R_A (``reward_fn`` from :func:`policy_reward_fn` over ``rollout_length``-step
    rollouts of the episode, groups of ``rv_group_envs`` environments) and the episode
    statistics of one policy."""
    from ecl_jax.rl.ppo import Transition
    from ecl_jax.sim.motion import MOVE_FORWARD

    views, action, _, gain, collided, _ = episode
    t = int(cfg.ppo.rollout_length)
    chunks = action.shape[0] // t
    if chunks < 1:
        raise ValueError(f"ppo.rollout_length={t}: longer than the episode ({action.shape[0]} steps)")

    def rollouts(x):    # [chunks * t, B, ...] -> [t, chunks * B, ...], chunk-major
        x = x[:chunks * t].reshape((chunks, t) + x.shape[1:])
        return jnp.swapaxes(x, 0, 1).reshape((t, chunks * x.shape[2]) + x.shape[3:])

    rollout = Transition(obs=jax.tree.map(rollouts, views),
                         action=rollouts(action), log_prob=None, value=None, reward=None, done=None,
                         truncation=None, action_mask=None,
                         reset=jnp.zeros((t, chunks * action.shape[1]), bool), aux=None)
    terms = reward_fn(params, rollout)
    action = np.asarray(action)
    area = np.asarray(gain).sum(0)                                           # [B] m^2
    return {"area": float(area.mean()), "area_per_episode": area,
            "rv": float(np.mean(terms["rv"])) if "rv" in terms else float("nan"),
            "ra": float(np.mean(terms["ra"])) if "ra" in terms else float("nan"),
            "forward": float(np.mean(action == MOVE_FORWARD)),
            "collisions": float(np.asarray(collided).sum(0).mean())}


def per_frame_rv_fn(cfg, network):
    """The trainer's R_V hook per frame (``rv_frame="current"``: ``obs[t]``'s R_V), without R_A
    or centring, jitted once for every rollout length :func:`rv_by_move` sees."""
    from ecl_jax.rl.configs import override_config

    return policy_reward_fn(override_config(cfg, {"ecl.rv_frame": "current"}), network,
                            use_ra=False)


def rv_by_move(rv_fn, params, views, action, pose, done) -> dict:
    """Mean R_V (``rv_fn`` from :func:`per_frame_rv_fn`) of the frames each kind of move
    produced, and how many there were."""
    from ecl_jax.rl.ppo import Transition
    from ecl_jax.sim.motion import MOVE_FORWARD

    rollout = Transition(obs=views, action=action, log_prob=None, value=None,
                         reward=None, done=None, truncation=None, action_mask=None,
                         reset=jnp.zeros(action.shape, bool), aux=None)
    rv = np.asarray(rv_fn(params, rollout)["rv"])                     # [T, B]
    pose, action, done = np.asarray(pose), np.asarray(action), np.asarray(done).astype(bool)
    moved = np.linalg.norm(np.diff(pose[..., :2], axis=0), axis=-1) > 1e-4     # [T-1, B]
    a, r, ok = action[1:], rv[1:], ~done[1:] & ~done[:-1]
    kinds = {"forward (moved)": (a == MOVE_FORWARD) & moved & ok,
             "forward (collided)": (a == MOVE_FORWARD) & ~moved & ok,
             "turn": (a != MOVE_FORWARD) & ok}
    return {name: (float(r[m].mean()) if m.any() else float("nan"), int(m.sum()))
            for name, m in kinds.items()}


def confusable_share(cfg, network, params, frames, seeds) -> float:
    """How weak R_V's signal is: the share of the other frames of an R_V group whose second
    view lies closer to a frame's first view than that frame's own second view (0: every frame
    recognises itself through the augmentations; near 0.5: R_V is mostly augmentation noise)."""
    from ecl_jax.pretrain.augment import AugmentConfig
    from ecl_jax.pretrain.objectives import group_frames, make_views_fn

    aug = AugmentConfig.from_config(cfg.aug)
    views_fn = _once(("views", network, aug), lambda: jax.jit(make_views_fn(network, aug)))
    z1, z2 = views_fn(params, frames, seeds)
    z1, z2 = (np.asarray(group_frames(z, cfg.ecl.rv_group_envs)) for z in (z1, z2))
    s = np.einsum("gnd,gmd->gnm", z1, z2)                                  # [groups, N, N]
    own = np.diagonal(s, axis1=1, axis2=2)[..., None]
    groups, n = s.shape[:2]
    return float(np.sum(s > own) / (groups * n * (n - 1)))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rollouts", default="32,128",
                        help="comma-separated rollout lengths T of the by-move table (empty: no table)")
    parser.add_argument("--frames", type=int, default=4096, help="frames per rollout length (B = frames / T)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--preset", default="paper", help="base config (paper: at 64x64 and 5 scenes unless overridden)")
    parser.add_argument("--encoders", default=None, help="a run's encoders directory: its F_theta replaces the initial one")
    parser.add_argument("--policies", default=",".join(POLICIES),
                        help=f"scripted policies to score (of {', '.join(POLICIES)}; empty: none)")
    parser.add_argument("--episodes", type=int, default=32, help="episodes per scripted policy")
    parser.add_argument("--checkpoint", default=None,
                        help="a run directory (<workdir>/<run>): its latest checkpoint's pi_theta is scored "
                             "as policy 'learned' and its F_theta computes R_V (instead of --encoders)")
    parser.add_argument("--areas", default=None,
                        help="JSON file to write: each scored policy's area per episode (m^2) and the starts")
    parser.add_argument("--walk-areas", default=None,
                        help="a JSON file of --areas holding the walk from the same starts: the paired "
                             "column uses it (when walk is not among --policies)")
    args, rest = parser.parse_known_args(argv)
    lengths = [x.strip() for x in args.rollouts.split(",") if x.strip()]
    if not all(x.isdigit() and int(x) >= 1 for x in lengths):
        raise ValueError(f"--rollouts={args.rollouts!r}: expected comma-separated lengths >= 1, or nothing")
    lengths = [int(x) for x in lengths]
    policies = [p for p in args.policies.split(",") if p]
    unknown = sorted(set(policies) - set(POLICIES))
    if unknown:
        raise ValueError(f"--policies={args.policies!r}: {unknown} not among {POLICIES}")
    if args.checkpoint:
        saved_config, saved_state = _read_checkpoint(args.checkpoint)     # a clear error before any work

    from flax.core import unfreeze

    from ecl_jax.pretrain import config_from_saved, get_preset
    from ecl_jax.pretrain.network import make_network
    from ecl_jax.rl.configs import override_config

    base = get_preset(args.preset)
    if args.checkpoint:
        base = config_from_saved(saved_config["trainer"], base)
    elif args.preset == "paper":
        base = override_config(base, {"env.height": 64, "env.width": 64, "env.num_scenes": 5,
                                      "env.num_episodes": 256})
    base = override_config(base, rest)
    starts = _starts(base, args)
    saved_walk = _read_walk_areas(args.walk_areas, starts) if args.walk_areas else None
    env = _shared_env(base)
    network = make_network(base, (base.env.height, base.env.width))
    print(f"# {base.env.height}x{base.env.width}, {base.env.num_scenes} scenes, F_theta "
          f"{base.model.resnet}/w{base.model.width} ({args.checkpoint or args.encoders or 'initial'}), "
          f"tau_v {base.ecl.tau_v}, R_V group {base.ecl.rv_group_envs} envs", flush=True)
    if lengths:
        print("| T | group N | R_V forward (moved) | R_V forward (collided) | R_V turn "
              "| frames (moved / collided / turn) | confusable share |")
        print("|---|---|---|---|---|---|---|")
    # The variables' shapes first: a run of another shape is refused before anything compiles,
    # and a checkpoint gives every variable (nothing to initialise).
    init_inputs = _init_inputs(env, args.seed)
    init = _once(("init", network), lambda: jax.jit(network.init))
    shapes = jax.eval_shape(init, *init_inputs)
    f_theta = _trained_f_theta(shapes, args.encoders) if args.encoders else None
    if args.checkpoint:
        params = _checkpoint_params(shapes, saved_state, args.checkpoint)
    else:
        params = init(*init_inputs)
        if f_theta is not None:
            params = unfreeze(params)
            params["params"]["f_theta"] = f_theta
    rv_fn = per_frame_rv_fn(base, network)
    for t in lengths:
        num_envs = max(base.ecl.rv_group_envs, args.frames // t)
        views, action, pose, _, _, done = scripted_episode(env, "walk", num_envs, t, args.seed)
        res = rv_by_move(rv_fn, params, views, action, pose, done)
        vals = list(res.values())
        confusable = confusable_share(base, network, params, encoder_input(views), views["aug_seed"])
        print(f"| {t} | {base.ecl.rv_group_envs * t} | " + " | ".join(f"{v:.3f}" for v, _ in vals)
              + " | " + " / ".join(str(n) for _, n in vals) + f" | {confusable:.3f} |", flush=True)
    if policies or args.checkpoint:
        print(f"\n# scripted policies: {args.episodes} episodes of {base.env.max_steps} steps each, "
              f"R_V / R_A over {base.ppo.rollout_length}-step rollouts (alpha {base.ecl.alpha})")
        print("| policy | area per episode (m^2) | R_V | alpha R_A | R_Exp | forward share "
              "| collisions per episode | area s.e. | area - walk's, same starts (m^2) |")
        print("|---|---|---|---|---|---|---|---|---|")
        walk_area = None if "walk" in policies else saved_walk
        areas = {}
        act_fn = learned_act_fn(network) if args.checkpoint else None
        reward_fn = policy_reward_fn(base, network)
        walk_first = sorted(policies, key=lambda name: name != "walk")     # the pairs' reference
        for policy in walk_first + (["learned"] if args.checkpoint else []):
            episode = scripted_episode(env, policy, starts["episodes"], base.env.max_steps,
                                       args.seed, *((act_fn, params) if policy == "learned" else ()))
            r = score_policy(base, reward_fn, params, episode)
            area = r["area_per_episode"]
            areas[policy] = [float(a) for a in area]
            if policy == "walk":
                walk_area = area
            paired = "" if walk_area is None or policy == "walk" else _mean_and_se(area - walk_area)
            print(f"| {policy} | {r['area']:.2f} | {r['rv']:.3f} | {r['ra']:.3f} | "
                  f"{np.nansum([r['rv'], r['ra']]):.3f} | {r['forward']:.2f} | "
                  f"{r['collisions']:.1f} | {_se(area):.2f} | {paired} |", flush=True)
        if args.areas:
            with open(args.areas, "w", encoding="utf-8") as f:
                json.dump({"starts": starts, "area_per_episode": areas}, f, indent=1)
    return 0


# The envs and jitted functions of this process, so that a later main() call (the notebook and the
# tests make several in one process) reuses the programs an earlier one traced and compiled:
# :func:`_episode_fn` keeps one rollout per env object, and jax one trace per function object.
_SHARED: dict = {}


def _once(key, make):
    """``make()``, called once per ``key`` in this process (held in :data:`_SHARED`)."""
    if key not in _SHARED:
        _SHARED[key] = make()
    return _SHARED[key]


def _config_key(cfg) -> str:
    """A config's values as a string key (equal configs give the same one)."""
    return json.dumps(cfg.to_dict(), sort_keys=True, default=repr)


def _shared_env(cfg):
    """``build_env(cfg)`` once per env section and coverage weight (all it reads) in this
    process; the whole config is validated on every call, as ``build_env`` does."""
    from ecl_jax.pretrain import build_env, validate

    validate(cfg)
    key = json.dumps({"env": cfg.env.to_dict(), "coverage_reward": cfg.ecl.coverage_reward},
                     sort_keys=True, default=repr)
    return _once(("env", key), lambda: build_env(cfg))


# Env fields that change only how the frames look: a walk's path and area do not depend on them.
APPEARANCE_ONLY = ("render_mode", "rgbd", "room_floors", "texture_cell", "texture_contrast")


def _starts(cfg, args) -> dict:
    """What fixes the episodes' starts and the scripted policies' paths: the env config (less
    :data:`APPEARANCE_ONLY`), the seed and the number of episodes, as :func:`scripted_episode`
    runs them."""
    g = cfg.ecl.rv_group_envs      # whole R_V groups: the episode count rounds up to a multiple
    env = {k: v for k, v in cfg.env.to_dict().items() if k not in APPEARANCE_ONLY}
    # Through JSON once, so that tuples compare equal to the lists a saved file gives back.
    return json.loads(json.dumps({"seed": args.seed, "episodes": -(-args.episodes // g) * g, "env": env}))


def _read_walk_areas(path: str, starts: dict) -> np.ndarray:
    """The walk's per-episode areas ``[episodes]`` saved by ``--areas`` in ``path``; a
    ValueError unless they come from the same ``starts``."""
    def fields(s: dict) -> dict:    # {"seed": .., "episodes": .., "env.height": .., ...}
        return {"seed": s["seed"], "episodes": s["episodes"], **{f"env.{k}": v for k, v in s["env"].items()}}

    try:
        with open(path, encoding="utf-8") as f:
            saved = json.load(f)
        walk = saved["area_per_episode"]["walk"]
        theirs = fields(saved["starts"])
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        raise ValueError(f"--walk-areas={path!r}: not an --areas file holding the walk ({e!r})") from None
    ours = fields(starts)
    differ = [f"{k}={theirs.get(k)!r} there, {ours.get(k)!r} here" for k in sorted(set(theirs) | set(ours))
              if theirs.get(k) != ours.get(k)]
    if differ:
        raise ValueError(f"--walk-areas={path!r}: its walk ran from other starts ({'; '.join(differ)}); "
                         "the pairs need the same starts")
    return np.asarray(walk, np.float64)


def _se(x: np.ndarray) -> float:
    """Standard error of the mean of ``x`` (nan for fewer than two values)."""
    return float(np.std(x, ddof=1) / np.sqrt(x.size)) if x.size > 1 else float("nan")


def _mean_and_se(x: np.ndarray) -> str:
    """``"+1.23 ± 0.45"``: the mean of ``x`` and its standard error. The scripted policies and
    the learned one start from the same poses (one reset key), so per-episode differences pair
    each episode with the walk's from the same start."""
    return f"{x.mean():+.2f} ± {_se(x):.2f}"


def _trained_f_theta(shapes, directory: str):
    """F_theta's parameters read from a run's ``encoders`` directory, checked against this
    config's (``shapes``: the network's variables, or their shapes)."""
    from ecl_jax.pretrain import load_encoders

    _, variables = load_encoders(directory)["f_theta"]
    if not _same_shapes(variables["params"], shapes["params"]["f_theta"]):
        raise ValueError(f"--encoders={directory!r}: its F_theta does not match this config's "
                         "(pass the run's model overrides)")
    return variables["params"]


def _read_checkpoint(run_dir: str):
    """``(config, state)`` saved in the latest checkpoint under ``run_dir/checkpoints``."""
    from ecl_jax.rl.checkpoint import read_latest

    try:
        _, config, state = read_latest(os.path.join(run_dir, "checkpoints"))
    except ValueError as e:
        raise ValueError(f"--checkpoint={run_dir!r}: {e}") from None
    return config, state


def _same_shapes(a, b) -> bool:
    """Whether two pytrees have the same structure and leaf shapes."""
    shapes = lambda tree: (jax.tree.structure(tree), [np.shape(x) for x in jax.tree.leaves(tree)])
    return shapes(a) == shapes(b)


def _checkpoint_params(shapes, saved_state, run_dir: str):
    """The network variables of a checkpoint's state in float32 (a half-precision export
    widened; shapes checked against ``shapes``: the network's variables, or their shapes), as
    host arrays: the restored arrays are committed to a device, and jit traces its functions
    again for committed arguments, so host arrays let the reward function traced for
    ``--encoders`` or initial parameters serve these too."""
    from ecl_jax.rl.checkpoint import params_in_float32

    if not _same_shapes(saved_state["params"], shapes):
        raise ValueError(f"--checkpoint={run_dir!r}: its network does not match this config's "
                         "(pass the run's overrides)")
    return jax.tree.map(np.asarray, params_in_float32(saved_state["params"]))


def _init_inputs(env, seed: int) -> tuple:
    """The arguments of ``network.init`` for ``env``'s observations (batch 1): zeros of the
    observation's shapes. Initialising jitted on them gives the same values as eagerly on a
    real reset, five times faster on the CPU (eager runs compile every op)."""
    shapes = _once(("obs_shapes", env), lambda: jax.eval_shape(env.reset, jax.random.key(0)).obs)
    obs = jax.tree.map(lambda s: jnp.zeros((1,) + s.shape, s.dtype), shapes)
    return jax.random.key(seed), (), obs, jnp.ones(1, bool)


if __name__ == "__main__":
    sys.exit(main())
