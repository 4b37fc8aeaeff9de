"""ObjectNav environment: motion, collisions, success, metrics, episodes, auto-reset."""

from __future__ import annotations

import dataclasses
import json

import chex
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from ecl_jax.agents import get_agent
from ecl_jax.scenes.classes import class_id, goal_index
from ecl_jax.scenes.config import HouseConfig
from ecl_jax.scenes.generator import generate_house
from ecl_jax.scenes.house import GeomBuilder, House, ObjectInstance, Room
from ecl_jax.scenes.mjcf import house_to_mjcf
from ecl_jax.scenes.pool import make_pool
from ecl_jax.sim import motion
from ecl_jax.sim.env import EnvConfig, ObjectNavEnv
from ecl_jax.sim.episodes import EpisodeSet, generate_episodes, load_episodes, save_episodes
from ecl_jax.sim.evaluate import evaluate
from ecl_jax.sim.metrics import PER_EPISODE_KEYS, aggregate, failure_breakdown, format_table
from ecl_jax.sim.wrappers import wrap_for_training

CFG = HouseConfig()
SMALL = EnvConfig(height=16, width=16, max_steps=40, min_visible_pixels=4)


def tiny_room() -> House:
    """A 4 m x 3 m room, walls 0.1 m, a bed against the east wall, a box pillar mid-room."""
    b = GeomBuilder()
    grey = (0.6, 0.6, 0.6, 1.0)
    b.add("plane", (3, 3, 0.5), (2, 1.5, 0), class_id("floor"), 0, grey)
    for pos, size in [((2, 0, 1.25), (2.05, 0.05, 1.25)), ((2, 3, 1.25), (2.05, 0.05, 1.25)),
                      ((0, 1.5, 1.25), (0.05, 1.55, 1.25)), ((4, 1.5, 1.25), (0.05, 1.55, 1.25))]:
        b.add("box", size, pos, class_id("wall"), 0, grey)
    b.add("box", (0.2, 0.2, 0.6), (2.0, 1.5, 0.6), class_id("cabinet"), 2, (0.2, 0.3, 0.8, 1.0))
    b.add("box", (1.0, 0.5, 0.25), (3.0, 2.4, 0.25), class_id("bed"), 1, (0.8, 0.2, 0.2, 1.0))
    b.add("box", (0.05, 0.5, 0.5), (3.95 - 0.05, 2.4, 0.6), class_id("bed"), 1, (0.7, 0.1, 0.1, 1.0))
    objects = [ObjectInstance(1, class_id("bed"), 0, 3.0, 2.4, 0.0), ObjectInstance(2, class_id("cabinet"), 0, 2.0, 1.5, 0.0)]
    return House(**b.build(), rooms=[Room(0, 0, 4, 3, "bedroom")], doors=[], objects=objects,
                 bounds=(0.0, 0.0, 4.0, 3.0), wall_height=2.5, seed=0)


@pytest.fixture(scope="module")
def room_env():
    pool = make_pool([tiny_room()], CFG)
    episodes = EpisodeSet(scene=jnp.zeros(3, jnp.int32),
                          start=jnp.asarray([[0.5, 0.5, 0.0], [3.0, 1.2, np.pi / 2], [0.5, 2.5, 0.0]], jnp.float32),
                          goal=jnp.full(3, goal_index("bed"), jnp.int32),
                          optimal_length=jnp.asarray([2.0, 0.1, 1.0], jnp.float32), pool_fingerprint=pool.fingerprint)
    env = ObjectNavEnv(pool, episodes, SMALL)
    return env


@pytest.fixture(scope="module")
def jitted(room_env):
    return jax.jit(room_env.reset_to), jax.jit(room_env.step)


def test_wall_blocks_forward_and_turns_are_30_degrees(room_env, jitted):
    reset, step = jitted
    state = reset(0)  # at (0.5, 0.5) facing +x
    state = step(state, motion.TURN_RIGHT)
    state = step(state, motion.TURN_RIGHT)
    state = step(state, motion.TURN_RIGHT)  # facing -y, 0.5 m from the south wall centre line
    np.testing.assert_allclose(float(state.pipeline_state.yaw), -np.pi / 2, atol=1e-5)
    collided = []
    for _ in range(3):
        state = step(state, motion.MOVE_FORWARD)
        collided.append(bool(state.info["collision"]))
    y = float(state.pipeline_state.xy[1])
    assert collided[-1] and y >= 0.05 + room_env.config.agent_radius - 1e-4
    assert y < 0.5 - 0.2  # it did move until contact
    for k in range(12):
        before = float(state.pipeline_state.yaw)
        state = step(state, motion.TURN_LEFT)
        delta = (float(state.pipeline_state.yaw) - before + np.pi) % (2 * np.pi) - np.pi
        np.testing.assert_allclose(delta, np.pi / 6, atol=1e-5)


