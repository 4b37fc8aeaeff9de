"""The frames a modular agent checks before STOP, and how other check rules would have judged them.

    python experiments/analysis/stop_frames.py --segmenter=noisy --scenes=out/scenes/val \
        --episode-file=out/results/val_episodes.npz --episodes=50 --out=out/stop_frames.npz \
        [--agent=fbe] [--agent-option KEY=VALUE ...]

Plays the episodes with the agent (``ModularConfig`` options as in ``eval_objectnav.py``) and
keeps every frame at which its check before STOP ran: a confirming frame (the carry's
``confirmations`` grew) or a refuting one (``rejected`` grew). Per frame it saves the agent's
labels, the true labels, the z-depth, the goal, the action and the privileged geodesic distance
to the success region. It prints whether each STOP of a failed episode faced a real instance
and, for a grid of depth limits and share margins, how many *good* frames (in the success
region, the goal in view) and how many others each rule would confirm. A diagnostic, so the
steps run as a Python loop over one jitted step (the evaluation harness's ``while_loop`` keeps
no frames but the first episode's).
"""

from __future__ import annotations

import argparse
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # experiments/: eval_objectnav

import ecl_jax.agents.modular  # noqa: F401,E402  (registers fbe, random_sample)
from ecl_jax import cli  # noqa: E402
from ecl_jax.agents import get_agent  # noqa: E402
from ecl_jax.mapping import MappingWrapper  # noqa: E402
from ecl_jax.perception.segmenter import BACKGROUND, labels_of, make_segmenter  # noqa: E402
from ecl_jax.planning.frontiers import box_sum  # noqa: E402
from ecl_jax.scenes.io import load_pool  # noqa: E402
from ecl_jax.sim.env import EnvConfig, ObjectNavEnv  # noqa: E402
from ecl_jax.sim.episodes import load_episodes  # noqa: E402
from ecl_jax.sim.evaluate import agent_view  # noqa: E402
from eval_objectnav import parse_option  # noqa: E402

KEPT = ("labels", "truth", "depth", "goal", "action", "distance")


def collect(env, agent, indices: np.ndarray, key: jax.Array, batch: int) -> dict:
    """Every checked frame of the episodes ``indices``: {name: (N, ...)} plus ``episode``, ``t``
    (N,), ``episodes`` (the indices) and ``success`` (one per index)."""

    @jax.jit
    def reset(idx, key):
        k1, k2 = jax.random.split(key)
        n = idx.shape[0]
        return jax.vmap(env.reset_to)(idx, jax.random.split(k1, n)), jax.vmap(agent.init)(jax.random.split(k2, n))

    @jax.jit
    def step(state, carry, finished, key):
        view = agent_view(state)
        carry_next, action = jax.vmap(agent.act)(carry, view, jax.random.split(key, finished.shape[0]))
        new = jax.vmap(env.step)(state, action)
        keep = lambda old, nxt: jnp.where(finished.reshape(finished.shape + (1,) * (nxt.ndim - 1)), old, nxt)
        checked = ((carry_next.confirmations == carry.confirmations + 1)
                   | (carry_next.rejected.sum((1, 2)) > carry.rejected.sum((1, 2)))) & ~finished
        record = dict(labels=view["labels"], truth=labels_of(state.obs["semantic"]), depth=state.obs["depth"][..., 0],
                      goal=view["goal"], action=action, distance=state.pipeline_state.goal_distance,
                      checked=checked, success=new.metrics["success"], done=(new.done > 0) & ~finished)
        return jax.tree.map(keep, state, new), jax.tree.map(keep, carry, carry_next), finished | (new.done > 0), record

    frames = {k: [] for k in KEPT + ("episode", "t")}
    success = []
    for b0 in tqdm(range(0, indices.size, batch), desc="stop frames", unit="batch"):
        chunk = indices[b0:b0 + batch]
        idx = jnp.asarray(np.concatenate([chunk, np.full(batch - chunk.size, chunk[0], np.int32)]))
        key, sub = jax.random.split(key)
        state, carry = reset(idx, sub)
        finished = jnp.zeros((batch,), bool)
        won = np.zeros(batch)
        for t in range(env.config.max_steps):
            key, sub = jax.random.split(key)
            state, carry, finished, record = step(state, carry, finished, sub)
            record = jax.tree.map(np.asarray, record)
            for e in np.nonzero(record["checked"][:chunk.size])[0]:
                for name in KEPT:
                    frames[name].append(record[name][e])
                frames["episode"].append(chunk[e])
                frames["t"].append(t)
            won[record["done"]] = record["success"][record["done"]]
            if bool(np.all(np.asarray(finished))):
                break
        success.append(won[:chunk.size])
    out = {k: np.asarray(v) for k, v in frames.items()}
    out["episodes"], out["success"] = indices, np.concatenate(success)
    return out


