"""The coarse-to-fine discriminator: eta's levels and the 4-of-8 rule on hand-built clouds
against a numpy reference, zeroing only the rejected points and cells, the reward table, and
the ecl agent never stopping on a rejected proposal (a hand-built map and cloud), the demo's
checkpoints playing steps of an episode, the training env's decisions (accept, reject, their
rewards and zeroing) over a static stand-in world, and train_objectnav.py resuming exactly."""

from __future__ import annotations

import dataclasses
import os
import shutil
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State

from ecl_jax.agents.modular import PAPER_RULES, ModularConfig
from ecl_jax.discriminator import (DiscriminatorConfig, decision_reward, level_accepts, points_in_cells,
                                   proposal_points, recognise, reject_disc, threshold, zero_points, zero_semantics)
from ecl_jax.mapping import CloudConfig, MapConfig, init_map2d
from ecl_jax.mapping import map2d as map2d_lib
from ecl_jax.mapping.cloud import PointCloud
from ecl_jax.scenes.classes import OBJECT_CATEGORIES
from ecl_jax.sim import motion
from ecl_jax.sim.env import EnvConfig

C = len(OBJECT_CATEGORIES)
GOAL = OBJECT_CATEGORIES.index("chair")


def _cloud(xyz, p_goal, other=0.1, slots=48):
    """A fused cloud of ``slots`` slots: the given points valid, goal probability ``p_goal``,
    every other class ``other``."""
    n = len(xyz)
    probs = np.zeros((slots, C), np.float32)
    probs[:n] = other
    probs[:n, GOAL] = p_goal
    pts = np.zeros((slots, 3), np.float32)
    pts[:n] = xyz
    valid = np.arange(slots) < n
    return PointCloud(xyz=jnp.asarray(pts), probs=jnp.asarray(probs), valid=jnp.asarray(valid),
                      count=jnp.asarray(valid.astype(np.int32)))