def test_forward_moves_exactly_a_quarter_metre(jitted):
    reset, step = jitted
    state = reset(0)
    start = np.asarray(state.pipeline_state.xy)
    state = step(state, motion.MOVE_FORWARD)
    np.testing.assert_allclose(np.asarray(state.pipeline_state.xy) - start, [0.25, 0.0], atol=1e-5)
    assert not bool(state.info["collision"])
    np.testing.assert_allclose(float(state.metrics["path_length"]), 0.25, atol=1e-5)


def test_success_needs_stop_range_and_visibility(room_env, jitted):
    reset, step = jitted
    # Episode 1 starts 0.65 m in front of the bed (in range), facing +y, towards the bed.
    state = reset(1)
    assert float(state.info["privileged_goal_distance"]) == pytest.approx(0.0, abs=0.04)
    assert int(jnp.sum(state.obs["semantic"] == class_id("bed"))) >= SMALL.min_visible_pixels
    moved = step(state, motion.TURN_LEFT)
    assert not bool(moved.info["success"]) and float(moved.done) == 0.0  # no STOP, no success
    stopped = step(state, motion.STOP)
    assert bool(stopped.info["success"]) and float(stopped.done) == 1.0
    assert float(stopped.metrics["success"]) == 1.0 and float(stopped.metrics["dts"]) < 0.05
    # Turned away: in range but the bed is not in view.
    away = state
    for _ in range(6):
        away = step(away, motion.TURN_LEFT)
    assert int(jnp.sum(away.obs["semantic"] == class_id("bed"))) < SMALL.min_visible_pixels
    assert not bool(step(away, motion.STOP).info["success"])
    # Out of range: STOP at the start of episode 0 fails.
    far = step(reset(0), motion.STOP)
    assert not bool(far.info["success"]) and float(far.metrics["dts"]) > 1.0
    # The failure breakdown sorts the two failed STOPs as the env judged them.
    assert room_env.region_tolerance == pytest.approx(0.75 * 0.05)
    ends = [stopped, step(away, motion.STOP), far]
    per_episode = {k: np.asarray([float(s.metrics[k]) for s in ends]) for k in PER_EPISODE_KEYS}
    kinds = failure_breakdown(per_episode, np.full(3, goal_index("bed")), SMALL.max_steps,
                              room_env.region_tolerance)
    assert kinds["overall"] == {"episodes": 3, "failures": 2, "out_of_steps": 0.0,
                                "stopped_goal_not_in_view": pytest.approx(1 / 3),
                                "stopped_outside_region": pytest.approx(1 / 3)}


def test_spl_and_dts_on_a_hand_computed_trajectory(room_env, jitted):
    reset, step = jitted
    state = reset(2)  # (0.5, 2.5) facing +x; the bed's success region begins 1.0 m before x = 2.0
    for _ in range(5):
        state = step(state, motion.MOVE_FORWARD)
    assert float(state.metrics["path_length"]) == pytest.approx(1.25, abs=1e-4)
    x = float(state.pipeline_state.xy[0])
    assert x == pytest.approx(1.75, abs=1e-4)
    # Bed footprint starts at x = 2.0, so the region boundary is x = 1.0: inside now.
    final = step(state, motion.STOP)
    assert bool(final.info["success"])
    l_opt = 1.0  # from the episode set
    assert float(final.metrics["spl"]) == pytest.approx(l_opt / max(l_opt, 1.25), abs=1e-5)
    assert float(final.metrics["dts"]) < 0.05
    # A failed episode: DTS is the geodesic distance left; hand value from the start.
    start = reset(2)
    dts = float(step(start, motion.STOP).metrics["dts"])
    assert dts == pytest.approx(1.0 - 0.5 + 0.0, abs=0.06)  # from x=0.5 to the region edge x=1.0
    assert float(step(start, motion.STOP).metrics["spl"]) == 0.0