def rule_table(frames: dict, region_tolerance: float, pixels: int = 16, share: float = 0.5,
               depths=(0.8, 1.0, 1.2, 1.5, 2.0), margins=(0, 4, 8, None)) -> list[str]:
    """Markdown rows: for each depth limit (m) and share margin (pixels; 0 no share test, None
    the whole near view), the good frames (in the region, >= ``pixels`` true goal pixels) and the
    other frames that ``pixels`` goal labels within the depth and the share would confirm."""
    goal = jnp.asarray(frames["goal"])[:, None, None]
    labels, depth = jnp.asarray(frames["labels"]), jnp.asarray(frames["depth"])
    good = np.asarray((frames["distance"] <= region_tolerance)
                      & (np.asarray(((jnp.asarray(frames["truth"]) == goal)).sum((1, 2))) >= pixels))
    rows = ["| depth limit m | share margin px | good frames confirmed | other frames confirmed |", "|---|---|---|---|"]
    for limit in depths:
        seen = (labels == goal) & (depth <= limit)
        count = seen.sum((1, 2))
        objects = (labels != BACKGROUND) & (depth <= limit)
        for margin in margins:
            ok = count >= pixels
            if margin != 0:
                around = objects if margin is None else objects & (jax.vmap(lambda m: box_sum(m, margin))(seen) > 0.5)
                ok = ok & (count >= share * around.sum((1, 2)))
            ok = np.asarray(ok)
            name = "off" if margin == 0 else ("whole view" if margin is None else str(margin))
            rows.append(f"| {limit:g} | {name} | {(ok & good).sum()} / {good.sum()} | {(ok & ~good).sum()} / {(~good).sum()} |")
    return rows


def failed_stops(frames: dict, pixels: int = 16) -> list[str]:
    """One line per STOP of a failed episode: the goal labels and the true goal pixels in view,
    the median depth (m) of the goal labels, and what the labels lie on in truth."""
    from ecl_jax.scenes.classes import OBJECT_CATEGORIES

    names = list(OBJECT_CATEGORIES) + ["background"]
    lines = []
    for i in np.nonzero(frames["action"] == 0)[0]:   # motion.STOP
        if frames["success"][np.searchsorted(frames["episodes"], frames["episode"][i])] > 0:
            continue
        goal = frames["goal"][i]
        seen = frames["labels"][i] == goal
        real = int((frames["truth"][i] == goal).sum())
        under = np.bincount(frames["truth"][i][seen], minlength=len(names))
        lines.append(f"episode {frames['episode'][i]} step {frames['t'][i]}: {names[goal]}, {int(seen.sum())} goal labels "
                     f"at a median {np.median(frames['depth'][i][seen]):.2f} m, {real} true goal pixels "
                     f"({'a real instance' if real >= pixels else 'no real instance'}); the labels lie on "
                     + ", ".join(f"{names[k]} {int(v)}" for k, v in enumerate(under) if v))
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--agent", default="fbe", choices=("fbe", "random_sample"))
    parser.add_argument("--segmenter", default="noisy", choices=("oracle", "noisy"))
    parser.add_argument("--scenes", required=True, help="a scene directory of make_scenes.py")
    parser.add_argument("--episode-file", required=True, help="an episode set saved by eval_objectnav.py")
    parser.add_argument("--first", type=int, default=0, help="first episode of the set to play")
    parser.add_argument("--episodes", type=int, default=50, help="how many episodes, from --first")
    parser.add_argument("--batch", type=int, default=25)
    parser.add_argument("--res", type=cli.resolution, default=(64, 64))
    parser.add_argument("--max-steps", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--agent-option", type=parse_option, action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--out", required=True, help="the .npz of the checked frames")
    parser.add_argument("--tabulate", action="store_true", help="read --out (saved before) instead of playing")
    args = parser.parse_args(argv)
    pool, _, _, _ = load_pool(args.scenes)
    episodes = load_episodes(args.episode_file, pool)
    if not 0 <= args.first < args.first + args.episodes <= episodes.num_episodes:
        parser.error(f"--first={args.first} --episodes={args.episodes}: the set holds {episodes.num_episodes} episodes")
    env = MappingWrapper(ObjectNavEnv(pool, episodes, EnvConfig(height=args.res[0], width=args.res[1],
                                                                max_steps=args.max_steps)),
                         make_segmenter(args.segmenter))
    if args.tabulate:
        frames = dict(np.load(args.out))
    else:
        agent = get_agent(args.agent, env, **dict(args.agent_option))
        env = env.with_cloud(agent.reads_cloud)  # as eval_objectnav.py
        indices = np.arange(args.first, args.first + args.episodes, dtype=np.int32)
        frames = collect(env, agent, indices, jax.random.PRNGKey(args.seed), min(args.batch, indices.size))
        np.savez_compressed(args.out, **frames)
    print(f"{args.agent}, {args.segmenter} segmenter, episodes {args.first}-{args.first + args.episodes - 1}: "
          f"SR {100 * frames['success'].mean():.1f}%, {frames['t'].size} checked frames; wrote {args.out}")
    print("\n".join(failed_stops(frames)))
    print("\n".join(rule_table(frames, env.unwrapped.region_tolerance)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