def _reference(xyz, p, candidates, eta, k=8, agree=4):
    """numpy: candidate i confirmed when p_i > eta and >= agree of its k nearest others > eta."""
    d = np.linalg.norm(xyz[:, None] - xyz[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    out = np.zeros(len(xyz), bool)
    for i in np.flatnonzero(candidates):
        nearest = np.argsort(d[i], kind="stable")[:k]
        out[i] = p[i] > eta and np.sum(p[nearest] > eta) >= agree
    return out


def test_eta_levels_and_the_four_of_eight_rule():
    np.testing.assert_allclose(np.asarray(threshold(jnp.arange(14))), 0.5 + np.arange(14) * 0.5 / 14, rtol=1e-6)
    assert float(threshold(0)) == 0.5 and float(threshold(13)) == pytest.approx(0.5 + 13 / 28)
    # A point at the origin, 8 neighbours at 0.1 m (4 of them 0.8, 4 of them 0.3), a 9th at
    # 0.2 m with 0.95 (not among the 8 nearest) and a far cluster.
    ring = [(0.1 * np.cos(a), 0.1 * np.sin(a), 0.0) for a in np.arange(8) * np.pi / 4]
    xyz = np.array([(0.0, 0.0, 0.0), *ring, (0.2, 0.2, 0.0), *[(3.0 + 0.05 * i, 0.0, 0.0) for i in range(6)]],
                   np.float32)
    p = np.array([0.8] + [0.8, 0.3] * 4 + [0.95] + [0.7] * 6, np.float32)
    cloud = _cloud(xyz, p)
    candidates = np.zeros(48, bool)
    candidates[:len(xyz)] = True
    fn = jax.jit(recognise, static_argnames=("k", "min_agree", "max_points"))
    for eta in (0.5, 0.69, 0.75, 0.79, 0.81):
        got = np.asarray(fn(cloud, jnp.asarray(candidates), jnp.int32(GOAL), eta))[:len(xyz)]
        np.testing.assert_array_equal(got, _reference(xyz, p, candidates[:len(xyz)], eta))
    centre = np.asarray(fn(cloud, jnp.asarray(candidates), jnp.int32(GOAL), 0.75))[0]
    assert centre                                             # exactly 4 of 8 agree: confirmed
    p3 = p.copy()
    p3[1] = 0.3                                               # 3 of 8: not confirmed
    assert not bool(fn(_cloud(xyz, p3), jnp.asarray(candidates), jnp.int32(GOAL), 0.75)[0])
    # Every level at once; ``reach`` keeps the far cluster (confirmed up to 0.7) out.
    accepts, share = jax.jit(level_accepts, static_argnames=("reach", "num_levels", "low", "k", "min_agree",
                                                             "max_points"))(
        cloud, jnp.asarray(candidates), jnp.int32(GOAL), jnp.zeros(2), reach=0.5)
    etas = 0.5 + np.arange(14) * 0.5 / 14
    near = np.linalg.norm(xyz[:, :2], axis=-1) <= 0.5
    want = [bool(np.any(_reference(xyz, p, candidates[:len(xyz)], e) & near)) for e in etas]
    np.testing.assert_array_equal(np.asarray(accepts), want)
    assert want[:6] == [True] * 6 and not any(want[9:])
    np.testing.assert_allclose(np.asarray(share),
                               [_reference(xyz, p, candidates[:len(xyz)], e).mean() for e in etas], rtol=1e-6)


def test_zeroing_only_the_rejected_points_and_cells():
    """Cells: the map's words (the default storage) are zeroed as the byte layout is."""
    map_cfg = MapConfig(size=96)
    rng = np.random.default_rng(0)
    cells = rng.integers(0, 256, (96, 96, map_cfg.num_channels), dtype=np.uint8)
    m2, as_bytes = (map2d_lib.with_channels(init_map2d(cfg), jnp.asarray(cells)).replace(stamp=jnp.ones((96, 96), jnp.uint8))
                    for cfg in (map_cfg, MapConfig(size=96, packed_window=False)))
    assert m2.packed and not as_bytes.packed
    pool, cell = 2, map_cfg.cell_size * 2
    rejected = reject_disc(jnp.zeros((48, 48), bool), jnp.asarray([0.5, -0.3]), 0.4, cell)
    rows, cols = np.mgrid[:48, :48]
    centre_x, centre_y = (cols - 24 + 0.5) * cell, (rows - 24 + 0.5) * cell
    want = (centre_x - 0.5) ** 2 + (centre_y + 0.3) ** 2 <= 0.16
    np.testing.assert_array_equal(np.asarray(rejected), want)
    zeroed = np.asarray(zero_semantics(m2, rejected, pool).channels)
    full = np.repeat(np.repeat(want, 2, 0), 2, 1)
    assert (zeroed[full][:, map2d_lib.FIRST_CLASS:] == 0).all()
    np.testing.assert_array_equal(zeroed[full][:, :map2d_lib.FIRST_CLASS], cells[full][:, :map2d_lib.FIRST_CLASS])
    np.testing.assert_array_equal(zeroed[~full], cells[~full])
    np.testing.assert_array_equal(np.asarray(zero_semantics(as_bytes, rejected, pool).cells), zeroed)
    # Points: those in rejected cells lose their class probabilities, the others keep them.
    xyz = np.array([(0.5, -0.3, 0.4), (0.6, -0.2, 0.1), (-1.0, 1.0, 0.5), (0.5, 0.3, 0.5)], np.float32)
    cloud = _cloud(xyz, 0.9, slots=8)
    inside = np.asarray(points_in_cells(cloud, rejected, map_cfg, pool))
    np.testing.assert_array_equal(inside, [True, True, False, False, False, False, False, False])
    out = zero_points(cloud, jnp.asarray(inside))
    np.testing.assert_array_equal(np.asarray(out.probs)[inside], 0.0)
    np.testing.assert_array_equal(np.asarray(out.probs)[~inside], np.asarray(cloud.probs)[~inside])
    assert np.asarray(proposal_points(out, jnp.int32(GOAL), jnp.zeros(2), 5.0)).tolist()[:4] == [False, False, True, True]


def test_the_reward_table():
    """R_D: -10 rejecting the true target (within d_s by geodesic distance), +5 rejecting a
    false one, +15 success, 0 for anything else (an accepted wrong object, no decision)."""
    cases = [  # (rejected, success, geodesic distance to the goal, R_D)
        (True, False, 0.6, -10.0), (True, False, 0.999, -10.0), (True, False, 1.0, 5.0), (True, False, 4.0, 5.0),
        (True, False, np.inf, 5.0), (False, True, 0.4, 15.0), (False, False, 3.0, 0.0), (False, False, 0.5, 0.0)]
    rejected, success, distance, want = (np.array(c) for c in zip(*cases))
    got = jax.vmap(decision_reward)(jnp.asarray(rejected), jnp.asarray(success), jnp.asarray(distance, jnp.float32))
    np.testing.assert_array_equal(np.asarray(got), want)
    with pytest.raises(ValueError, match="DiscriminatorConfig.min_agree=9: must be at most neighbours=8"):
        DiscriminatorConfig(min_agree=9)
    with pytest.raises(ValueError, match="DiscriminatorConfig.eta_low=1.0: must be a number in"):
        DiscriminatorConfig(eta_low=1.0)


def _arrival(p_goal):
    """An agent at the origin facing +x, a mapped chair 0.3 m ahead (the local policy's STOP
    spot) and its 9 M3D points with goal probability ``p_goal``."""
    map_cfg = MapConfig(size=96)
    m2 = init_map2d(map_cfg)
    cells = np.zeros((96, 96, map_cfg.num_channels), np.uint8)
    cells[28:68, 28:68, map2d_lib.EXPLORED] = 255
    i, j = map2d_lib.to_cell(np.array([0.35, 0.0]), map_cfg)
    cells[int(i) - 1:int(i) + 1, int(j):int(j) + 2, map2d_lib.FIRST_CLASS + GOAL] = 255
    cells[int(i) - 1:int(i) + 1, int(j):int(j) + 2, map2d_lib.OBSTACLE] = 255
    m2 = map2d_lib.with_channels(m2, jnp.asarray(cells)).replace(stamp=jnp.ones((96, 96), jnp.uint8))
    xyz = [(0.35 + 0.03 * a, 0.03 * b, 0.5) for a in (-1, 0, 1) for b in (-1, 0, 1)]
    cloud = _cloud(np.array(xyz, np.float32), p_goal, slots=32)
    return {"pose": jnp.zeros(3), "goal": jnp.int32(GOAL), "map2d": m2, "cloud": cloud, "steps": jnp.int32(3)}


def test_the_ecl_agent_never_stops_on_a_rejected_proposal():
    from ecl_jax.discriminator.agent import make_ecl_agent

    env = types.SimpleNamespace(map_cfg=MapConfig(size=96), cloud_cfg=CloudConfig(points_per_frame=2, window=16),
                                unwrapped=types.SimpleNamespace(config=EnvConfig()))
    agent = make_ecl_agent(env, DiscriminatorConfig(), ModularConfig(**PAPER_RULES), level=4)
    act = jax.jit(agent.act)
    carry = agent.init(jax.random.PRNGKey(0))
    assert not bool(carry.discrimination.arrived)
    accepted, action = act(carry, _arrival(0.9), jax.random.PRNGKey(1))
    assert int(action) == motion.STOP                   # confirmed at eta_4 = 0.64: STOP
    etas = 0.5 + np.arange(14) * 0.5 / 14
    seen = accepted.discrimination                       # what the carry records of the decision
    assert bool(seen.arrived) and bool(seen.accepted) and not bool(seen.rejected) and int(seen.level) == 4
    np.testing.assert_allclose(float(seen.eta), 0.5 + 4 * 0.5 / 14, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(seen.accepts), etas < 0.9)
    weak = _arrival(0.6)                                 # the goal class leads, but below eta_4 everywhere
    for step in range(4):
        carry, action = act(carry, weak, jax.random.PRNGKey(step))
        assert int(action) != motion.STOP
        if step == 0:
            seen = carry.discrimination
            assert bool(seen.arrived) and bool(seen.rejected) and not bool(seen.accepted)
            np.testing.assert_array_equal(np.asarray(seen.accepts), etas < 0.6)
    assert int(carry.rejections) == 1                    # rejected once; its cells no longer lure the agent
    assert not bool(carry.discrimination.arrived)        # and no proposal is due on the later steps
    assert bool(carry.inner.rejected.any())
    # Accepted at a lower level on the same points; and without Recog-3D every arrival is accepted.
    low = make_ecl_agent(env, DiscriminatorConfig(), ModularConfig(**PAPER_RULES), level=0)
    assert int(jax.jit(low.act)(low.init(jax.random.PRNGKey(0)), weak, jax.random.PRNGKey(1))[1]) == motion.STOP


DEMO = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "demo")


def test_the_demo_checkpoint_plays_an_episode():
    """`make demo`'s checkpoints (the threshold policy in demo/ecl_objectnav, the explorer in
    demo/ecl_explorer) load into the ecl agent, which plays 8 steps in test_env's room on the
    CPU: its explorer plans, every action is one of the four, the GRU states stay finite."""
    from test_env import CFG, tiny_room

    import ecl_jax.discriminator.agent  # noqa: F401  (registers ecl)
    from ecl_jax.agents import get_agent
    from ecl_jax.mapping import MappingWrapper
    from ecl_jax.perception.segmenter import make_segmenter
    from ecl_jax.scenes.classes import goal_index
    from ecl_jax.scenes.pool import make_pool
    from ecl_jax.sim.env import ObjectNavEnv
    from ecl_jax.sim.episodes import EpisodeSet
    from ecl_jax.sim.evaluate import agent_view

    pool = make_pool([tiny_room()], CFG)
    episodes = EpisodeSet(scene=jnp.zeros(1, jnp.int32), start=jnp.asarray([[0.6, 1.5, 0.0]], jnp.float32),
                          goal=jnp.full(1, goal_index("bed"), jnp.int32), optimal_length=jnp.ones(1, jnp.float32),
                          pool_fingerprint=pool.fingerprint)
    env = MappingWrapper(ObjectNavEnv(pool, episodes, EnvConfig(height=8, width=8, max_steps=8)),
                         make_segmenter("oracle"), MapConfig(size=192))
    agent = get_agent("ecl", env, checkpoint=os.path.join(DEMO, "ecl_objectnav"),
                      explorer=os.path.join(DEMO, "ecl_explorer"))
    assert agent.settings["update"] == 15 and agent.settings["explorer"] and agent.plan_every == 20
    # Other rules for the local policy at evaluation: fbe_paper's, or a clear error.
    paper = get_agent("ecl", env, checkpoint=os.path.join(DEMO, "ecl_objectnav"),
                      explorer=os.path.join(DEMO, "ecl_explorer"), rules="fbe_paper")
    assert {k: v for k, v in paper.settings.items() if k.startswith("rules.")} == {
        f"rules.{k}": v for k, v in dataclasses.asdict(ModularConfig(**PAPER_RULES)).items()}
    assert agent.settings["rules.verify_goal_pixels"] != paper.settings["rules.verify_goal_pixels"]
    with pytest.raises(ValueError, match="rules='tuned'"):
        get_agent("ecl", env, checkpoint=os.path.join(DEMO, "ecl_objectnav"), rules="tuned")
    reset, step = jax.jit(env.reset_to), jax.jit(env.step)
    plan, act = jax.jit(agent.plan), jax.jit(agent.act)
    state, carry = reset(0, jax.random.PRNGKey(0)), agent.init(jax.random.PRNGKey(1))
    goals = []
    for t in range(8):
        key = jax.random.PRNGKey(10 + t)
        if t % agent.plan_every == 0:
            carry = plan(carry, agent_view(state), key)
            goals.append(np.asarray(carry.inner.local.goal))
        carry, action = act(carry, agent_view(state), key)
        assert 0 <= int(action) < motion.NUM_ACTIONS
        assert np.isfinite(np.asarray(carry.core)).all() and np.isfinite(np.asarray(carry.inner.core)).all()
        state = step(state, action)
        if float(state.done):
            break
    cells = 192 // agent.settings["rules.pool"]                # the explorer's goals: cells of the pooled map
    assert goals and all(((0 <= g) & (g < cells)).all() for g in goals)


class _StaticWorld:
    """A stand-in for the mapping env the training env wraps: :func:`_arrival`'s map and cloud
    (the chair's 9 points 0.35 m ahead, 9 more goal-labelled points at (-1.2, 0) in M3D only)
    never change; actions move the pose (0.25 m forward, 30 deg turns, no collisions); STOP
    ends the episode, a success within 1 m of ``info['goal_xy']`` (the true goal), whose
    straight-line distance stands for the privileged geodesic one."""

    def __init__(self):
        self.map_cfg, self.cloud_cfg = MapConfig(size=96), CloudConfig(points_per_frame=2, window=16)
        self.config = EnvConfig(max_steps=40)
        self.unwrapped = self
        view = _arrival(0.9)
        far = [(-1.2 + 0.03 * a, 0.03 * b, 0.5) for a in (-1, 0, 1) for b in (-1, 0, 1)]
        near = np.asarray(view["cloud"].xyz)[:9]
        self.cloud = _cloud(np.concatenate([near, np.array(far, np.float32)]), 0.9, slots=32)
        self.map2d = view["map2d"]

    def _state(self, pose, steps, goal_xy, done, success):
        distance = jnp.linalg.norm(pose[:2] - goal_xy)
        zero = jnp.zeros((), jnp.float32)
        return State(pipeline_state=None, obs={"pose": pose, "goal": jnp.int32(GOAL)}, reward=zero,
                     done=done.astype(jnp.float32), metrics={"success": success.astype(jnp.float32),
                                                            "spl": success.astype(jnp.float32)},
                     info={"map2d": self.map2d, "cloud": self.cloud, "steps": steps, "goal_xy": goal_xy,
                           "privileged_goal_distance": distance, "truncation": zero})

    def reset(self, key):
        no = jnp.zeros((), bool)
        return self._state(jnp.zeros(3), jnp.zeros((), jnp.float32), jnp.asarray([0.35, 0.0]), no, no)

    def step(self, state, action):
        x, y, yaw = state.obs["pose"]
        forward = (action == motion.MOVE_FORWARD) * self.config.forward_step
        turn = jnp.radians(self.config.turn_angle_deg) * (jnp.float32(action == motion.TURN_LEFT) - jnp.float32(action == motion.TURN_RIGHT))
        pose = jnp.stack([x + forward * jnp.cos(yaw), y + forward * jnp.sin(yaw), yaw + turn])
        steps = state.info["steps"] + 1
        stop = action == motion.STOP
        success = stop & (jnp.linalg.norm(state.obs["pose"][:2] - state.info["goal_xy"]) < 1.0)
        return self._state(pose, steps, state.info["goal_xy"], stop | (steps >= self.config.max_steps), success)


def test_the_training_env_s_decisions_accept_and_reject():
    """The semi-MDP's decision branch: a decision comes due when the local policy would STOP at
    the chair (the mask then offers every level, else level 0 alone); accepting the true goal
    ends the episode with +15 and success; rejecting it gives -10, rejecting a wrong object
    (the true goal 3 m away) +5 and zeroes the cells within ``reject_radius`` and their points
    only, and the walk goes on (the rejection holds through the episode's first step)."""
    from ecl_jax.discriminator import DiscriminatorEnv

    cfg = DiscriminatorConfig(walk_steps=6, num_points=24)
    env = DiscriminatorEnv(_StaticWorld(), cfg, 0.99, ModularConfig(**PAPER_RULES), visual=False)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    only_first = np.arange(cfg.num_levels) == 0

    state = reset(jax.random.PRNGKey(0))
    assert float(state.obs["pending"]) == 0 and (np.asarray(state.obs["action_mask"]) == only_first).all()
    arrived = step(state, jnp.int32(0))                      # the walk's first action would STOP at the chair
    assert float(arrived.obs["pending"]) == 1 and np.asarray(arrived.obs["action_mask"]).all()
    assert float(arrived.done) == 0 and float(arrived.reward) == 0 and float(arrived.metrics["steps"]) == 0
    etas = 0.5 + np.arange(cfg.num_levels) * 0.5 / cfg.num_levels
    np.testing.assert_array_equal(np.asarray(arrived.info["accepts"]), etas < 0.9)   # the points' p_goal is 0.9
    np.testing.assert_array_equal(np.asarray(arrived.obs["levels"][:, 0]), etas < 0.9)

    accepted = step(arrived, jnp.int32(4))
    assert float(accepted.done) == 1 and float(accepted.reward) == 15.0
    assert float(accepted.metrics["success"]) == 1 and float(accepted.metrics["accepts"]) == 1
    rejected_true = step(arrived, jnp.int32(13))             # eta_13 = 0.96 > 0.9: rejected, 0.35 m from the goal
    assert float(rejected_true.reward) == -10.0 and float(rejected_true.metrics["rejects_true"]) == 1

    inner = arrived.info["inner"]
    wrong = arrived.replace(info={**arrived.info, "inner": inner.replace(info={
        **inner.info, "goal_xy": jnp.asarray([-3.0, 0.0]), "privileged_goal_distance": jnp.float32(3.0)})})
    rejected = step(wrong, jnp.int32(13))
    assert float(rejected.reward) == 5.0 and float(rejected.metrics["rejects_false"]) == 1
    assert float(rejected.done) == 0 and float(rejected.metrics["success"]) == 0
    cell = env.map_cfg.cell_size * 2
    rows, cols = np.mgrid[:48, :48]
    disc = ((cols - 24 + 0.5) * cell) ** 2 + ((rows - 24 + 0.5) * cell) ** 2 <= cfg.reject_radius ** 2
    np.testing.assert_array_equal(np.asarray(rejected.info["agent"].rejected), disc)
    # The walk went on (the rejected chair no longer lures the local policy): it walked every
    # step and has no decision due; the proposal's points are the far cluster's within reach.
    assert float(rejected.metrics["steps"]) == cfg.walk_steps and float(rejected.obs["pending"]) == 0
    assert (np.asarray(rejected.obs["action_mask"]) == only_first).all()
    pose = np.asarray(rejected.info["inner"].obs["pose"])
    far = np.linalg.norm(np.asarray(env.env.cloud.xyz)[9:18, :2] - pose[:2], axis=-1)
    got = np.asarray(rejected.obs["points"])[np.asarray(rejected.obs["points_valid"])]
    assert 0 < len(got) == np.sum(far <= cfg.region_radius)
    np.testing.assert_allclose(np.sort(np.linalg.norm(got[:, :2], axis=-1)), np.sort(far[far <= cfg.region_radius]),
                               atol=1e-5)
    for s in (arrived, accepted, rejected_true, rejected):
        assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(s.obs))
        assert np.isfinite(float(s.reward))