def test_motion_never_ends_inside_geometry_vs_mujoco_collisions():
    house = generate_house(4, CFG)
    pool = make_pool([house], CFG)
    footprints = motion.scene_footprints(pool.scene(0).geometry, agent_height=1.2)
    radius = 0.18
    # MuJoCo's own collision detection: the agent cylinder on free-moving slide joints.
    xml = house_to_mjcf(house).replace(
        '<joint name="agent_yaw" type="hinge" axis="0 0 1" />',
        '<joint name="agent_yaw" type="hinge" axis="0 0 1" />\n'
        f'      <geom name="agent_body" type="cylinder" size="{radius} 0.59" pos="0 0 0.61" contype="1" conaffinity="1" rgba="0 0 0 0" />')
    assert "agent_body" in xml
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    clear = jax.jit(jax.vmap(lambda p: motion.clearance(footprints, p)))
    points = np.stack([rng.uniform(house.bounds[0], house.bounds[2], 400), rng.uniform(house.bounds[1], house.bounds[3], 400)], 1)
    ours = np.asarray(clear(jnp.asarray(points, jnp.float32)))
    agent_geom = model.geom("agent_body").id
    checked_free = checked_deep = 0
    for (x, y), c in zip(points, ours):
        data.qpos[:3] = (x, y, 0.0)
        mujoco.mj_forward(model, data)
        depth = max([-data.contact[k].dist for k in range(data.ncon)
                     if agent_geom in (data.contact[k].geom1, data.contact[k].geom2)] + [0.0])
        if c >= radius:  # we call it free: MuJoCo must find no penetration
            assert depth < 2e-3, (x, y, c, depth)
            checked_free += 1
        if depth > 0.02:  # MuJoCo finds real penetration: we must block
            assert c < radius, (x, y, c, depth)
            checked_deep += 1
    assert checked_free > 50 and checked_deep > 20


def test_episodes_deterministic_and_file_checks(tmp_path):
    pool = make_pool([generate_house(s, CFG) for s in (1, 4)], CFG)
    a = generate_episodes(pool.navigation, 10, seed=3, min_start_distance=1.5, pool_fingerprint=pool.fingerprint)
    b = generate_episodes(pool.navigation, 10, seed=3, min_start_distance=1.5, pool_fingerprint=pool.fingerprint)
    chex.assert_trees_all_equal(a, b)
    assert np.all(np.asarray(a.optimal_length) >= 1.5)
    path = str(tmp_path / "val.npz")
    save_episodes(path, a)
    chex.assert_trees_all_equal(load_episodes(path, pool), a)
    other = make_pool([generate_house(7, CFG)], CFG)
    with pytest.raises(ValueError, match="made for pool"):
        load_episodes(path, other)
    with pytest.raises(ValueError, match="scene index"):
        ObjectNavEnv(other, a.replace(pool_fingerprint=other.fingerprint), SMALL)


def test_auto_reset_starts_a_fresh_episode(room_env):
    env = wrap_for_training(room_env)
    state = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), 4))
    step = jax.jit(env.step)
    first = np.asarray(state.pipeline_state.episode)
    state = step(state, jnp.zeros(4, jnp.int32))  # everyone STOPs: all done
    assert np.all(np.asarray(state.done) == 1.0)
    assert np.all(np.asarray(state.pipeline_state.steps) == 0)  # new episodes begin
    starts = np.asarray(room_env.episodes.start)[np.asarray(state.pipeline_state.episode)]
    np.testing.assert_allclose(np.asarray(state.pipeline_state.xy), starts[:, :2], atol=1e-6)
    episodes_seen = {int(e) for e in first}
    for _ in range(5):
        state = step(state, jnp.zeros(4, jnp.int32))
        episodes_seen |= {int(e) for e in np.asarray(state.pipeline_state.episode)}
    assert len(episodes_seen) == 3  # fresh draws, not a replay of the first state


def test_step_compiles_once(room_env):
    step = jax.jit(chex.assert_max_traces(room_env.step, n=1))
    state = jax.jit(room_env.reset_to)(0)
    for action in [1, 2, 1, 3, 1, 0]:
        state = step(state, jnp.asarray(action, jnp.int32))
    chex.clear_trace_counter()


