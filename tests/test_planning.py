"""Geodesic distance, frontiers, the explorer's selection rules and the local policy."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import skfmm
from scipy import ndimage

from ecl_jax.planning.frontiers import Frontiers, box_sum, cluster_frontiers, disc_any, frontier_cells, select_goals
from ecl_jax.geodesic import geodesic_distance
from ecl_jax.planning.local_policy import LocalPolicyConfig, mark_collision, steer
from ecl_jax.sim import motion

CELL = 0.05


def test_geodesic_matches_scikit_fmm_around_obstacles():
    free = np.ones((160, 200), bool)
    free[40:50, 20:150] = False
    free[90:160, 100:110] = False
    yy, xx = np.mgrid[:160, :200]
    free[(yy - 120) ** 2 + (xx - 50) ** 2 < 15**2] = False
    source = np.zeros_like(free)
    source[10:13, 10:13] = True
    ours = np.asarray(geodesic_distance(jnp.asarray(free), jnp.asarray(source), cell_size=CELL))
    phi = np.where(source, -1.0, 1.0)
    ref = np.ma.filled(skfmm.distance(np.ma.MaskedArray(phi, ~free), dx=CELL), np.inf) + CELL / 2
    clearance = ndimage.distance_transform_edt(free) * CELL
    away = np.isfinite(ref) & (clearance > 0.25) & (ref > 1.0)
    rel = np.abs(ours[away] - ref[away]) / ref[away]
    assert away.sum() > 10_000
    assert rel.max() < 0.05, rel.max()
    assert np.all(np.isinf(ours[~free]))


def test_geodesic_unreachable_is_inf_and_batches():
    free = np.ones((40, 40), bool)
    free[:, 20] = False
    source = np.zeros_like(free)
    source[5, 5] = True
    batch = jnp.stack([jnp.asarray(free), jnp.ones((40, 40), bool)])
    out = np.asarray(jax.vmap(lambda f: geodesic_distance(f, jnp.asarray(source), CELL))(batch))
    assert np.all(np.isinf(out[0][:, 21:])) and np.all(np.isfinite(out[1]))
    np.testing.assert_allclose(out[1][5, 35], 30 * CELL, rtol=1e-5)  # straight line along a row


def hand_map():
    """A 64x64 map: explored square [8, 40)^2 with an obstacle bar; everything else unexplored."""
    explored = np.zeros((64, 64), bool)
    explored[8:40, 8:40] = True
    obstacle = np.zeros_like(explored)
    obstacle[20:22, 8:30] = True
    free = explored & ~obstacle
    return free, explored


def test_frontier_cells_on_a_hand_drawn_map():
    free, explored = hand_map()
    got = np.asarray(frontier_cells(jnp.asarray(free), jnp.asarray(explored)))
    expect = np.zeros_like(free)
    for i in range(64):
        for j in range(64):
            if free[i, j]:
                nbrs = [(i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1)]
                expect[i, j] = any(0 <= a < 64 and 0 <= b < 64 and not explored[a, b] for a, b in nbrs)
    np.testing.assert_array_equal(got, expect)
    assert got[8, 20] and got[39, 39] and not got[25, 25]


def test_box_sum_equals_brute_force():
    """Small boxes (shifted adds) and large ones (prefix sums), clipped at the edges."""
    mask = np.random.default_rng(0).uniform(size=(20, 24)) < 0.3
    for radius in (2, 9):
        got = np.asarray(box_sum(jnp.asarray(mask), radius))
        pad = np.pad(mask, radius)
        side = 2 * radius + 1
        ref = np.array([[pad[i:i + side, j:j + side].sum() for j in range(24)] for i in range(20)])
        np.testing.assert_array_equal(got, ref, err_msg=f"radius {radius}")


def test_disc_any_equals_brute_force_and_is_rounder_than_the_box():
    mask = np.random.default_rng(1).uniform(size=(20, 24)) < 0.05
    mask[0, 0] = mask[19, 23] = True                                      # reach past the edges
    ii, jj = np.mgrid[:20, :24]
    for radius in (0, 1, 3, 7):
        got = np.asarray(disc_any(jnp.asarray(mask), radius))
        ref = np.zeros_like(mask)
        for i, j in zip(*np.nonzero(mask)):
            ref |= (ii - i) ** 2 + (jj - j) ** 2 <= radius ** 2
        np.testing.assert_array_equal(got, ref, err_msg=f"radius {radius}")
    one = np.zeros((15, 15), bool)
    one[7, 7] = True
    disc, box = np.asarray(disc_any(jnp.asarray(one), 7)), np.asarray(box_sum(jnp.asarray(one), 7)) > 0
    assert box.all() and disc[7, 0] and disc[0, 7] and not disc[0, 0] and not disc[2, 2] and disc[2, 3]


def test_modular_config_checks_the_approach_shape():
    from ecl_jax.agents.modular import ModularConfig

    assert ModularConfig().approach_shape == "disc"
    assert ModularConfig(approach_shape="square").approach_shape == "square"
    with pytest.raises(ValueError, match="approach_shape='circle': must be 'square' or 'disc'"):
        ModularConfig(approach_shape="circle")


def test_modular_config_names_the_field_of_any_value_of_the_wrong_type():
    """A string (a flag left unparsed), a bool for a number and a number for a bool are each a
    ``ValueError`` naming the field, never a ``TypeError`` from a comparison."""
    import dataclasses

    from ecl_jax.agents.modular import ModularConfig

    for field in dataclasses.fields(ModularConfig):
        default = getattr(ModularConfig(), field.name)
        for value in ("2", 1 if isinstance(default, bool) else True):
            with pytest.raises(ValueError, match=f"ModularConfig.{field.name}={value!r}: "):
                ModularConfig(**{field.name: value})
        assert getattr(ModularConfig(**{field.name: default}), field.name) == default
    assert ModularConfig(verify_max_depth=2).verify_max_depth == 2  # an integer is a number of metres too


def _agent_world(patches, unexplored=(), obstacles=()):
    """A small map (8 m square, explored but for the ``unexplored`` (x0, x1, y0, y1) m patches,
    free but for the ``obstacles`` patches) whose goal-category channel holds the given
    patches, and an env stand-in for the agent's factory."""
    from types import SimpleNamespace

    from ecl_jax.mapping import MapConfig, init_map2d
    from ecl_jax.mapping import map2d as map2d_lib
    from ecl_jax.sim.env import EnvConfig

    cfg = MapConfig(size=160)
    cells = np.zeros((cfg.size, cfg.size, cfg.num_channels), np.uint8)
    cells[..., map2d_lib.EXPLORED] = 255
    def cells_of(x0, x1, y0, y1):
        return (slice(int(round(y0 / cfg.cell_size)) + cfg.size // 2, int(round(y1 / cfg.cell_size)) + cfg.size // 2),
                slice(int(round(x0 / cfg.cell_size)) + cfg.size // 2, int(round(x1 / cfg.cell_size)) + cfg.size // 2))

    for patch in patches:
        cells[cells_of(*patch) + (map2d_lib.FIRST_CLASS + 0,)] = 255  # goal category 0
    for patch in unexplored:
        cells[cells_of(*patch) + (map2d_lib.EXPLORED,)] = 0
    for patch in obstacles:
        cells[cells_of(*patch) + (map2d_lib.OBSTACLE,)] = 255
    m2 = init_map2d(cfg)
    m2 = map2d_lib.with_channels(m2, jnp.asarray(cells)).replace(stamp=jnp.full(m2.stamp.shape, m2.epoch, jnp.uint8))
    env = SimpleNamespace(map_cfg=cfg, unwrapped=SimpleNamespace(config=EnvConfig()))
    return env, m2


def _hand_map_rules(**options):
    """The modular agents' rules for a hand-built map: no goal votes (``goal_votes=0``), as no
    frames built the map's goal cells; ``options`` as :class:`ModularConfig`'s."""
    from ecl_jax.agents.modular import ModularConfig

    return ModularConfig(goal_votes=0, **options)


def _agent_obs(m2, pose=(0.0, 0.0, 0.0), steps=1, goal_pixels=0, goal_depth=0.8):
    """What a modular agent reads for goal category 0: the map ``m2``, the pose (x, y, yaw)
    and a 16 x 16 frame whose first ``goal_pixels`` pixels show the goal at ``goal_depth`` m,
    the rest background at 1.5 m."""
    from ecl_jax.perception.segmenter import BACKGROUND

    shows_goal = jnp.arange(256) < goal_pixels
    return {"map2d": m2, "pose": jnp.asarray(pose, jnp.float32), "steps": jnp.asarray(steps, jnp.int32),
            "goal": jnp.asarray(0, jnp.int32),
            "labels": jnp.where(shows_goal, 0, BACKGROUND).astype(jnp.uint8).reshape(16, 16),
            "depth": jnp.where(shows_goal, goal_depth, 1.5).reshape(16, 16, 1)}


def test_goal_must_lead_skips_goal_cells_another_class_holds_more_strongly():
    """A goal patch 0.6 m ahead that another class holds with a larger probability (a chair seen
    near, once labelled couch from afar) is a goal with ``goal_must_lead=False`` and not with the option (the
    default): the agent STOPs facing it without the
    option, and turns toward the goal 2 m behind with it. A tie keeps the cell a goal."""
    from ecl_jax.agents.modular import ModularConfig, make_modular_agent
    from ecl_jax.mapping import map2d as map2d_lib

    near, far = (0.5, 0.7, -0.1, 0.1), (-2.2, -2.0, -0.1, 0.1)
    env, m2 = _agent_world([near, far])
    cells = np.asarray(m2.channels).copy()
    held = cells[..., map2d_lib.FIRST_CLASS] > 0
    held[:, : cells.shape[1] // 2] = False            # the near patch only (x > 0)
    key = jax.random.PRNGKey(0)
    for other, lead_action in ((230, "turn"), (200, "stop")):
        cells[..., map2d_lib.FIRST_CLASS] = np.where(held, 200, cells[..., map2d_lib.FIRST_CLASS])
        cells[..., map2d_lib.FIRST_CLASS + 1] = np.where(held, other, 0)
        world = map2d_lib.with_channels(m2, jnp.asarray(cells))
        for lead in (False, True):
            agent = make_modular_agent(env, "fbe", _hand_map_rules(verify_goal_pixels=0, goal_must_lead=lead))
            _, action = agent.act(agent.init(key), _agent_obs(world), key)
            want = lead_action if lead else "stop"
            assert (int(action) == motion.STOP) == (want == "stop"), (other, lead, int(action))
            if want == "turn":
                assert int(action) in (motion.TURN_LEFT, motion.TURN_RIGHT)
    assert ModularConfig().goal_must_lead is True
    with pytest.raises(ValueError, match="ModularConfig.goal_must_lead=1: must be True or False"):
        ModularConfig(goal_must_lead=1)


def test_walls_bound_the_approach_to_a_goal_but_furniture_does_not():
    """A goal 0.55 m ahead behind a wall (an obstacle no object class claims): with
    ``walls_bound_approach=False`` the agent's own cell is within
    the approach radius, so it STOPs facing the wall; with the option (the default) the
    approach cells are the ones on the goal's side, and the agent sets off around the wall. The
    same obstacle claimed by an object class (a cabinet under a tv) does not bound it."""
    from ecl_jax.agents.modular import ModularConfig, make_modular_agent
    from ecl_jax.mapping import map2d as map2d_lib

    goal, wall = (0.5, 0.6, -0.1, 0.1), (0.3, 0.4, -1.5, 1.5)
    env, m2 = _agent_world([goal], obstacles=[wall])
    cells = np.asarray(m2.channels).copy()
    claimed = cells.copy()
    claimed[..., map2d_lib.FIRST_CLASS + 1] = np.where(cells[..., map2d_lib.OBSTACLE] > 0, 255, 0)  # a cabinet
    key = jax.random.PRNGKey(0)
    for world, bounded_action in ((cells, "go"), (claimed, "stop")):
        obs = _agent_obs(map2d_lib.with_channels(m2, jnp.asarray(world)))
        for bound in (False, True):
            agent = make_modular_agent(env, "fbe", _hand_map_rules(verify_goal_pixels=0, walls_bound_approach=bound))
            _, action = agent.act(agent.init(key), obs, key)
            want = bounded_action if bound else "stop"
            assert (int(action) == motion.STOP) == (want == "stop"), (bounded_action, bound, int(action))
    assert ModularConfig().walls_bound_approach is True
    with pytest.raises(ValueError, match="ModularConfig.walls_bound_approach=0: must be True or False"):
        ModularConfig(walls_bound_approach=0)


def test_reach_through_open_cells_equals_a_breadth_first_search():
    from collections import deque

    from ecl_jax.agents.modular import _reach_through_open

    rng = np.random.default_rng(0)
    for trial in range(4):
        target = rng.random((24, 24)) < 0.01
        open_cells = rng.random((24, 24)) < 0.7
        steps = 3 + trial
        got = np.asarray(jax.jit(_reach_through_open, static_argnums=2)(target, open_cells, steps))
        hops = np.full(target.shape, np.inf)
        queue = deque(zip(*np.nonzero(target)))
        hops[target] = 0
        while queue:
            i, j = queue.popleft()
            for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                a, b = i + di, j + dj
                if 0 <= a < 24 and 0 <= b < 24 and open_cells[a, b] and hops[a, b] > hops[i, j] + 1:
                    hops[a, b] = hops[i, j] + 1
                    queue.append((a, b))
        np.testing.assert_array_equal(got, hops <= steps)


def test_goal_votes_count_the_frames_that_label_a_cell_the_goal_against_those_that_label_it_another_class():
    """With ``goal_votes=2`` (the default) a mapped goal cell is a goal only once two more frames
    have labelled it the goal class than only other object classes. A frame votes once per
    pooled cell: every pixel at z-depth 0.625 m, facing +x from the origin, votes on the one
    pooled column at x = 0.6-0.7 m, in the rows of the pixel columns' y = 0.625 tan (hand-
    computed pinhole). The goal patch 0.5-0.7 m ahead: STOP after two goal frames, not after
    one; three are needed after a frame that labelled it another class; and frames whose top
    rows show the goal above another class (a tv on its cabinet, in the same cells) vote for it."""
    from types import SimpleNamespace

    import chex

    from ecl_jax.agents.modular import ModularConfig, make_modular_agent
    from ecl_jax.render import Camera

    stand_in, m2 = _agent_world([(0.5, 0.7, -0.1, 0.1)])
    camera = Camera(height=16, width=16)
    env = SimpleNamespace(map_cfg=stand_in.map_cfg, unwrapped=stand_in.unwrapped, camera=camera)
    depth = 0.625

    def frame(label, top_label=None, top_rows=4):
        labels = jnp.full((16, 16), label, jnp.uint8)
        if top_label is not None:
            labels = labels.at[:top_rows].set(top_label)
        return _agent_obs(m2) | {"labels": labels, "depth": jnp.full((16, 16, 1), depth, jnp.float32)}

    key = jax.random.PRNGKey(0)
    agent = make_modular_agent(env, "fbe", ModularConfig(verify_goal_pixels=0, goal_votes=2))
    act = jax.jit(chex.assert_max_traces(agent.act, n=1))
    carry, action = act(agent.init(key), frame(0), key)
    assert int(action) != motion.STOP                      # one vote
    cell, half = stand_in.map_cfg.cell_size, stand_in.map_cfg.size // 2
    tan = math.tan(math.radians(camera.hfov_deg) / 2)
    ys = [depth * tan * (1 - 2 * (c + 0.5) / camera.width) for c in range(camera.width)]
    want = np.zeros_like(np.asarray(carry.votes))
    for y in ys:
        want[(math.floor(y / cell) + half) // 2, (math.floor(depth / cell) + half) // 2] = 1
    np.testing.assert_array_equal(np.asarray(carry.votes), want)
    _, action = act(carry, frame(0), key)
    assert int(action) == motion.STOP                      # two votes

    carry, _ = act(agent.init(key), frame(1), key)         # another class first: -1
    for _ in range(2):
        carry, action = act(carry, frame(0), key)
        assert int(action) != motion.STOP
    _, action = act(carry, frame(0), key)
    assert int(action) == motion.STOP

    carry, action = act(agent.init(key), frame(1, top_label=0), key)   # the goal above a cabinet
    assert int(action) != motion.STOP
    np.testing.assert_array_equal(np.asarray(carry.votes), want)
    _, action = act(carry, frame(1, top_label=0), key)
    assert int(action) == motion.STOP
    assert ModularConfig().goal_votes == 2
    assert make_modular_agent(stand_in, "fbe", _hand_map_rules()).init(key).votes.shape == (0, 0)
    with pytest.raises(ValueError, match=r"ModularConfig.goal_votes=2 needs env.camera"):
        make_modular_agent(stand_in, "fbe")
    with pytest.raises(ValueError, match="ModularConfig.goal_votes=128: must be an integer in"):
        ModularConfig(goal_votes=128)


def test_check_before_stop_rejects_a_goal_the_current_frame_does_not_show():
    """Facing a mapped goal 0.5 m ahead, the agent STOPs without the check; with it, only when
    its segmentation of the current frame has enough goal pixels within ``verify_max_depth``.
    A refuted goal's cells are rejected for the episode (the agent turns and plans on; a new
    episode forgets them), and a goal 2 m behind is kept."""
    import chex

    from ecl_jax.agents.modular import ModularConfig, make_modular_agent

    near, far = (0.5, 0.7, -0.1, 0.1), (-2.2, -2.0, -0.1, 0.1)
    env, m2 = _agent_world([near, far])

    def observe(goal_pixels, steps, goal_depth=0.8):
        return _agent_obs(m2, steps=steps, goal_pixels=goal_pixels, goal_depth=goal_depth)

    key = jax.random.PRNGKey(0)
    plain = make_modular_agent(env, "fbe", _hand_map_rules(verify_goal_pixels=0))
    _, action = jax.jit(plain.act)(plain.init(key), observe(0, 0), key)
    assert int(action) == motion.STOP  # without the check the map alone decides
    assert plain.init(key).rejected.shape == (0, 0)

    checked = make_modular_agent(env, "fbe", _hand_map_rules(verify_frames=1))  # one frame decides
    assert ModularConfig().verify_goal_pixels == 16  # the check is on by default, at 16 pixels
    act = jax.jit(chex.assert_max_traces(checked.act, n=1))
    carry = checked.init(key)
    _, action = act(carry, observe(16, 0), key)
    assert int(action) == motion.STOP
    _, action = act(carry, observe(16, 0, goal_depth=1.5), key)  # beyond verify_max_depth = 1 m
    assert int(action) == motion.TURN_LEFT
    assert ModularConfig().verify_max_depth == 1.0
    deeper = make_modular_agent(env, "fbe", _hand_map_rules(verify_frames=1, verify_max_depth=2.0))
    _, action = jax.jit(deeper.act)(deeper.init(key), observe(16, 0, goal_depth=1.5), key)
    assert int(action) == motion.STOP
    carry, action = act(carry, observe(15, 0), key)
    assert int(action) == motion.TURN_LEFT
    rejected = np.asarray(carry.rejected)
    pooled = 2 * env.map_cfg.cell_size  # the agent plans on 10 cm cells
    half = env.map_cfg.size // 4
    cell = lambda x, y: (int(np.floor(y / pooled)) + half, int(np.floor(x / pooled)) + half)
    (i0, j0), (i1, j1) = cell(near[0], near[2]), cell(near[1] - 1e-3, near[3] - 1e-3)
    assert rejected[i0:i1 + 1, j0:j1 + 1].all() and rejected.sum() == (i1 - i0 + 1) * (j1 - j0 + 1)
    # Next step: the near goal stays rejected whatever the frame shows; the far one is the goal now.
    carry, action = act(carry, observe(16, 1), key)
    assert int(action) in (motion.TURN_LEFT, motion.TURN_RIGHT)  # toward the goal behind
    assert np.asarray(carry.rejected).sum() == rejected.sum()
    fresh, action = act(carry, observe(16, 0), key)  # a new episode forgets the rejections
    assert int(action) == motion.STOP and not np.asarray(fresh.rejected).any()
    chex.clear_trace_counter()
    with pytest.raises(ValueError, match="verify_goal_pixels=16 needs obs\\['labels'\\]"):
        checked.act(carry, {k: v for k, v in observe(0, 1).items() if k != "labels"}, key)
    with pytest.raises(ValueError, match="ModularConfig.verify_goal_pixels=-1: must be a non-negative integer"):
        ModularConfig(verify_goal_pixels=-1)
    with pytest.raises(ValueError, match="ModularConfig.verify_max_depth=0.0: must be positive"):
        ModularConfig(verify_max_depth=0.0)


def test_check_before_stop_over_several_frames_turns_away_and_back():
    """With ``verify_frames=2`` (the default) a confirming frame is not enough: the agent turns left, turns
    back to face the goal, and STOPs only if that frame confirms too. A refuting frame on the
    way rejects the goal and starts the count again; walking away from the goal resets it."""
    import chex

    from ecl_jax.agents.modular import ModularConfig, make_modular_agent

    near = (0.5, 0.7, -0.1, 0.1)
    env, m2 = _agent_world([near])
    key = jax.random.PRNGKey(0)
    agent = make_modular_agent(env, "fbe", _hand_map_rules())  # two frames by default
    act = jax.jit(chex.assert_max_traces(agent.act, n=1))
    turned = (0.0, 0.0, np.deg2rad(30.0))

    def observe(goal_pixels, steps, pose=(0.0, 0.0, 0.0)):
        return _agent_obs(m2, pose=pose, steps=steps, goal_pixels=goal_pixels)

    carry, action = act(agent.init(key), observe(16, 0), key)
    assert int(action) == motion.TURN_LEFT and int(carry.confirmations) == 1  # look again
    carry, action = act(carry, observe(0, 1, turned), key)  # not facing: this frame is not checked
    assert int(action) == motion.TURN_RIGHT and int(carry.confirmations) == 1
    _, action = act(carry, observe(16, 2), key)
    assert int(action) == motion.STOP
    refuted, action = act(carry, observe(15, 2), key)  # the second frame refutes: reject, count again
    assert int(action) == motion.TURN_LEFT and int(refuted.confirmations) == 0
    assert np.asarray(refuted.rejected).any()
    away, _ = act(carry, observe(16, 2, (-1.0, 0.0, 0.0)), key)  # 1.5 m from the goal: not at it
    assert int(away.confirmations) == 0
    assert ModularConfig().verify_frames == 2
    one = make_modular_agent(env, "fbe", _hand_map_rules(verify_frames=1))  # one frame decides
    _, action = jax.jit(one.act)(one.init(key), observe(16, 0), key)
    assert int(action) == motion.STOP
    for bad in (0, True, 1.5):
        with pytest.raises(ValueError, match=f"ModularConfig.verify_frames={bad!r}: must be a positive integer"):
            ModularConfig(verify_frames=bad)


def test_check_before_stop_can_ask_for_a_share_of_the_near_object_pixels():
    """``verify_goal_share`` over the whole near view (``verify_share_margin=1``): 16 goal
    pixels beside 40 pixels of another class, all 0.8 m away, are 29% of the near object pixels:
    confirmed at a share of 0.25, refuted at 0.5, and confirmed again when the other object is
    beyond ``verify_max_depth``."""
    from ecl_jax.agents.modular import ModularConfig, make_modular_agent

    env, m2 = _agent_world([(0.5, 0.7, -0.1, 0.1)])
    key = jax.random.PRNGKey(0)

    def observe(other_depth):
        obs = _agent_obs(m2, steps=0, goal_pixels=16)
        other = (jnp.arange(256) >= 16) & (jnp.arange(256) < 56)
        labels = jnp.where(other, 1, obs["labels"].reshape(-1)).astype(jnp.uint8).reshape(16, 16)
        depth = jnp.where(other, other_depth, obs["depth"].reshape(-1)).reshape(16, 16, 1)
        return {**obs, "labels": labels, "depth": depth}

    for share, other_depth, expect in ((0.25, 0.8, motion.STOP), (0.5, 0.8, motion.TURN_LEFT),
                                       (0.5, 1.5, motion.STOP), (0.0, 0.8, motion.STOP)):
        config = _hand_map_rules(verify_frames=1, verify_goal_share=share, verify_share_margin=1.0)
        agent = make_modular_agent(env, "fbe", config)
        _, action = jax.jit(agent.act)(agent.init(key), observe(other_depth), key)
        assert int(action) == expect, (share, other_depth)
    assert ModularConfig().verify_goal_share == 0.5
    for field, value in (("verify_goal_share", 1.5), ("verify_goal_share", "0.5"), ("verify_share_margin", -0.1),
                         ("verify_share_margin", True)):
        with pytest.raises(ValueError, match=f"ModularConfig.{field}={value!r}: must be a number in \\[0, 1\\]"):
            ModularConfig(**{field: value})


def test_the_share_around_the_goal_pixels_keeps_a_small_goal_and_refuses_a_blob_in_another_object():
    """The default ``verify_share_margin`` (1/16 of the frame side: 1 pixel at 16 x 16) takes
    the share over the object pixels next to the goal pixels. A 4 x 4 goal on top of a larger
    object (a tv on its cabinet: 16 goal pixels, 160 cabinet pixels) is 9% of the near view,
    refused over the whole of it, but 16 of the 22 pixels around it: confirmed. The same 4 x 4
    goal pixels inside another object (a blob of a chair taken for a couch) are 16 of 36:
    refused either way."""
    from ecl_jax.agents.modular import ModularConfig, make_modular_agent

    env, m2 = _agent_world([(0.5, 0.7, -0.1, 0.1)])
    key = jax.random.PRNGKey(0)
    rows, cols = jnp.meshgrid(jnp.arange(16), jnp.arange(16), indexing="ij")
    goal = (rows >= 2) & (rows < 6) & (cols >= 6) & (cols < 10)
    cabinet = rows >= 6
    chair = ~((rows >= 6) & (rows < 10) & (cols >= 6) & (cols < 10))
    chair_goal = ~chair

    def observe(goal_mask, other_mask):
        obs = _agent_obs(m2, steps=0)
        labels = jnp.where(goal_mask, 0, jnp.where(other_mask, 1, obs["labels"])).astype(jnp.uint8)
        return {**obs, "labels": labels, "depth": jnp.full((16, 16, 1), 0.8)}

    assert ModularConfig().verify_share_margin == 0.0625
    for margin, goal_mask, other_mask, expect in ((0.0625, goal, cabinet, motion.STOP),
                                                  (1.0, goal, cabinet, motion.TURN_LEFT),
                                                  (0.0625, chair_goal, chair, motion.TURN_LEFT),
                                                  (1.0, chair_goal, chair, motion.TURN_LEFT)):
        config = _hand_map_rules(verify_frames=1, verify_goal_share=0.5, verify_share_margin=margin)
        agent = make_modular_agent(env, "fbe", config)
        _, action = jax.jit(agent.act)(agent.init(key), observe(goal_mask, other_mask), key)
        assert int(action) == expect, (margin, int(goal_mask.sum()), int(other_mask.sum()))


def test_fbe_spins_when_it_stands_on_the_nearest_frontier():
    """Everything behind the agent unexplored (x < 0), so its own cell is a frontier: plain FBE
    turns toward the frontier line beside it (and would turn back and forth there); with
    ``spin_at_frontier`` it turns left to look, at every heading. A frontier 2 m ahead, or a
    goal in reach, is handled alike with and without the option."""
    import chex

    from ecl_jax.agents.modular import ModularConfig, make_modular_agent

    key = jax.random.PRNGKey(0)
    behind = [(-4.0, 0.0, -4.0, 4.0)]
    env, m2 = _agent_world([], unexplored=behind)
    plain = make_modular_agent(env, "fbe", _hand_map_rules(spin_at_frontier=False))
    spin = make_modular_agent(env, "fbe", _hand_map_rules())  # spins by default
    assert ModularConfig().spin_at_frontier is True
    act_plain = jax.jit(plain.act)
    act_spin = jax.jit(chex.assert_max_traces(spin.act, n=1))

    def observe(m2, yaw, goal_pixels=0):
        return _agent_obs(m2, pose=(0.0, 0.0, yaw), goal_pixels=goal_pixels)

    _, action = act_plain(plain.init(key), observe(m2, -np.pi / 3), key)
    assert int(action) == motion.TURN_RIGHT  # toward the frontier line at -90 degrees
    for yaw in np.deg2rad(np.arange(-180, 180, 30)):
        _, action = act_spin(spin.init(key), observe(m2, yaw), key)
        assert int(action) == motion.TURN_LEFT, np.rad2deg(yaw)
    _, far = _agent_world([], unexplored=[(2.0, 4.0, -4.0, 4.0)])
    for act, agent in ((act_plain, plain), (act_spin, spin)):
        _, action = act(agent.init(key), observe(far, 0.0), key)
        assert int(action) == motion.MOVE_FORWARD
    _, goal_ahead = _agent_world([(0.5, 0.7, -0.1, 0.1)], unexplored=behind)
    carry, action = act_spin(spin.init(key), observe(goal_ahead, 0.0, goal_pixels=16), key)
    assert int(carry.confirmations) == 1  # the check before STOP took the step (and looks again), not the spin
    with pytest.raises(ValueError, match="ModularConfig.spin_at_frontier=1: must be True or False"):
        ModularConfig(spin_at_frontier=1)


def test_squeeze_plans_through_a_gap_that_the_inflation_closes():
    """The agent in a 2 m room whose only way out is a 0.4 m gap ahead (a frontier behind it):
    inflated by 2 cells of 10 cm, the gap is shut, so its own cell has no path and it turns
    left; with ``squeeze_steps`` the next steps plan with 1 cell (collision marks not inflated)
    and it walks to the gap, until the countdown ends."""
    import chex

    from ecl_jax.agents.modular import ModularConfig, make_modular_agent

    walls = [(-1.0, 1.0, 0.8, 1.0), (-1.0, 1.0, -1.0, -0.8), (-1.0, -0.8, -1.0, 1.0),
             (0.8, 1.0, 0.2, 1.0), (0.8, 1.0, -1.0, -0.2)]  # the gap: x in [0.8, 1], |y| < 0.2
    env, m2 = _agent_world([], unexplored=[(1.0, 4.0, -4.0, 4.0)], obstacles=walls)
    obs = _agent_obs(m2)
    key = jax.random.PRNGKey(0)
    plain = make_modular_agent(env, "fbe", _hand_map_rules(squeeze_steps=0))
    squeeze = make_modular_agent(env, "fbe", _hand_map_rules(squeeze_steps=3))
    assert ModularConfig().squeeze_steps == 20
    act = jax.jit(chex.assert_max_traces(squeeze.act, n=1))
    carry, action = jax.jit(plain.act)(plain.init(key), obs, key)
    assert int(action) == motion.TURN_LEFT and int(carry.squeeze) == 0
    carry, action = act(squeeze.init(key), obs, key)
    assert int(action) == motion.TURN_LEFT and int(carry.squeeze) == 3  # cut off: squeeze from now on
    at = lambda x: _agent_obs(m2, pose=(x, 0.0, 0.0))  # each step moves (no collision)
    # Collision marks on the gap's outer rows (pooled rows 38 and 41, the gap's cells 48-49) are
    # not inflated while squeezing: rows 39-40 stay open (inflated, they would shut the gap).
    marks = carry.blocked.at[jnp.asarray([38, 41])[:, None], jnp.asarray([48, 49])[None, :]].set(True)
    _, action = act(carry.replace(blocked=marks), at(0.05), key)
    assert int(action) == motion.MOVE_FORWARD
    for x, left in ((0.05, 2), (0.1, 1), (0.15, 0)):
        carry, action = act(carry, at(x), key)
        assert int(action) == motion.MOVE_FORWARD and int(carry.squeeze) == left
    carry, action = act(carry, at(0.2), key)  # the countdown is over: cut off again, squeeze again
    assert int(action) == motion.TURN_LEFT and int(carry.squeeze) == 3
    for bad in (-1, True):
        with pytest.raises(ValueError, match=f"ModularConfig.squeeze_steps={bad}: must be a non-negative integer"):
            ModularConfig(squeeze_steps=bad)


def test_squeeze_tight_plans_without_inflation_after_a_second_stall():
    """A 0.2 m gap, which even 1-cell inflation shuts: the squeeze stalls again, and with
    ``squeeze_tight`` its countdown restarts with no inflation at all, so the agent walks to the
    gap; at the end of the countdown the next squeeze starts at 1 cell again. Without the option
    the agent keeps turning."""
    import chex

    from ecl_jax.agents.modular import ModularConfig, make_modular_agent

    walls = [(-1.0, 1.0, 0.8, 1.0), (-1.0, 1.0, -1.0, -0.8), (-1.0, -0.8, -1.0, 1.0),
             (0.8, 1.0, 0.1, 1.0), (0.8, 1.0, -1.0, -0.1)]  # the gap: x in [0.8, 1], |y| < 0.1
    env, m2 = _agent_world([], unexplored=[(1.0, 4.0, -4.0, 4.0)], obstacles=walls)
    obs = _agent_obs(m2)
    key = jax.random.PRNGKey(0)
    assert ModularConfig().squeeze_tight is True
    one_cell = make_modular_agent(env, "fbe", _hand_map_rules(squeeze_steps=3, squeeze_tight=False))
    tight = make_modular_agent(env, "fbe", _hand_map_rules(squeeze_steps=3))
    act = jax.jit(chex.assert_max_traces(tight.act, n=1))
    act_one = jax.jit(one_cell.act)
    carry, action = act(tight.init(key), obs, key)
    assert int(action) == motion.TURN_LEFT and int(carry.squeeze) == 3 and not bool(carry.tight)
    carry, action = act(carry, obs, key)  # 1 cell: still shut, so tighten
    assert int(action) == motion.TURN_LEFT and int(carry.squeeze) == 3 and bool(carry.tight)
    at = lambda x: _agent_obs(m2, pose=(x, 0.0, 0.0))
    for x, left in ((0.0, 2), (0.05, 1)):
        carry, action = act(carry, at(x), key)
        assert int(action) == motion.MOVE_FORWARD and int(carry.squeeze) == left and bool(carry.tight)
    carry, action = act(carry, at(0.1), key)
    assert int(carry.squeeze) == 0 and not bool(carry.tight)  # the countdown is over
    carry, action = act(carry, at(0.15), key)  # stalled again: a squeeze at 1 cell first
    assert int(action) == motion.TURN_LEFT and int(carry.squeeze) == 3 and not bool(carry.tight)
    carry, _ = act_one(one_cell.init(key), obs, key)
    for left in (2, 1):
        carry, action = act_one(carry, obs, key)
        assert int(action) == motion.TURN_LEFT and int(carry.squeeze) == left
    with pytest.raises(ValueError, match="ModularConfig.squeeze_tight=1: must be True or False"):
        ModularConfig(squeeze_tight=1)


def test_a_stall_closes_its_cells_to_the_full_inflation_plan_but_not_to_a_squeeze():
    """The tight squeeze test's room (a 0.2 m gap that any inflation shuts): the first step
    stalls with the full inflation and, with ``remember_stalls``, closes the cells within
    ``agent_radius`` of the agent's cell (a 5 x 5 box of 10 cm cells) to that plan for the
    episode; the stall of the squeeze that follows closes nothing more. In an open room with the
    goal 1.5 m ahead, such a box across the way (more of it to the right) makes the
    full-inflation plan turn left to go round it, while a squeeze, and an agent without the
    option, walk straight on."""
    import chex

    from ecl_jax.agents.modular import ModularConfig, make_modular_agent

    walls = [(-1.0, 1.0, 0.8, 1.0), (-1.0, 1.0, -1.0, -0.8), (-1.0, -0.8, -1.0, 1.0),
             (0.8, 1.0, 0.1, 1.0), (0.8, 1.0, -1.0, -0.1)]
    env, m2 = _agent_world([], unexplored=[(1.0, 4.0, -4.0, 4.0)], obstacles=walls)
    key = jax.random.PRNGKey(0)
    assert ModularConfig().remember_stalls is True
    agent = make_modular_agent(env, "fbe", _hand_map_rules(squeeze_steps=3))
    act = jax.jit(chex.assert_max_traces(agent.act, n=1))
    half = env.map_cfg.size // 4  # the agent's pooled cell (10 cm cells)
    box = np.zeros(agent.init(key).stalls.shape, bool)
    box[half - 2:half + 3, half - 2:half + 3] = True
    carry, action = act(agent.init(key), _agent_obs(m2), key)
    assert int(carry.squeeze) == 3 and not bool(carry.tight) and int(action) == motion.TURN_LEFT
    np.testing.assert_array_equal(np.asarray(carry.stalls), box)
    carry, action = act(carry, _agent_obs(m2), key)  # the squeeze stalls too: it tightens, marks nothing
    assert int(carry.squeeze) == 3 and bool(carry.tight)
    np.testing.assert_array_equal(np.asarray(carry.stalls), box)
    for off in (make_modular_agent(env, "fbe", _hand_map_rules(squeeze_steps=3, remember_stalls=False)),
                make_modular_agent(env, "fbe", _hand_map_rules(squeeze_steps=0))):  # no squeeze to plan past a mark
        assert jax.jit(off.act)(off.init(key), _agent_obs(m2), key)[0].stalls.shape == (0, 0)

    env, m2 = _agent_world([(1.4, 1.6, -0.2, 0.2)])  # the goal 1.5 m ahead, the room open
    agent = make_modular_agent(env, "fbe", _hand_map_rules(squeeze_steps=3))
    closed = np.zeros(box.shape, bool)
    closed[half - 10:half + 4, half + 4:half + 7] = True  # x in [0.4, 0.7] m, y in [-1, 0.4] m
    fresh = agent.init(key).replace(stalls=jnp.asarray(closed))
    act = jax.jit(agent.act)
    assert int(act(fresh, _agent_obs(m2), key)[1]) == motion.TURN_LEFT
    squeezing = fresh.replace(squeeze=jnp.asarray(2, jnp.int32))
    assert int(act(squeezing, _agent_obs(m2), key)[1]) == motion.MOVE_FORWARD
    off = make_modular_agent(env, "fbe", _hand_map_rules(squeeze_steps=3, remember_stalls=False))
    assert int(jax.jit(off.act)(off.init(key), _agent_obs(m2), key)[1]) == motion.MOVE_FORWARD
    with pytest.raises(ValueError, match="ModularConfig.remember_stalls=0: must be True or False"):
        ModularConfig(remember_stalls=0)


def test_random_sample_redraws_a_goal_it_cannot_reach():
    """Random Sample in a closed 2 m room, its goal drawn 3 m away outside: with
    ``redraw_unreachable`` the goal is redrawn at the next step and no squeeze starts; a second
    unreachable goal in a row starts one. A goal in the room keeps its age counting. Without
    the option the agent keeps the goal and squeezes at once."""
    import chex

    from ecl_jax.agents.modular import ModularConfig, make_modular_agent

    walls = [(-1.0, 1.0, 0.8, 1.0), (-1.0, 1.0, -1.0, -0.8), (-1.0, -0.8, -1.0, 1.0), (0.8, 1.0, -1.0, 1.0)]
    env, m2 = _agent_world([], obstacles=walls)
    obs = _agent_obs(m2)
    key = jax.random.PRNGKey(0)
    half = env.map_cfg.size // 4  # the agent's pooled cell (10 cm cells)
    outside, inside = jnp.asarray([half, half + 30], jnp.int32), jnp.asarray([half, half + 5], jnp.int32)
    agent = make_modular_agent(env, "random", _hand_map_rules(squeeze_steps=3, resample_every=20))
    assert ModularConfig().redraw_unreachable is True
    act = jax.jit(chex.assert_max_traces(agent.act, n=1))
    fresh = agent.init(key).replace(goal=outside, age=jnp.asarray(0, jnp.int32))
    carry, action = act(fresh, obs, key)
    assert bool(carry.unreachable) and int(carry.age) == 20 and int(carry.squeeze) == 0
    assert int(action) == motion.TURN_LEFT
    carry, _ = act(carry.replace(goal=outside, age=jnp.asarray(0, jnp.int32)), obs, key)  # again unreachable
    assert bool(carry.unreachable) and int(carry.squeeze) == 3
    carry, _ = act(fresh.replace(goal=inside), obs, key)
    assert not bool(carry.unreachable) and int(carry.age) == 1 and int(carry.squeeze) == 0
    keeps = make_modular_agent(env, "random", _hand_map_rules(squeeze_steps=3, redraw_unreachable=False))
    carry, _ = jax.jit(keeps.act)(fresh, obs, key)
    assert not bool(carry.unreachable) and int(carry.age) == 1 and int(carry.squeeze) == 3
    with pytest.raises(ValueError, match="ModularConfig.redraw_unreachable=0: must be True or False"):
        ModularConfig(redraw_unreachable=0)


def test_clustering_scores_and_selection_rules():
    free, explored = hand_map()
    source = np.zeros_like(free)
    source[30, 30] = True
    dist = geodesic_distance(jnp.asarray(free), jnp.asarray(source), CELL)
    fr = cluster_frontiers(jnp.asarray(free), jnp.asarray(explored), dist, CELL, block=8, gain_radius=0.4, alpha=0.2)
    valid = np.asarray(fr.valid)
    cells = np.asarray(fr.cell)[valid]
    fmask = np.asarray(frontier_cells(jnp.asarray(free), jnp.asarray(explored)))
    assert np.all(fmask[cells[:, 0], cells[:, 1]])
    np.testing.assert_allclose(np.asarray(fr.score)[valid],
                               np.asarray(fr.gain)[valid] - 0.2 * np.asarray(fr.distance)[valid], rtol=1e-6)
    agent = jnp.asarray([30, 30])
    # Plenty of frontiers between 0.2 m and half the farthest one's distance: the best 4 by score.
    choice = select_goals(fr, agent, free.shape, CELL, num_goals=4, d_thre=0.2)
    assert not bool(choice.global_mode) and np.all(np.asarray(choice.mask))
    d_max = np.asarray(fr.distance)[valid].max()
    ok = valid & (np.asarray(fr.distance) > 0.2) & (np.asarray(fr.distance) < d_max / 2)
    best = np.sort(np.asarray(fr.score)[ok])[::-1][:4]
    chosen = {tuple(c) for c in np.asarray(choice.cell)}
    expected = {tuple(np.asarray(fr.cell)[k]) for k in np.nonzero(ok)[0] if np.asarray(fr.score)[k] >= best[-1]}
    assert chosen <= expected
    # A threshold that leaves two: two slots valid, the rest masked (Eq. 6).
    dists = np.sort(np.asarray(fr.distance)[valid])
    d_thre = float(dists[-3] + 1e-4)
    masked = select_goals(fr, agent, free.shape, CELL, num_goals=4, d_thre=d_thre, d_max=100.0)
    assert int(np.asarray(masked.mask).sum()) == 2 and not bool(masked.global_mode)
    # None qualifies: global mode with four compass guides, all valid.
    none = select_goals(fr, agent, free.shape, CELL, num_goals=4, d_thre=50.0)
    assert bool(none.global_mode) and np.all(np.asarray(none.mask))
    guides = np.asarray(none.cell)
    assert guides[0][1] > 30 and guides[1][0] > 30 and guides[2][1] < 30 and guides[3][0] < 30


def _frontier_set(distance, score):
    """Hand-built clusters: cell (k, k), the given distances and scores, all valid."""
    n = len(distance)
    return Frontiers(cell=jnp.stack([jnp.arange(n), jnp.arange(n)], -1).astype(jnp.int32),
                     valid=jnp.ones(n, bool), distance=jnp.asarray(distance, jnp.float32),
                     gain=jnp.asarray(score, jnp.float32), score=jnp.asarray(score, jnp.float32))


def test_only_the_closer_half_of_the_frontiers_qualifies():
    # d_max is the farthest frontier's 10 m: the 6 m and 8 m ones lie beyond d_max / 2 = 5 m,
    # the 1.5 m one inside d_thre = 2 m, so of the six only the 3 m and 4.5 m ones qualify,
    # however well the others score.
    fr = _frontier_set([1.5, 3.0, 4.5, 6.0, 8.0, 10.0], [100.0, 1.0, 2.0, 50.0, 60.0, 70.0])
    choice = select_goals(fr, jnp.asarray([5, 5]), (16, 16), 1.0, num_goals=4, d_thre=2.0)
    assert not bool(choice.global_mode)
    np.testing.assert_array_equal(np.asarray(choice.mask), [True, True, False, False])
    np.testing.assert_array_equal(np.asarray(choice.cell)[:2], [[2, 2], [1, 1]])   # best score first
    np.testing.assert_array_equal(np.asarray(choice.score), [2.0, 1.0, -np.inf, -np.inf])   # masked: -inf
    # A d_max fixed at 100 m lets every frontier past d_thre in: the best four of them.
    wide = select_goals(fr, jnp.asarray([5, 5]), (16, 16), 1.0, num_goals=4, d_thre=2.0, d_max=100.0)
    np.testing.assert_array_equal(np.asarray(wide.cell)[:, 0], [5, 4, 3, 2])
    # No frontier in the closer half past d_thre: global mode, four guides at guide_distance.
    far = _frontier_set([1.0, 9.0, 10.0], [1.0, 2.0, 3.0])
    guides = select_goals(far, jnp.asarray([8, 8]), (16, 16), 1.0, num_goals=4, d_thre=2.0, guide_distance=3.0)
    assert bool(guides.global_mode) and np.all(np.asarray(guides.mask))
    np.testing.assert_array_equal(np.asarray(guides.cell), [[8, 11], [11, 8], [8, 5], [5, 8]])
    assert np.all(np.asarray(guides.score) == -np.inf)        # a compass guide is no frontier: no score


def test_guid_f_and_guid_g_switches():
    fr = _frontier_set([3.0, 4.0, 10.0], [5.0, 6.0, 7.0])
    agent = jnp.asarray([8, 8])
    # Without Guid-F the explorer only ever gets the compass guides.
    no_f = select_goals(fr, agent, (16, 16), 1.0, num_goals=4, d_thre=2.0, use_frontiers=False, guide_distance=2.0)
    assert bool(no_f.global_mode) and np.all(np.asarray(no_f.mask))
    np.testing.assert_array_equal(np.asarray(no_f.cell)[0], [8, 10])
    # Without Guid-G and no frontier qualifying: the best of all frontiers, whatever their distance.
    no_g = select_goals(fr, agent, (16, 16), 1.0, num_goals=4, d_thre=20.0, use_guides=False)
    np.testing.assert_array_equal(np.asarray(no_g.mask), [True, True, True, False])
    np.testing.assert_array_equal(np.asarray(no_g.cell)[:3, 0], [2, 1, 0])
    np.testing.assert_array_equal(np.asarray(no_g.score), [7.0, 6.0, 5.0, -np.inf])
    # ... and with no frontier at all, the agent's own cell in slot 0 and the rest masked.
    empty = fr.replace(valid=jnp.zeros(3, bool), score=jnp.full(3, -jnp.inf))
    stay = select_goals(empty, agent, (16, 16), 1.0, num_goals=4, use_guides=False)
    np.testing.assert_array_equal(np.asarray(stay.mask), [True, False, False, False])
    np.testing.assert_array_equal(np.asarray(stay.cell)[0], [8, 8])


def test_gain_counts_only_navigable_unexplored_cells():
    # A 16x16 map explored on its left half; the frontier column 7 looks at unexplored cells,
    # half of which (rows 0-7) are known obstacles' inflation, so not navigable.
    explored = np.zeros((16, 16), bool)
    explored[:, :8] = True
    free = explored.copy()
    navigable = np.ones((16, 16), bool)
    navigable[:8, 8:] = False
    source = np.zeros_like(free)
    source[8, 2] = True
    dist = geodesic_distance(jnp.asarray(free), jnp.asarray(source), 1.0)
    every = cluster_frontiers(jnp.asarray(free), jnp.asarray(explored), dist, 1.0, block=16, gain_radius=2.0)
    walkable = cluster_frontiers(jnp.asarray(free), jnp.asarray(explored), dist, 1.0, block=16, gain_radius=2.0,
                                 navigable=jnp.asarray(navigable))
    i, j = np.asarray(walkable.cell)[0]
    window = (slice(max(i - 2, 0), i + 3), slice(max(j - 2, 0), j + 3))
    assert float(every.gain[0]) == np.sum(~explored[window])
    assert float(walkable.gain[0]) == np.sum(~explored[window] & navigable[window])
    assert float(walkable.gain[0]) < float(every.gain[0])


def _simulate(free, start_rc, yaw, goal_rc, steps=200):
    """Drives the local policy with the task's motion rules on a grid world."""
    cfg = LocalPolicyConfig(cell_size=CELL)
    source = np.zeros_like(free)
    source[goal_rc] = True
    # Plan on free space shrunk by the agent radius, as the agents do.
    plan_free = ndimage.distance_transform_edt(free) * CELL > 0.18
    field = geodesic_distance(jnp.asarray(plan_free), jnp.asarray(source), CELL)
    rc = np.asarray(start_rc, np.float64) + 0.5
    step = jax.jit(lambda rc, yaw: steer(field, rc, yaw, cfg))
    visited = []
    for _ in range(steps):
        action, reached, _ = step(jnp.asarray(rc, jnp.float32), jnp.float32(yaw))
        if bool(reached):
            return rc, True, visited
        action = int(action)
        if action == motion.MOVE_FORWARD:
            nxt = rc + (0.25 / CELL) * np.array([np.sin(yaw), np.cos(yaw)])
            i, j = int(nxt[0]), int(nxt[1])
            assert free[i, j], "walked into a wall"
            rc = nxt
        elif action == motion.TURN_LEFT:
            yaw += np.pi / 6
        elif action == motion.TURN_RIGHT:
            yaw -= np.pi / 6
        visited.append(rc.copy())
    return rc, False, visited


def test_local_policy_reaches_the_goal_in_an_l_shaped_corridor():
    free = np.zeros((120, 120), bool)
    free[10:30, 10:110] = True  # corridor along +col
    free[10:110, 90:110] = True  # then along +row
    end, reached, path = _simulate(free, (20, 15), 0.0, (100, 100))
    assert reached
    assert np.linalg.norm(end - np.array([100.5, 100.5])) * CELL <= 0.3 + 1e-6
    assert len(path) < 120


def test_steer_reports_a_stall():
    """``stalled``: not reached and no heading's step lowers the distance (a pit in the field, or
    no finite value); a field that falls along +col is followed without a stall."""
    cfg = LocalPolicyConfig(cell_size=0.1)
    rows, cols = np.mgrid[0:40, 0:40] + 0.5
    agent = jnp.asarray([20.5, 20.5], jnp.float32)
    slope = jnp.asarray((40 - cols) * 0.1, jnp.float32)
    pit = jnp.asarray(np.where(np.hypot(rows - 20.5, cols - 20.5) < 1.0, 0.5, 2.0), jnp.float32)
    step = jax.jit(lambda field: steer(field, agent, jnp.float32(0.0), cfg))
    action, reached, stalled = step(slope)
    assert int(action) == motion.MOVE_FORWARD and not bool(reached) and not bool(stalled)
    for field in (pit, jnp.full((40, 40), jnp.inf)):
        action, reached, stalled = step(field)
        assert not bool(reached) and bool(stalled)
    action, reached, stalled = step(slope.at[20, 20].set(0.0))
    assert bool(reached) and not bool(stalled)


def test_steer_scores_a_heading_the_same_from_any_yaw_that_reaches_it():
    """Turns leave the yaw a multiple of 30 degrees only up to float rounding. From a cell
    corner (every episode's start), an axis-aligned heading's look-ahead points lie on a cell
    boundary, so rounding (about 1e-6 rad after a full circle of turns) must not move them to
    the next cell: here the cells left of the agent's column are walls, and 90 degrees with and
    without that drift must steer alike. Across the yaws that
    turning reaches, a turn is never answered by the opposite turn (the dither that kept an
    FBE agent turning on its start cell for 500 steps)."""
    cfg = LocalPolicyConfig(cell_size=0.1)
    rows, cols = np.mgrid[0:40, 0:40]
    field = jnp.asarray(np.where(cols >= 20, 100.0 - rows * 0.1, np.inf), jnp.float32)
    corner = jnp.asarray([20.0, 20.0], jnp.float32)
    step = jax.jit(jax.vmap(lambda yaw: steer(field, corner, yaw, cfg)[0]))
    spellings = (np.pi / 2 + np.array([-1e-6, 0.0, 1e-6])).astype(np.float32)  # the drift of 12 turns
    actions = np.asarray(step(jnp.asarray(spellings)))
    assert len(set(actions.tolist())) == 1, actions
    # The yaws an agent reaches by turning left from 0 and right from 0, in float32 as the env turns.
    turn, yaws = np.float32(np.pi / 6), []
    for sign in (1, -1):
        yaw = np.float32(0.0)
        for _ in range(24):
            yaws.append(yaw)
            yaw = np.float32(motion.wrap_angle(jnp.float32(yaw + sign * turn)))
    actions = np.asarray(step(jnp.asarray(yaws)))
    index = np.round(np.asarray(yaws) / turn).astype(int) % 12
    by_heading = {}
    for i, a in zip(index, actions):
        by_heading.setdefault(i, set()).add(int(a))
    assert all(len(a) == 1 for a in by_heading.values()), by_heading
    act = {i: a.pop() for i, a in by_heading.items()}
    for i, a in act.items():
        if a == motion.TURN_LEFT:
            assert act[(i + 1) % 12] != motion.TURN_RIGHT, act
        if a == motion.TURN_RIGHT:
            assert act[(i - 1) % 12] != motion.TURN_LEFT, act


def test_collision_marks_cells_ahead():
    blocked = jnp.zeros((40, 40), bool)
    out = np.asarray(mark_collision(blocked, jnp.asarray([20.0, 20.0]), jnp.float32(0.0), LocalPolicyConfig(cell_size=CELL)))
    rows, cols = np.nonzero(out)
    assert out.sum() > 0 and cols.min() > 20 and np.all(np.abs(rows + 0.5 - 20) < 4)


def test_bad_block_raises():
    free, explored = hand_map()
    with pytest.raises(ValueError, match="block"):
        cluster_frontiers(jnp.asarray(free), jnp.asarray(explored), jnp.zeros((64, 64)), CELL, block=10)


def test_watched_cells_are_exact_when_the_solve_stops_early():
    free = np.ones((96, 96), bool)
    free[40:42, 10:80] = False
    source = np.zeros_like(free)
    source[5, 5] = True
    watch = np.zeros_like(free)
    watch[50:56, 50:56] = True
    full = np.asarray(geodesic_distance(jnp.asarray(free), jnp.asarray(source), 0.1))
    early = np.asarray(geodesic_distance(jnp.asarray(free), jnp.asarray(source), 0.1, watch=jnp.asarray(watch)))
    np.testing.assert_allclose(early[watch], full[watch], atol=1e-5)
    assert np.all(early >= full - 1e-5)  # never below the solution elsewhere (an upper bound)


def test_watched_cells_exact_on_random_maps():
    rng = np.random.default_rng(3)
    for trial in range(4):
        free = ~(ndimage.binary_dilation(rng.uniform(size=(80, 80)) < 0.01, iterations=3))
        source = np.zeros_like(free)
        source[tuple(rng.integers(0, 80, 2))] = True
        free |= source
        c = rng.integers(10, 70, 2)
        watch = np.zeros_like(free)
        watch[c[0] - 3:c[0] + 4, c[1] - 3:c[1] + 4] = True
        full = np.asarray(geodesic_distance(jnp.asarray(free), jnp.asarray(source), 0.1))
        early = np.asarray(geodesic_distance(jnp.asarray(free), jnp.asarray(source), 0.1, watch=jnp.asarray(watch & free)))
        w = watch & free & np.isfinite(full)
        np.testing.assert_allclose(early[w], full[w], atol=1e-5)


def _planning_grids(batch: int = 8, size: int = 48, seed: int = 5):
    """(traversable, sources, watch) (batch, size, size) bool: random rooms of blobs, one source
    cell each, a 7 x 7 watch box; grid 1's source is walled off from its watch box and grid 2's
    lies at the far end of a corridor, so the grids stop after very different numbers of sweeps."""
    rng = np.random.default_rng(seed)
    free = ~ndimage.binary_dilation(rng.uniform(size=(batch, size, size)) < 0.01, iterations=2, structure=np.ones((1, 3, 3)))
    source, watch = np.zeros_like(free), np.zeros_like(free)
    for b in range(batch):
        i, j = rng.integers(3, size - 3, 2)
        source[b, i, j] = True
        c = rng.integers(4, size - 4, 2)
        watch[b, c[0] - 3:c[0] + 4, c[1] - 3:c[1] + 4] = True
    free[1, :, size // 2] = False
    source[1], watch[1] = False, False
    source[1, 5, 5], watch[1, 20:27, 30:37] = True, True
    free[2] = False
    free[2, 2:4, :] = free[2, :, size - 4:size - 2] = free[2, size - 4:size - 2, :] = True  # a long U-shaped corridor
    source[2], watch[2] = False, False
    source[2, 2, 0], watch[2, size - 4:size - 2, 0:7] = True, True
    free |= source
    return jnp.asarray(free), jnp.asarray(source), jnp.asarray(watch & free)


def test_compact_solve_equals_the_plain_one_bit_for_bit():
    """Under vmap, grids leave the compact solve as they stop (stages of 8, 4, then 2 grids here),
    and each grid's field is the plain solve's, bit for bit: with a watch, without one, with
    an argument shared by the batch, and called alone. It compiles once for new inputs."""
    import chex

    from ecl_jax.geodesic import _stage_sizes

    free, source, watch = _planning_grids()
    assert _stage_sizes(8) == [8, 4, 2] and _stage_sizes(8, 4) == [8, 2] and _stage_sizes(1024, 4) == [1024, 256, 64, 16, 4]
    for check_every in (4, 16):
        plain = jax.vmap(lambda f, s, w: geodesic_distance(f, s, 0.1, 512, check_every, watch=w))(free, source, watch)
        def solve(f, s, w):
            return jax.vmap(lambda *a: geodesic_distance(*a[:2], 0.1, 512, check_every, watch=a[2], compact=True))(f, s, w)

        compact = jax.jit(chex.assert_max_traces(solve, n=1))
        np.testing.assert_array_equal(np.asarray(compact(free, source, watch)), np.asarray(plain))
        np.testing.assert_array_equal(np.asarray(compact(free[::-1], source[::-1], watch[::-1])), np.asarray(plain)[::-1])
        chex.clear_trace_counter()
    full = jax.vmap(lambda f, s: geodesic_distance(f, s, 0.1))(free, source)
    np.testing.assert_array_equal(np.asarray(jax.vmap(lambda f, s: geodesic_distance(f, s, 0.1, compact=True))(free, source)),
                                  np.asarray(full))
    shared = jax.vmap(lambda s: geodesic_distance(free[0], s, 0.1, compact=True))(source)
    np.testing.assert_array_equal(np.asarray(shared), np.asarray(jax.vmap(lambda s: geodesic_distance(free[0], s, 0.1))(source)))
    np.testing.assert_array_equal(np.asarray(geodesic_distance(free[2], source[2], 0.1, compact=True)), np.asarray(full[2]))
    assert np.isinf(np.asarray(full[1])[watch[1]]).all() and np.isfinite(np.asarray(full[2])[watch[2]]).all()


def test_watched_cells_are_exact_with_checks_every_eight_sweeps():
    """The modular agents' solve (checks every 8 sweeps, compact) stops at twice the sweeps that
    first reach every watched cell plus 16: the watched cells hold the full solve's values."""
    free, source, watch = _planning_grids(seed=6)
    full = np.asarray(jax.vmap(lambda f, s: geodesic_distance(f, s, 0.1))(free, source))
    early = np.asarray(jax.vmap(lambda f, s, w: geodesic_distance(f, s, 0.1, 512, 8, watch=w, compact=True))(
        free, source, watch))
    w = np.asarray(watch)
    np.testing.assert_array_equal(early[w], full[w])
    assert np.all(early >= full)



def test_cropped_solve_keeps_the_watched_cells_bit_for_bit():
    """``crops``: the grids whose plain loop stops by the watch rule (found by a breadth-first
    search, checked here against scipy's dilations: hop counts, the check F that first reaches
    the watched cells, a cell beyond 2 F hops) are swept in shrinking boxes; the watched cells hold
    the plain compact solve's values bit for bit, the others no smaller (up to float rounding).
    Grid 1's watched cells are walled off from its source, so it gets the plain solve."""
    from ecl_jax.geodesic import _watch_stops

    free, source, watch = _planning_grids(seed=8)
    eligible, stop = jax.jit(lambda *a: _watch_stops(*a, jnp.ones(8, bool), 8, 512))(free, source, watch)
    for b in range(8):  # the hop counts by scipy's dilations (8-connected, through free cells)
        hops, reach, n = np.full(free.shape[1:], -1), np.asarray(source[b] & free[b]), 0
        while True:
            hops[reach & (hops < 0)] = n
            grown = ndimage.binary_dilation(reach, np.ones((3, 3), bool), mask=np.asarray(free[b]))
            if (grown == reach).all():
                break
            reach, n = grown, n + 1
        w = np.asarray(watch[b])
        reached = (hops[w] >= 0).all()
        first = max(1, math.ceil(hops[w].max() / 8)) * 8 if reached else 0
        assert bool(eligible[b]) == (reached and hops.max() > 2 * first and 2 * first + 16 <= 512), b
        assert int(stop[b]) == (2 * first + 16 if eligible[b] else -1)
    assert 0 < int(eligible.sum()) < 8 and not eligible[1]
    solve = lambda crops: jax.jit(jax.vmap(lambda f, s, w: geodesic_distance(f, s, 0.1, 512, 8, watch=w, compact=True,
                                                                             crops=crops)))
    plain, cropped = (np.asarray(solve(c)(free, source, watch)) for c in ((), (32, 16, 8)))
    w = np.asarray(watch)
    np.testing.assert_array_equal(cropped[w], plain[w])
    assert np.all((cropped >= plain - 1e-5) | np.isinf(plain))
    with pytest.raises(ValueError, match="crops="):
        geodesic_distance(free[0], source[0], 0.1, watch=watch[0], compact=True, crops=(8, 16))


def _walk(agent, maps_at, poses, steps, starts=()):
    """Actions (T, B) and ``plan_age`` (T, B) of ``agent`` stepped under ``vmap`` on the maps
    ``maps_at(t)`` (B stacked), the poses (B, 3) moved by each action as the env would in free
    space (0.25 m forward, 30 degree turns); at step t the environments ``starts[t]`` start an
    episode (``steps`` = 0)."""
    act = jax.jit(jax.vmap(agent.act))
    batch = poses.shape[0]
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    carry = jax.vmap(agent.init)(keys)
    actions, ages = [], []
    for t in range(steps):
        count = np.full(batch, t + 1, np.int32)
        count[list(starts[t]) if t < len(starts) else []] = 0
        obs = jax.vmap(lambda m, p, s: {**_agent_obs(m, pose=p), "steps": s})(maps_at(t), jnp.asarray(poses, jnp.float32),
                                                                             jnp.asarray(count))
        carry, action = act(carry, obs, keys)
        action = np.asarray(action)
        actions.append(action)
        ages.append(np.asarray(carry.plan_age) if carry.plan_age.size else np.zeros(batch, np.int32))
        poses = poses.copy()
        forward = action == motion.MOVE_FORWARD
        poses[forward, 0] += 0.25 * np.cos(poses[forward, 2])
        poses[forward, 1] += 0.25 * np.sin(poses[forward, 2])
        poses[:, 2] += np.deg2rad(30.0) * ((action == motion.TURN_LEFT).astype(float) - (action == motion.TURN_RIGHT))
    return np.stack(actions), np.stack(ages)


def test_kept_plans_and_the_fast_planner_steer_as_the_reference():
    """Three agents walking toward frontiers 2.5 m away round a wall, under vmap, one of them
    starting an episode mid-walk: the default planner (checks every 8 sweeps, compact solves,
    resets selected only on steps where some env starts, unchanged solves reused) plays the reference planner's
    actions; with ``replan_every=4`` the agent steers by kept plans on most steps (their age
    climbs to 3) and plays the same actions, and a wall that appears across agent 0's way at
    step 6 makes it replan at once (a local change), as the reference does."""
    from ecl_jax.agents.modular import make_modular_agent

    unexplored = [(2.5, 4.0, -4.0, 4.0), (-4.0, -2.5, -4.0, 4.0)]
    env, m2 = _agent_world([], unexplored=unexplored, obstacles=[(0.8, 1.0, -0.6, 0.6)])
    _, walled = _agent_world([], unexplored=unexplored, obstacles=[(0.8, 1.0, -0.6, 0.6), (-0.6, -0.4, -0.4, 0.3)])
    stack = lambda *maps: jax.tree.map(lambda *x: jnp.stack(x), *maps)
    maps_at = lambda t: stack(walled if t >= 6 else m2, m2, m2)
    poses = np.asarray([[0.0, 0.2, 0.0], [-0.5, -1.0, 0.5], [0.3, 1.5, 3.0]])
    starts = [(), (), (), (), (), (1,)]
    runs = {name: _walk(make_modular_agent(env, "fbe", _hand_map_rules(**options)), maps_at, poses, 9, starts)
            for name, options in (("reference", {"plan_check_every": 16, "compact_planning": False,
                                                 "reuse_unchanged_plan": False}),
                                  ("default", {}), ("kept", {"replan_every": 4}))}
    reference = runs["reference"][0]
    assert len(np.unique(reference)) >= 2, reference  # the agents walk and turn
    np.testing.assert_array_equal(runs["default"][0], reference)
    np.testing.assert_array_equal(runs["kept"][0], reference)
    ages = runs["kept"][1]
    assert ages.max() == 3 and (ages > 0).mean() > 0.4, ages  # most steps steer by kept plans
    assert ages[5, 0] < 3 and ages[6, 0] == 0 and ages[5, 1] == 0, ages  # the wall; the new episode


def test_inactive_grids_are_not_solved_and_the_others_are_the_plain_solve():
    """``active``: under vmap the active grids get the plain solve's field bit for bit (compact
    or not), the others no sweep (0 on their source, inf elsewhere)."""
    free, source, watch = _planning_grids(seed=7)
    active = jnp.asarray([True, False, True, False, False, False, True, False])
    plain = np.asarray(jax.vmap(lambda f, s, w: geodesic_distance(f, s, 0.1, 512, 8, watch=w))(free, source, watch))
    unsolved = np.where(np.asarray(source), 0.0, np.inf)
    for compact in (True, False):
        some = np.asarray(jax.vmap(lambda f, s, w, a: geodesic_distance(f, s, 0.1, 512, 8, watch=w, compact=compact,
                                                                        active=a))(free, source, watch, active))
        on = np.asarray(active)
        np.testing.assert_array_equal(some[on], plain[on])
        np.testing.assert_array_equal(some[~on], unsolved[~on])


def test_a_solve_with_the_last_solves_inputs_keeps_its_field():
    """``reuse_unchanged_plan``: an agent that turns in place on an unchanged map keeps the field of
    its last solve, bit for bit (a field marked in a far cell stays marked, so no solve ran), and
    steers as the reference, which solves again; a step onto another cell, or a map whose goal
    cells moved, solves again."""
    from ecl_jax.agents.modular import make_modular_agent

    env, m2 = _agent_world([], unexplored=[(2.5, 4.0, -4.0, 4.0)])
    _, moved = _agent_world([], unexplored=[(2.0, 4.0, -4.0, 4.0)])
    reuse, reference = (make_modular_agent(env, "fbe", _hand_map_rules(reuse_unchanged_plan=r, crop_planning=False))
                        for r in (True, False))
    act = jax.jit(reuse.act)
    key = jax.random.PRNGKey(0)
    carry, action = act(reuse.init(key), _agent_obs(m2, pose=(0.0, 0.0, 1.0)), key)
    marked = carry.replace(plan=carry.plan.at[0, 0].set(123.0))
    for obs, kept in ((_agent_obs(m2, pose=(0.0, 0.0, 1.5)), True), (_agent_obs(m2, pose=(0.3, 0.0, 1.0)), False),
                      (_agent_obs(moved, pose=(0.0, 0.0, 1.0)), False)):
        after, action = act(marked, obs, key)
        _, expected = jax.jit(reference.act)(reference.init(key).replace(last_action=marked.last_action,
                                                                          last_xy=marked.last_xy), obs, key)
        assert int(action) == int(expected)
        assert (float(after.plan[0, 0]) == 123.0) == kept


def test_window_channels_pool_the_fresh_cells_of_the_window():
    """The modular agents' map layers in the planning window (obstacle, explored, one class and the
    strongest class, max-pooled 2 x 2) against numpy on a random map with stale cells."""
    from ecl_jax.agents.modular import _window_channels
    from ecl_jax.mapping import MapConfig, init_map2d
    from ecl_jax.mapping import map2d as map2d_lib

    cfg = MapConfig(size=96)
    rng = np.random.default_rng(1)
    cells = rng.integers(0, 256, (96, 96, cfg.num_channels), dtype=np.uint8)
    stamp = rng.integers(0, 3, (96, 96), dtype=np.uint8)
    m2 = map2d_lib.with_channels(init_map2d(cfg), jnp.asarray(cells)).replace(stamp=jnp.asarray(stamp))
    channels = jnp.asarray([map2d_lib.OBSTACLE, map2d_lib.EXPLORED, map2d_lib.FIRST_CLASS + 4])
    got = np.asarray(jax.jit(lambda m, c: _window_channels(m, c, 16, 2, channels, class_max=True))(
        m2, jnp.asarray([5, 21])))
    fresh = np.where((stamp == 1)[..., None], cells, 0)[10:42, 42:74]
    layers = np.concatenate([fresh[..., np.asarray(channels)], fresh[..., map2d_lib.FIRST_CLASS:].max(-1, keepdims=True)], -1)
    want = layers.reshape(16, 2, 16, 2, 4).max(axis=(1, 3)).transpose(2, 0, 1) / 255.0
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-7)