def test_train_objectnav_resumes_exactly(tmp_path, monkeypatch):
    """experiments/train_objectnav.py: 2 updates in one go, and the same run resumed from its
    checkpoint of update 1 to 2, end in the same checkpoint (params, optimiser, keys and actor
    state, bitwise), whose env state holds zero-size arrays (the local policy's kept plans, the
    map's counts, both off).
    The training env is the static stand-in world, so only the trainer compiles."""
    import train_objectnav
    from ecl_jax.discriminator import DiscriminatorEnv
    from ecl_jax.discriminator import train as disc_train
    from ecl_jax.rl.checkpoint import read_latest

    cfg = DiscriminatorConfig(walk_steps=4, num_points=16, max_points=16)
    env = DiscriminatorEnv(_StaticWorld(), cfg, 0.99, ModularConfig(**PAPER_RULES), visual=False)
    monkeypatch.setattr(disc_train, "build_env", lambda _: env)
    flags = ["--preset=tiny", "--config.ppo.num_envs=2", "--config.ppo.num_minibatches=1",
             "--config.ppo.num_epochs=1"]
    assert train_objectnav.main([f"--workdir={tmp_path / 'full'}", *flags]) == 0
    assert (tmp_path / "full" / "curves.png").stat().st_size > 10_000       # the launcher's curves
    # The run stopped after update 1: its checkpoint of update 1 alone (the trainer's own stop,
    # --stop-at-update, is tests/test_rl_loop.py's), resumed to 2.
    shutil.copytree(tmp_path / "full" / "checkpoints" / "1", tmp_path / "resumed" / "checkpoints" / "1")
    assert train_objectnav.main([f"--workdir={tmp_path / 'resumed'}", *flags]) == 0
    (step, _, full), (step_resumed, _, resumed) = (read_latest(tmp_path / run / "checkpoints")
                                                   for run in ("full", "resumed"))
    assert step == step_resumed == 2
    assert None in jax.tree.leaves(full, is_leaf=lambda x: x is None)      # the zero-size arrays' places
    assert jax.tree.structure(full) == jax.tree.structure(resumed)
    for x, y in zip(jax.tree.leaves(full), jax.tree.leaves(resumed)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(full["params"]))