def test_full_episodes_in_every_val_scene_have_no_nans():
    from ecl_jax.scenes.build import generate_split

    houses, nav, _ = generate_split("val", progress=False)
    pool = make_pool(houses, CFG, navigation=nav)
    episodes = generate_episodes(pool.navigation, 10, seed=0, pool_fingerprint=pool.fingerprint)
    assert set(np.asarray(episodes.scene).tolist()) == set(range(len(houses)))
    env = ObjectNavEnv(pool, episodes, EnvConfig(height=12, width=12, max_steps=30))
    agent = get_agent("random", env, stop_prob=0.0)
    timings, batches = {}, []
    per_episode, frames = evaluate(env, agent, np.arange(10), jax.random.PRNGKey(0), batch_size=10, record_first=True,
                                   timings=timings, on_batch=lambda played, so_far: batches.append((played, so_far)))
    # After the one batch: the episodes played so far and their metrics, as returned.
    (played, so_far), = batches
    np.testing.assert_array_equal(played, np.arange(10))
    assert so_far.keys() == per_episode.keys() and all(np.array_equal(so_far[k], per_episode[k]) for k in so_far)
    for key, values in per_episode.items():
        assert np.all(np.isfinite(values)), key
    assert np.all(per_episode["steps"] == 30)  # no STOP: every episode runs to the limit
    # Compiling is timed apart from playing; the rates are the episodes' own (10 x 30 steps).
    assert set(timings) == {"compile_s", "play_s", "episodes_per_s", "agent_steps_per_s"}
    assert timings["compile_s"] > 0 and timings["play_s"] > 0, timings
    np.testing.assert_allclose(timings["episodes_per_s"] * timings["play_s"], 10, rtol=1e-6)
    np.testing.assert_allclose(timings["agent_steps_per_s"] * timings["play_s"], 300, rtol=1e-6)
    assert np.all(per_episode["dts"] >= 0)
    assert frames["rgb"].shape == (30, 12, 12, 3) and np.isfinite(frames["depth"]).all()
    results = aggregate(per_episode, np.asarray(episodes.goal))
    assert results["overall"]["episodes"] == 10 and results["overall"]["SR"] == 0.0
    assert "overall" in format_table(results)
    failures = failure_breakdown(per_episode, np.asarray(episodes.goal), 30, env.region_tolerance)
    assert failures["overall"] == {"episodes": 10, "failures": 10, "out_of_steps": 1.0,
                                   "stopped_goal_not_in_view": 0.0, "stopped_outside_region": 0.0}


