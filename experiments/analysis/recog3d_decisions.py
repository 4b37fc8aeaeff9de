"""What Recog-3D decides where the `ecl` agent arrives, at every level b of the threshold.

Plays the `ecl` agent (a trained explorer and threshold policy) on ObjectNav episodes and, at
every arrival (a step where the local policy would STOP and Recog-3D tests the proposal), reads
Recog-3D's answer at all N_D levels (``Discrimination.accepts``), the level the threshold policy
picked, and whether a STOP there would succeed (inside the goal's success region with the goal
in view: the env's own test), through ``ecl_jax.sim.evaluate.make_rollout``'s ``tally``. The
table then says, for each level, how many right arrivals it would keep and how many wrong ones
it would turn away: whether any eta could help, and which the policy uses. Table VII's Recog-3D
row asks the same question by removing it.

    python experiments/analysis/recog3d_decisions.py --scenes=out/scenes/hard_val \\
        --episode-file=out/scenes/hard_val/episodes_4.npz --episodes=4 --res=64x64 --max-steps=250 \\
        --checkpoint=demo/ecl_objectnav --explorer=demo/ecl_explorer --json=out/recog3d.json
"""

from __future__ import annotations

import json
import sys

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from ecl_jax import cli


def arrival_tally(env, num_levels: int):
    """``tally(state, carry, live) -> dict`` for ``ecl_jax.sim.evaluate.make_rollout``: per step
    of the batch, ``arrivals_right`` / ``arrivals_wrong`` () int32 arrivals where a STOP would /
    would not succeed; ``accepts_right`` / ``accepts_wrong`` (N_D,) those Recog-3D accepts at
    each level; ``chosen_right`` / ``chosen_wrong`` (N_D,) the levels the policy picked there."""
    base = env.unwrapped

    def tally(state, carry, live):
        seen = carry.discrimination
        agents = state.pipeline_state
        right = (agents.goal_distance <= base.region_tolerance) & jax.vmap(base.goal_visible)(
            agents, state.obs["semantic"])                                   # what the env tests at STOP
        arrived = seen.arrived & live
        chosen = jax.nn.one_hot(seen.level, num_levels, dtype=jnp.int32)
        out = {}
        for name, mask in (("right", arrived & right), ("wrong", arrived & ~right)):
            out[f"arrivals_{name}"] = mask.sum(dtype=jnp.int32)
            out[f"accepts_{name}"] = (seen.accepts & mask[:, None]).sum(0, dtype=jnp.int32)
            out[f"chosen_{name}"] = (chosen * mask[:, None]).sum(0, dtype=jnp.int32)
        return out

    return tally


def format_table(sums: dict, etas) -> str:
    """Markdown: per level b, eta_b, the share of right arrivals accepted, of wrong ones
    rejected, and the policy's picks."""
    right, wrong = int(sums["arrivals_right"]), int(sums["arrivals_wrong"])
    share = lambda n, d: f"{100 * n / d:.1f}" if d else "n/a"
    lines = [f"{right} arrivals where a STOP succeeds, {wrong} where it fails; "
             f"{int(sums['success'])} episodes succeeded", "",
             "| b | eta_b | right arrivals accepted % | wrong arrivals rejected % | picked at right | picked at wrong |",
             "|---|---|---|---|---|---|"]
    for b, eta in enumerate(etas):
        lines.append(f"| {b} | {eta:.3f} | {share(sums['accepts_right'][b], right)} | "
                     f"{share(wrong - sums['accepts_wrong'][b], wrong)} | {int(sums['chosen_right'][b])} | "
                     f"{int(sums['chosen_wrong'][b])} |")
    return "\n".join(lines)