def test_the_recog3d_table_counts_each_level():
    """experiments/analysis/recog3d_decisions.py's table from hand-made sums: 4 right and 2
    wrong arrivals; level 0 accepts all, level 1 keeps 3 right and turns away 1 wrong."""
    import recog3d_decisions

    sums = {"arrivals_right": 4, "arrivals_wrong": 2, "accepts_right": np.array([4, 3]),
            "accepts_wrong": np.array([2, 1]), "chosen_right": np.array([4, 0]), "chosen_wrong": np.array([1, 1]),
            "success": 3}
    lines = recog3d_decisions.format_table(sums, [0.5, 0.75]).splitlines()
    assert lines[0] == "4 arrivals where a STOP succeeds, 2 where it fails; 3 episodes succeeded"
    assert lines[-2] == "| 0 | 0.500 | 100.0 | 0.0 | 4 | 1 |"
    assert lines[-1] == "| 1 | 0.750 | 75.0 | 50.0 | 0 | 1 |"
    none = dict(sums, arrivals_wrong=0, accepts_wrong=np.zeros(2), chosen_wrong=np.zeros(2))
    assert recog3d_decisions.format_table(none, [0.5, 0.75]).splitlines()[-1] == "| 1 | 0.750 | 75.0 | n/a | 0 | 0 |"