def test_failure_breakdown_on_hand_made_episodes(tmp_path, capsys):
    """Each failed episode lands in exactly one kind; with SR the shares sum to 1, overall and
    per category; the printed and collected tables carry them."""
    import results_table

    chair, bed = goal_index("chair"), goal_index("bed")
    # success at the last step | out of steps | STOP at dts 0 and at the tolerance (goal not in
    # view) | STOP just past it | STOP where the goal is unreachable (dts -1) | STOP 2 m short
    episodes = {"success": np.asarray([1, 0, 0, 0, 0, 0, 0], np.float32),
                "steps": np.asarray([10, 10, 3, 4, 5, 6, 7], np.float32),
                "dts": np.asarray([0.0, 1.5, 0.0, 0.0375, 0.04, -1.0, 2.0], np.float32)}
    episodes.update({k: np.zeros(7, np.float32) for k in PER_EPISODE_KEYS if k not in episodes})
    goal = np.asarray([chair, chair, chair, bed, bed, bed, bed])
    out = failure_breakdown(episodes, goal, max_steps=10, region_tolerance=0.0375)
    assert out["overall"] == {"episodes": 7, "failures": 6, "out_of_steps": pytest.approx(1 / 7),
                              "stopped_goal_not_in_view": pytest.approx(2 / 7),
                              "stopped_outside_region": pytest.approx(3 / 7)}
    assert out["per_category"]["chair"] == {"episodes": 3, "failures": 2, "out_of_steps": pytest.approx(1 / 3),
                                            "stopped_goal_not_in_view": pytest.approx(1 / 3),
                                            "stopped_outside_region": 0.0}
    assert out["per_category"]["bed"]["stopped_outside_region"] == pytest.approx(3 / 4)
    results = aggregate(episodes, goal)
    for name, r in [("overall", results["overall"]), *results["per_category"].items()]:
        f = out["overall"] if name == "overall" else out["per_category"][name]
        assert r["SR"] + f["out_of_steps"] + f["stopped_goal_not_in_view"] + f["stopped_outside_region"] == pytest.approx(1)
    table = format_table(results, failures=out).splitlines()
    assert all(column in table[0] for column in ("steps out %", "unseen %", "outside %")), table
    assert table[1].split()[-3:] == ["14.3", "28.6", "42.9"], table
    with pytest.raises(ValueError, match="max_steps=0"):
        failure_breakdown(episodes, goal, max_steps=0, region_tolerance=0.0375)
    with pytest.raises(ValueError, match="region_tolerance=-1"):
        failure_breakdown(episodes, goal, max_steps=10, region_tolerance=-1.0)
    # results_table.py: a run with the breakdown and the agent's settings, and runs written
    # before either was saved (an FBE run of then ran the square approach rule, no unstuck rule).
    settings = {"approach_shape": "disc", "verify_goal_pixels": 16, "verify_max_depth": 2.0,
                "spin_at_frontier": True, "squeeze_steps": 20, "redraw_unreachable": True}
    tight = {**settings, "squeeze_tight": True}
    runs = (("new", {"failures": out, "agent_settings": settings}), ("old", {}), ("fbe", {}),
            ("random_sample", {"agent_settings": settings}), ("spin", {"agent": "fbe", "agent_settings": tight}),
            ("frames", {"agent": "fbe", "agent_settings": {**tight, "verify_frames": 2}}),
            ("share", {"agent": "fbe", "agent_settings": {**tight, "verify_frames": 2, "verify_goal_share": 0.5}}),
            ("around", {"agent": "fbe", "agent_settings": {**tight, "verify_frames": 2, "verify_goal_share": 0.5,
                                                           "verify_share_margin": 0.0625}}),
            ("lead", {"agent": "fbe", "agent_settings": {**tight, "goal_must_lead": True}}),
            ("votes", {"agent": "fbe", "agent_settings": {**tight, "goal_must_lead": True, "goal_votes": 2}}),
            ("walls", {"agent": "fbe", "agent_settings": {**tight, "goal_must_lead": True, "goal_votes": 2,
                                                          "walls_bound_approach": True}}),
            ("stalls", {"agent": "random_sample", "agent_settings": {**tight, "remember_stalls": True}}))
    for name, extra in runs:
        (tmp_path / name).mkdir()
        row = {**results, "agent": name, "segmenter": "oracle", "resolution": [16, 16], "seconds": 1.0, **extra}
        (tmp_path / name / "results.json").write_text(json.dumps(row))
    assert results_table.main([str(tmp_path / name) for name, _ in runs]) == 0
    lines = capsys.readouterr().out.splitlines()
    for start in ("| new | oracle | disc | 16 px <= 2.0 m | squeeze 20 | 7 | 14.3 |", "| old | oracle | - | - | - | 7 |",
                  "| fbe | oracle | square | off | off | 7 |",
                  "| random_sample | oracle | disc | 16 px <= 2.0 m | squeeze 20, redraw | 7 |",  # spin is FBE's
                  "| fbe | oracle | disc | 16 px <= 2.0 m | spin, squeeze 20 tight | 7 |",
                  "| fbe | oracle | disc | 16 px <= 2.0 m, 2 frames | spin, squeeze 20 tight | 7 |",
                  "| fbe | oracle | disc | 16 px <= 2.0 m, 2 frames, share 0.5 | spin, squeeze 20 tight | 7 |",
                  "| fbe | oracle | disc | 16 px <= 2.0 m, 2 frames, share 0.5 around 0.0625 | spin, squeeze 20 tight | 7 |",
                  "| fbe | oracle | disc, goal leads | 16 px <= 2.0 m | spin, squeeze 20 tight | 7 |",
                  "| fbe | oracle | disc, goal leads, votes >= 2 | 16 px <= 2.0 m | spin, squeeze 20 tight | 7 |",
                  "| fbe | oracle | disc, goal leads, votes >= 2, walls bound | 16 px <= 2.0 m | spin, squeeze 20 tight | 7 |",
                  "| random_sample | oracle | disc | 16 px <= 2.0 m | squeeze 20 tight, redraw, stall marks | 7 |"):
        assert any(line.startswith(start) for line in lines), (start, lines)
    assert "| new | oracle | disc | 16 px <= 2.0 m | squeeze 20 | 14.3 | 14.3 | 28.6 | 42.9 |" in lines, lines
    assert "| old | oracle | - | - | - | 14.3 | - | - | - |" in lines, lines