def build_parser():
    from ecl_jax.explorer.train import RULES

    parser = cli.parser(__doc__)
    parser.add_argument("--scenes", required=True, help="a make_scenes.py output directory")
    parser.add_argument("--episode-file", required=True, help="an episode set of those scenes")
    parser.add_argument("--episodes", type=cli.positive_int, default=16, help="episodes to play")
    parser.add_argument("--first", type=cli.nonnegative_int, default=0, help="the first episode's index in the set")
    parser.add_argument("--checkpoint", required=True, help="the threshold policy's run (train_objectnav.py)")
    parser.add_argument("--explorer", required=True, help="the explorer's run (train_explorer.py)")
    parser.add_argument("--segmenter", default="persistent", help="the segmenter the agent maps with")
    parser.add_argument("--rules", default="", choices=("",) + RULES,
                        help="the local policy's rules, if not the checkpoint's (the ecl agent's rules option)")
    parser.add_argument("--no-recog3d", action="store_true",
                        help="accept every arrival (Table VII's row): the table still shows each level's answer")
    parser.add_argument("--res", type=cli.resolution, default="128x128", help="camera image HxW in pixels")
    parser.add_argument("--max-steps", type=cli.positive_int, default=500, help="steps before an episode ends")
    parser.add_argument("--batch", type=cli.positive_int, default=16, help="episodes played at once")
    parser.add_argument("--seed", type=cli.nonnegative_int, default=0, help="seed of the agent's and segmenter's keys")
    parser.add_argument("--json", default=None, help="also write the sums and the table here")
    return parser


def main(argv=None) -> int:
    from ecl_jax.discriminator import recognition as rec
    from ecl_jax.discriminator.config import DiscriminatorConfig
    from ecl_jax.agents import get_agent
    from ecl_jax.mapping import MapConfig, MappingWrapper
    from ecl_jax.mapping.config import map_size_for
    from ecl_jax.perception.segmenter import make_segmenter
    from ecl_jax.render import RenderConfig
    from ecl_jax.scenes.io import load_pool
    from ecl_jax.sim import EnvConfig, ObjectNavEnv
    from ecl_jax.sim.episodes import load_episodes
    from ecl_jax.sim.evaluate import make_rollout
    import ecl_jax.discriminator.agent  # noqa: F401  (registers ecl)

    args = build_parser().parse_args(argv)
    pool, _, house_cfg, _ = load_pool(args.scenes)
    episodes = load_episodes(args.episode_file, pool)
    if args.first + args.episodes > episodes.num_episodes:
        raise ValueError(f"--first={args.first}, --episodes={args.episodes}: the episode set holds only "
                         f"{episodes.num_episodes}")
    if args.episodes % args.batch:
        raise ValueError(f"--episodes={args.episodes}: must be a multiple of --batch={args.batch}")
    segment = make_segmenter(args.segmenter)
    # The semantic image stays in the observation for the truth test (agent_view hides it).
    env_cfg = EnvConfig(height=args.res[0], width=args.res[1], max_steps=args.max_steps, privileged_obs=True)
    map_cfg = MapConfig(size=max(map_size_for(house_cfg, MapConfig().cell_size), MapConfig().size))
    base = ObjectNavEnv(pool, episodes, env_cfg, render_config=RenderConfig(texture_cell=house_cfg.texture_cell))
    env = MappingWrapper(base, segment, map_cfg)
    agent = get_agent("ecl", env, checkpoint=args.checkpoint, explorer=args.explorer, rules=args.rules,
                      use_recog3d=not args.no_recog3d)
    d_cfg = DiscriminatorConfig(**{k.split(".", 1)[1]: v for k, v in agent.settings.items()
                                   if k.startswith("discriminator.")})
    rollout = make_rollout(env, agent, args.max_steps, tally=arrival_tally(env, d_cfg.num_levels))
    indices = np.arange(args.first, args.first + args.episodes, dtype=np.int32)
    total = None
    for n, start in enumerate(tqdm(range(0, indices.size, args.batch), desc="ecl", unit="batch")):
        final, _, out = rollout(jnp.asarray(indices[start:start + args.batch]),
                                jax.random.fold_in(jax.random.PRNGKey(args.seed), n))
        sums = jax.device_get(dict(out["tally"], success=(final["success"] > 0).sum()))
        total = sums if total is None else jax.tree.map(np.add, total, sums)
    etas = [float(rec.threshold(b, d_cfg.num_levels, d_cfg.eta_low)) for b in range(d_cfg.num_levels)]
    table = format_table(total, etas)
    print(table)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({"args": vars(args) | {"res": list(args.res)}, "etas": etas, "table": table,
                       **{k: np.asarray(v).tolist() for k, v in total.items()}}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