def test_agents_record_every_setting_they_resolved(room_env):
    """``Agent.settings``, which eval_objectnav.py saves: the defaults included, so a saved run
    says which approach rule it used; an option an agent does not take is refused."""
    import dataclasses

    import ecl_jax.agents.modular  # noqa: F401  (registers fbe and random_sample)
    from ecl_jax.agents.modular import ModularConfig
    from ecl_jax.mapping import MappingWrapper
    from ecl_jax.perception.segmenter import make_segmenter

    mapped = MappingWrapper(room_env, make_segmenter("oracle"))
    fbe = get_agent("fbe", mapped).settings
    assert fbe == dataclasses.asdict(ModularConfig()) and fbe["approach_shape"] == "disc"
    assert fbe["verify_goal_pixels"] == 16  # the check before STOP is on by default
    square = get_agent("random_sample", mapped, approach_shape="square").settings
    assert square == {**dataclasses.asdict(ModularConfig()), "approach_shape": "square"}
    assert get_agent("random", room_env, stop_prob=0.0).settings == {"stop_prob": 0.0, "forward_prob": 0.6}
    with pytest.raises(TypeError, match="approach_shap"):
        get_agent("fbe", mapped, approach_shap="disc")


def test_trajectory_plots_mark_the_goal_objects_and_have_one_legend(room_env, tmp_path, monkeypatch):
    """trajectories.png: each episode's house with a ring on every object of its goal category
    (the bed), its path, start and end, and one legend naming those markers and the classes
    drawn."""
    import matplotlib.pyplot as plt

    from ecl_jax.sim.video import plot_trajectories

    figures = []
    monkeypatch.setattr(plt, "close", figures.append)  # keep the figure to read it back
    xy = np.asarray([[[0.5 + 0.25 * t, 0.5]] * 2 for t in range(4)], np.float32)   # (T, B, 2)
    done = np.asarray([[t == 3] * 2 for t in range(4)])
    per_episode = {"success": np.asarray([1.0, 0.0]), "spl": np.asarray([0.5, 0.0])}
    path = tmp_path / "trajectories.png"
    plot_trajectories(str(path), [tiny_room()], CFG, room_env.pool, room_env.episodes, {"xy": xy, "done": done},
                      per_episode, 2)
    assert path.stat().st_size > 5_000
    (fig,) = figures
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels[:6] == ["start", "path", "end, success", "end, failure", "goal category's objects", "navigable"]
    assert {"wall", "bed", "cabinet"} <= set(labels[6:])
    for ax in fig.axes[:2]:
        rings = [line for line in ax.lines if line.get_markeredgecolor() == "magenta"]
        assert [tuple(np.ravel(line.get_xydata())) for line in rings] == [(3.0, 2.4)]
    plt.close(fig)


def test_paper_baselines_resolve_to_the_documented_first_rules(room_env):
    """``fbe_paper`` and ``random_sample_paper``: every option the table of the first rule set
    (docs/notes/modular_agent_rules.md) lists takes its first value there; every other setting
    is today's default (the first rows' pool, window, radii and thresholds)."""
    import ast
    import dataclasses
    import os
    import re

    import ecl_jax.agents.modular  # noqa: F401  (registers the modular agents)
    from ecl_jax.agents.modular import ModularConfig
    from ecl_jax.mapping import MappingWrapper
    from ecl_jax.perception.segmenter import make_segmenter

    note = os.path.join(os.path.dirname(os.path.dirname(__file__)), "docs", "notes", "modular_agent_rules.md")
    with open(note) as f:
        text = f.read()
    table = text[text.index("## The first rule set"):]
    table = table[:table.index("\n\n", table.index("| option |"))]
    earlier = {key: ast.literal_eval(value) for key, value in re.findall(r"^\| `(\w+)` \| `([^`]+)` \|", table, re.M)}
    assert {"approach_shape", "verify_goal_pixels", "spin_at_frontier", "goal_votes", "remember_stalls"} <= set(earlier)
    mapped = MappingWrapper(room_env, make_segmenter("oracle"))
    defaults = dataclasses.asdict(ModularConfig())
    for name in ("fbe_paper", "random_sample_paper"):
        agent = get_agent(name, mapped)
        assert agent.name == name
        assert agent.settings == {**defaults, **earlier}, name
    assert get_agent("fbe_paper", mapped, window=64).settings["window"] == 64  # options still apply


def test_privileged_observations_are_the_renderer_s_and_agents_never_see_them(room_env):
    from ecl_jax.sim.env import PRIVILEGED_OBS
    from ecl_jax.sim.evaluate import agent_view

    env = ObjectNavEnv(room_env.pool, room_env.episodes, dataclasses.replace(SMALL, privileged_obs=True))
    state = jax.jit(env.reset_to)(1)
    obs = state.obs
    assert set(PRIVILEGED_OBS) <= set(obs) and set(obs) == set(env.observation_size)
    x, y, yaw = 3.0, 1.2, np.pi / 2  # episode 1's start, facing the bed
    np.testing.assert_allclose(np.asarray(obs["world_pose"]), [x, y, yaw], atol=1e-6)
    u = (1.0 - 2.0 * (np.arange(SMALL.width) + 0.5) / SMALL.width) * np.tan(np.radians(SMALL.hfov_deg) / 2)
    np.testing.assert_allclose(np.asarray(obs["ray_yaw"]), yaw + np.arctan(u), atol=1e-5)
    instance = np.asarray(obs["instance"])
    np.testing.assert_array_equal(instance > 0, np.isin(np.asarray(obs["semantic"]), [class_id("bed"), class_id("cabinet")]))
    assert set(np.unique(instance)) <= {0, 1, 2} and int(obs["scene"]) == 0
    assert not set(PRIVILEGED_OBS) & set(agent_view(state))
    assert not set(PRIVILEGED_OBS) & set(room_env.observation_size)  # off by default


def test_episodes_start_with_headings_the_map_holds(room_env):
    """``max_reach``: every start's heading keeps the 4 m x 3 m room within 3.2 m along both axes
    of the start frame (``required_size``, which checks the agents' maps, agrees); without it the
    draws are the earlier ones, some of which reach farther."""
    from ecl_jax.mapping.config import MapConfig
    from ecl_jax.mapping.map2d import required_size
    from ecl_jax.sim.episodes import start_reach

    nav = room_env.pool.navigation
    free = generate_episodes(nav, 64, seed=2, min_start_distance=0.5)
    held = generate_episodes(nav, 64, seed=2, min_start_distance=0.5, max_reach=3.2)
    bounds = np.asarray(nav.bounds)[np.asarray(held.scene)]
    assert np.all(start_reach(bounds, np.asarray(held.start)) <= 3.2)
    assert np.any(start_reach(bounds, np.asarray(free.start)) > 3.2)
    need = required_size(np.asarray(nav.bounds), np.asarray(held.start), np.asarray(held.scene), MapConfig())
    assert need <= 2 * (round(3.2 / 0.05) + 1)  # cells of 5 cm: 3.2 m each side of the start
    np.testing.assert_array_equal(np.asarray(free.start),
                                  np.asarray(generate_episodes(nav, 64, seed=2, min_start_distance=0.5).start))


def test_episode_statistics_on_a_hand_measured_room():
    """Starts in the tiny room: shortest path is the episode's l_opt; the straight line is the
    distance to the nearest cell of the bed's success region, measured here by brute force."""
    from ecl_jax.scenes.navigation import navigation_ground_truth
    from ecl_jax.sim.episodes import episode_statistics

    house = tiny_room()
    pool = make_pool([house], CFG)
    episodes = generate_episodes(pool.navigation, 12, seed=1, min_start_distance=0.5, pool_fingerprint=pool.fingerprint)
    stats = episode_statistics(episodes, pool.navigation, [house], CFG)
    nav = navigation_ground_truth(house, CFG)
    region = np.argwhere(nav["navigable"] & (nav["goal_distance"][goal_index("bed")] == 0))
    centers = nav["grid_origin"] + (region[:, ::-1] + 0.5) * CFG.cell_size
    start = np.asarray(episodes.start)[:, :2]
    cells = nav["grid_origin"] + (np.floor((start - nav["grid_origin"]) / CFG.cell_size) + 0.5) * CFG.cell_size
    brute = np.min(np.linalg.norm(cells[:, None] - centers[None], axis=-1), axis=1)
    np.testing.assert_allclose(stats["straight_line"], brute, atol=1e-6)
    np.testing.assert_allclose(stats["shortest_path"], np.asarray(episodes.optimal_length))
    assert np.all(stats["ratio"] >= 1.0 - 0.05) and not stats["other_room"].any()  # one room: the bed's
    s = stats["summary"]
    assert s["shortest_path_median"] == pytest.approx(np.median(stats["shortest_path"]))
    assert s["other_room_share"] == 0.0


def test_invalid_action_raises_at_the_boundary(room_env):
    from ecl_jax.agents.registry import Agent

    bad = Agent("bad", lambda key: (), lambda carry, obs, key: (carry, jnp.asarray(7, jnp.int32)))
    with pytest.raises(ValueError, match="outside 0..3"):
        evaluate(room_env, bad, np.arange(2), jax.random.PRNGKey(0), batch_size=2)
    with pytest.raises(ValueError, match="episode index"):
        room_env.reset_to(99)


def test_a_rollout_tally_sums_over_the_steps_each_episode_plays(room_env):
    """make_rollout's ``tally``: the agent STOPs on its 4th step, so each of the 3 episodes
    plays 4 steps; the carry after each act counts 1, 2, 3, 4 (a sum of 10), and finished
    episodes add nothing while the loop runs on."""
    from ecl_jax.agents.registry import Agent
    from ecl_jax.sim.evaluate import make_rollout

    counter = Agent("counter", lambda key: jnp.zeros((), jnp.int32),
                    lambda t, obs, key: (t + 1, jnp.where(t >= 3, motion.STOP, motion.TURN_LEFT).astype(jnp.int32)))
    tally = lambda state, carry, live: {"live": live.sum(dtype=jnp.int32), "carry": jnp.where(live, carry, 0).sum()}
    final, _, out = make_rollout(room_env, counter, 8, tally=tally)(jnp.arange(3), jax.random.PRNGKey(0))
    np.testing.assert_array_equal(final["steps"], [4, 4, 4])
    assert {k: int(v) for k, v in out["tally"].items()} == {"live": 12, "carry": 30}


def test_bad_env_config_raises():
    with pytest.raises(ValueError, match="forward_step"):
        EnvConfig(forward_step=-1.0)
    with pytest.raises(ValueError, match="collision_substeps"):
        EnvConfig(collision_substeps=1)
    with pytest.raises(ValueError, match="height"):
        EnvConfig(height=0)


def test_the_papers_640x480_resolution_works(room_env):
    env = ObjectNavEnv(room_env.pool, room_env.episodes, EnvConfig(height=480, width=640, max_steps=5))
    state = jax.jit(env.reset_to)(1)
    state = jax.jit(env.step)(state, jnp.asarray(motion.TURN_LEFT))
    assert state.obs["rgb"].shape == (480, 640, 3) and state.obs["depth"].shape == (480, 640, 1)
    assert int(jnp.sum(state.obs["semantic"] == class_id("bed"))) > 1000
    assert np.isfinite(np.asarray(state.obs["depth"])).all()


def test_eval_agent_options_parse_as_literals_or_strings():
    import argparse

    import eval_objectnav

    assert eval_objectnav.parse_option("approach_shape=disc") == ("approach_shape", "disc")
    assert eval_objectnav.parse_option("approach_radius=0.5") == ("approach_radius", 0.5)
    assert eval_objectnav.parse_option("collision_memory=False") == ("collision_memory", False)
    with pytest.raises(argparse.ArgumentTypeError, match="expected KEY=VALUE"):
        eval_objectnav.parse_option("disc")
    assert eval_objectnav.parse_ids("50,85,320") == [50, 85, 320]
    for bad, why in (("50,x", "comma-separated episode indices"), ("3,3", "distinct"), ("-1", "non-negative")):
        with pytest.raises(argparse.ArgumentTypeError, match=why):
            eval_objectnav.parse_ids(bad)
