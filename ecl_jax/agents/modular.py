"""The modular (map + planner) agents of the paper's baselines: FBE and Random Sample.

Both read the agent's own 2-D map (:class:`~ecl_jax.mapping.map2d.Map2D`, from
:class:`~ecl_jax.mapping.wrapper.MappingWrapper`) and share one step:

1. **Planning grid.** The map is max-pooled by ``pool`` (5 cm -> 10 cm by default)
   and a ``window`` x ``window`` square around the agent is cut out (fixed shape).
   Obstacles (and cells where the agent has collided) are inflated by the agent's
   radius; unexplored cells count as traversable (optimistic planning).
2. **Long-term goal.** If the goal category appears in the map (any cell with
   probability >= ``object_threshold`` where no other object class holds a larger one,
   ``goal_must_lead``, and that enough frames voted the goal, ``goal_votes``: see below),
   the goal is the set of traversable cells
   within ``approach_radius`` of those cells in Euclidean distance (``approach_shape=
   "disc"``, the default) or per axis (``"square"``, the rule of the first recorded
   baselines: its corners lie 1.41 x ``approach_radius`` away, where an agent can stop
   just outside the 1 m that success allows). Otherwise the exploration goal: for
   FBE all frontier cells (so descending the distance field leads to the *nearest*
   frontier), for Random Sample one random cell of the window, redrawn every
   ``resample_every`` steps or when reached.
3. **Local policy.** One geodesic solve from the goal cells
   (:func:`~ecl_jax.geodesic.geodesic_distance`) and
   :func:`~ecl_jax.planning.local_policy.steer` give the action.
4. **Stop.** Within reach of the object goal, the agent turns toward the nearest
   goal-category cell and calls STOP once it lies within ``stop_half_angle`` of
   straight ahead (so the object is in view, as success requires).
5. **Check before STOP** (``verify_goal_pixels`` = 16 by default; 0 turns it off, the
   rule of the baselines recorded before 2026-12-18). The map fuses every frame since
   the start by taking the maximum, so one false detection, or an object seen through a
   gap, stays a goal for the whole episode. With the check, the agent calls STOP only when
   its segmentation of the current frame (``obs['labels']``, from
   :class:`~ecl_jax.mapping.wrapper.MappingWrapper`) has at least that many pixels of
   the goal category no farther than ``verify_max_depth`` (z-depth; 1 m by default, as
   success needs the agent within 1 m of the object; 2 m, the earlier rule, also confirms a
   real instance seen from a false goal cell beyond that).
   Otherwise it rejects, for the rest of the episode, the mapped goal cells within
   ``approach_radius`` of the one it faces, turns left and plans again: to the next
   goal cell if any is left, else back to exploring. STOP needs ``verify_frames`` frames in
   a row that confirm (2 by default since 2026-12-18; 1, one frame decides, gives the rule
   of the baselines recorded before): after each confirming frame but the last the agent
   turns left and back (two more steps, no path length), so the segmenter's errors, drawn
   afresh every frame, get that many chances to be caught. A confirming frame also needs
   the goal category to make at least a share ``verify_goal_share`` (0.5 by default; 0,
   the earlier rule, turns the test off) of the object pixels within
   ``verify_max_depth`` that lie around the goal pixels: in the square of half-side
   ``verify_share_margin`` (a fraction of the frame's larger side; 4 pixels at 64 x 64)
   around one of them. A large object of a similar class (a bed for a couch) fills a
   close-up frame with blobs, some of which come out as the goal in nearly every frame, but
   such a blob is surrounded by its object's own class. Over the whole near view
   (``verify_share_margin=1``, the first share rows recorded) the test also refuses a real
   goal that is small beside a larger object (a tv on its cabinet; RESULTS.md).
6. **Spin at a frontier** (``spin_at_frontier``, FBE only; on by default since 2026-12-18,
   ``False`` gives the rule of the baselines recorded before; Random Sample ignores it, as it
   redraws its goal when it reaches it).
   The camera sees nothing behind the agent, so the nearest frontier can be the agent's
   own cell, with its unexplored side behind it; steering toward distance 0 from there
   turns left and right forever. With the option, FBE turns left in place until the cell
   stops being a frontier.
7. **Squeeze through** (``squeeze_steps``, 20 by default since 2026-12-18; 0 turns it off,
   the rule of the baselines recorded before). The inflation is a square of
   ``agent_radius`` on a max-pooled map, so it can close a gap the agent fits through
   (e.g. a start between furniture: the agent's own cell has no path, and it turns in
   place for the rest of the episode), or leave a way so narrow that no straight 25 cm
   step follows it (the agent steps back and forth). In both the local policy is
   *stalled*: no heading's step lowers the distance to the goal. Such a step is followed
   by ``squeeze_steps`` steps planned with obstacles inflated by one cell less and
   collision marks not inflated (still one geodesic solve a step). With ``squeeze_tight``
   (on by default since 2026-12-18; ``False`` gives the rule of the baselines recorded
   before), a squeeze that stalls again restarts its countdown with no inflation
   at all (obstacle cells and collision marks only): the pooled map can shut a passage that
   the agent's start, navigable on the 5 cm grid, proves is there; the collision marks
   close again whatever it cannot fit through.
8. **Redraw an unreachable goal** (``redraw_unreachable``, Random Sample only; on by
   default since 2026-12-18, ``False`` gives the rule of the baselines recorded before).
   The random goal is drawn among the window's traversable cells, not among the ones the
   agent can reach (that would take a second solve), so it can lie in a closed-off pocket;
   the agent then turned in place until ``resample_every`` ran out, and the stall started
   a squeeze it did not need. With the option, a goal without a path to the agent's cell
   is redrawn at the next step, and only a second unreachable goal in a row (the agent is
   likely in a pocket itself) starts a squeeze.
9. **The goal class must lead its cell** (``goal_must_lead``, on by default since
   2026-12-21; ``False`` gives the rule of the baselines recorded before). The map keeps each
   class's largest probability over the episode, so a cell the segmenter once took for the
   goal from afar (a chair labelled couch at 4 m) stays a goal cell after nearer frames have
   labelled it a chair. The noisy segmenter's confidence falls with depth, as real ones' tends
   to, so the nearer, truer label is usually the stronger: with the option a cell is a goal
   cell only where no other object class holds a larger probability (a tie keeps it). One
   more map layer a step, the max over the class channels, read in the same window.
10. **Goal votes** (``goal_votes``, 2 by default since 2026-12-21; 0 turns them off, the rule
    of the baselines recorded before). The map's max-fusion remembers the strongest label a
    cell ever had, not how often it had it: a chair seen in ten frames, one of which took it
    for a couch, is a couch cell for the episode. With ``goal_votes = n`` the
    agent keeps its own count on the pooled grid: each frame votes once on every cell its
    object pixels project into (as the 2-D map takes them), +1 where some of them are
    labelled the goal class, -1 where none is, and a goal cell needs at least ``n`` net
    votes. The noisy segmenter draws its errors afresh every frame, so a
    real goal collects votes while a confusion seldom repeats. One scatter-max of the frame's
    pixels into the window a step.
11. **Walls bound the approach** (``walls_bound_approach``, on by default since 2026-12-21;
    ``False`` gives the rule of the baselines recorded before). The approach disc is Euclidean,
    so it reaches through a wall: an agent that finds the goal's own side closed (a tv above a
    cabinet, whose inflation fills the disc on that side) walks round to the next room, faces
    the goal through the wall, and the check before STOP refutes it. With the option an approach
    cell must also be joined to a goal cell by a 4-connected walk of at most sqrt(2) x
    ``approach_radius`` through cells that are not walls (obstacle cells that no object class
    holds with at least ``object_threshold``; furniture, e.g. the cabinet, does not bound).
    About ten shifts of the window a step.
12. **Remember where the plan stalled** (``remember_stalls``, on by default since 2026-12-21;
    ``False`` gives the rule of the baselines recorded before). A squeeze lasts
    ``squeeze_steps`` steps; when the way it found is longer than that, the full inflation
    takes over again, plans the way that stalled, and leads the agent back to the stall, which
    starts the next squeeze: the agent shuttles between the two for the rest of the episode
    (Random Sample, oracle, val episode 56: a tv whose own side is reached past its cabinet).
    With the option, a stall of the plan with the full inflation marks the cells within
    ``agent_radius`` of the agent's cell as closed to that plan for the rest of the episode
    (squeezes ignore the marks). The full-inflation plan then takes another way or has none,
    and a plan with none stalls and squeezes again. Marks need squeezes (``squeeze_steps`` > 0):
    without them nothing would plan through the closed cells, so the option does nothing then.

Collisions are detected from the pose (a MOVE_FORWARD that did not move) and the
cells ahead are marked blocked for the rest of the episode.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from flax import struct

from ecl_jax.agents.registry import Agent, register_agent
from ecl_jax.mapping import map2d as map2d_lib
from ecl_jax.mapping.projection import as_depth, hit_mask, map_points
from ecl_jax.perception.segmenter import BACKGROUND
from ecl_jax.planning.frontiers import any_4_neighbour, box_sum, disc_any, frontier_cells
from ecl_jax.geodesic import geodesic_distance
from ecl_jax.planning.local_policy import LocalPolicyConfig, grid_value, mark_collision, steer
from ecl_jax.sim import motion


@dataclasses.dataclass(frozen=True)
class ModularConfig:
    """Settings of the modular agents (metres, degrees, steps)."""

    pool: int = 2
    window: int = 128
    agent_radius: float = 0.18
    object_threshold: float = 0.5
    approach_radius: float = 0.7
    approach_shape: str = "disc"
    stop_half_angle_deg: float = 20.0
    resample_every: int = 20
    max_iters: int = 512
    collision_memory: bool = True
    verify_goal_pixels: int = 16
    verify_max_depth: float = 1.0
    verify_frames: int = 2
    verify_goal_share: float = 0.5
    verify_share_margin: float = 0.0625
    spin_at_frontier: bool = True
    squeeze_steps: int = 20
    squeeze_tight: bool = True
    redraw_unreachable: bool = True
    goal_must_lead: bool = True
    goal_votes: int = 2
    walls_bound_approach: bool = True
    remember_stalls: bool = True

    def __post_init__(self) -> None:
        def fail(field, allowed):
            raise ValueError(f"ModularConfig.{field}={getattr(self, field)!r}: {allowed}")

        def number(field, low, high, low_open=True, high_open=False):  # a real number in (low, high] by default
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                return False
            return (low < value if low_open else low <= value) and (value < high if high_open else value <= high)

        def count(field, least):  # an integer, not a bool, at least ``least``
            value = getattr(self, field)
            return isinstance(value, int) and not isinstance(value, bool) and value >= least

        if not count("pool", 1):
            fail("pool", "must be a positive integer")
        if not count("window", 16) or self.window % 16:
            fail("window", "must be a multiple of 16, at least 16 cells")
        if not number("agent_radius", 0.0, 1.0):
            fail("agent_radius", "must be a number in (0, 1] m")
        if not number("object_threshold", 0.0, 1.0):
            fail("object_threshold", "must be in (0, 1]")
        if not number("approach_radius", 0.0, 1.0):
            fail("approach_radius", "must be in (0, 1] m: success needs the agent within 1 m")
        if self.approach_shape not in ("square", "disc"):
            fail("approach_shape", "must be 'square' or 'disc'")
        if not number("stop_half_angle_deg", 0.0, 90.0, high_open=True):
            fail("stop_half_angle_deg", "must be in (0, 90) degrees")
        if not count("resample_every", 1):
            fail("resample_every", "must be a positive integer")
        if not count("max_iters", 1):
            fail("max_iters", "must be a positive integer (sweeps of the geodesic solve)")
        for field in ("collision_memory", "spin_at_frontier", "squeeze_tight", "redraw_unreachable", "goal_must_lead",
                      "walls_bound_approach", "remember_stalls"):
            if not isinstance(getattr(self, field), bool):
                fail(field, "must be True or False")
        if not count("verify_goal_pixels", 0):
            fail("verify_goal_pixels", "must be a non-negative integer (0 turns the check before STOP off)")
        if not number("verify_max_depth", 0.0, float("inf")):
            fail("verify_max_depth", "must be positive (m of z-depth)")
        if not count("verify_frames", 1):
            fail("verify_frames", "must be a positive integer (frames in a row that confirm the goal before STOP)")
        for field, allowed in (("verify_goal_share", "must be a number in [0, 1] (0 turns the share test off)"),
                               ("verify_share_margin", "must be a number in [0, 1] (a fraction of the frame's larger side; "
                                                       "1 takes the share over the whole near view)")):
            if not number(field, 0.0, 1.0, low_open=False):
                fail(field, allowed)
        if not count("goal_votes", 0) or self.goal_votes > 127:
            fail("goal_votes", "must be an integer in [0, 127] (0: no vote; the votes are int8)")
        if not count("squeeze_steps", 0):
            fail("squeeze_steps", "must be a non-negative integer (0 turns squeezing off)")


@struct.dataclass
class ModularState:
    """Per-environment carry. ``blocked`` (Sp, Sp) bool collision cells on the pooled map;
    ``rejected`` (Sp, Sp) bool goal-category cells that a check before STOP refuted ((0, 0)
    when the check is off, so the default agent carries nothing more);
    ``goal`` (2,) int32 random goal cell (pooled-map coordinates); ``age`` () steps since it
    was drawn; ``squeeze`` () int32 steps left of planning with the smaller inflation;
    ``tight`` () bool: that squeeze plans with no inflation at all (``squeeze_tight``);
    ``unreachable`` () bool: the last step's random goal had no path to the agent;
    ``confirmations`` () int32 frames in a row that confirmed the goal the agent stands at;
    ``votes`` (Sp, Sp) int8 per pooled cell, the frames with a goal label there minus those
    with only other object labels there (``goal_votes``; (0, 0) when it is off);
    ``stalls`` (Sp, Sp) bool cells closed to the full-inflation plan, where it stalled
    (``remember_stalls``; (0, 0) when it or ``squeeze_steps`` is off);
    ``last_xy`` (2,) pose of the previous step; ``last_action`` ()."""

    blocked: jax.Array
    rejected: jax.Array
    goal: jax.Array
    age: jax.Array
    squeeze: jax.Array
    tight: jax.Array
    unreachable: jax.Array
    confirmations: jax.Array
    votes: jax.Array
    stalls: jax.Array
    last_xy: jax.Array
    last_action: jax.Array


def _window_channels(m2: map2d_lib.Map2D, corner: jax.Array, win: int, pool: int, channels: jax.Array,
                     class_max: bool = False) -> jax.Array:
    """(len(channels) [+ 1], win, win) float in [0, 1]: the map's window at pooled ``corner``,
    max-pooled over ``pool`` x ``pool`` cells; with ``class_max`` one more layer, the largest
    probability of any object class (max over classes, then pooled: the same as pooling each
    class first, at one channel's cost). Only the window is read (not the whole map)."""
    side = win * pool
    start = (corner[0] * pool, corner[1] * pool)
    cells = jax.lax.dynamic_slice(m2.cells, (start[0], start[1], 0), (side, side, m2.cells.shape[-1]))
    stamp = jax.lax.dynamic_slice(m2.stamp, start, (side, side))
    cells = jnp.where((stamp == m2.epoch.astype(jnp.uint8))[..., None], cells, jnp.uint8(0))
    picked = jnp.moveaxis(cells[..., channels], -1, 0)
    if class_max:
        picked = jnp.concatenate([picked, cells[..., map2d_lib.FIRST_CLASS:].max(axis=-1)[None]], axis=0)
    picked = picked.reshape(picked.shape[0], win, pool, win, pool)
    return picked.max(axis=(2, 4)).astype(jnp.float32) / 255.0


def _count_votes(votes_win: jax.Array, obs, pose: jax.Array, corner: jax.Array, win: int, pool: int,
                 camera, map_cfg) -> jax.Array:
    """``votes_win`` (win, win) int8 plus the current frame's vote on each pooled cell of the
    window at ``corner``: +1 where some of the frame's object pixels projected into the cell
    are labelled the goal class, -1 where it has object pixels but none of the goal, 0 where
    it has none (saturating at +-127). Any goal pixel, not most: a tv on its cabinet shares
    every cell with it. Pixels as the 2-D map takes them: hits no higher than
    ``semantic_max_height``, by ``obs['labels']``, the segmenter's most probable label."""
    depth = as_depth(obs["depth"], camera)
    points = map_points(depth, pose, camera)
    cell = map2d_lib.to_cell(points[..., :2], map_cfg) // pool - corner
    labels = obs["labels"].reshape(depth.shape)
    counted = (hit_mask(depth, camera) & (points[..., 2] <= map_cfg.semantic_max_height) & (labels != BACKGROUND)
               & jnp.all((cell >= 0) & (cell < win), axis=-1))
    is_goal = labels == obs["goal"].astype(labels.dtype)
    index = jnp.where(counted, cell[..., 0] * win + cell[..., 1], win * win).reshape(-1)  # out of bounds: dropped
    # One scatter-max: 2 where some pixel is the goal, 1 where only other objects, 0 where none.
    seen = jnp.zeros(win * win, jnp.int32).at[index].max(jnp.where(is_goal, 2, 1).reshape(-1), mode="drop")
    vote = jnp.asarray([0, -1, 1], jnp.int32)[seen].reshape(win, win)
    return jnp.clip(votes_win.astype(jnp.int32) + vote, -127, 127).astype(jnp.int8)


def _reach_through_open(target: jax.Array, open_cells: jax.Array, steps: int) -> jax.Array:
    """(win, win) bool: the cells joined to a ``target`` cell by a 4-connected walk of at most
    ``steps`` cells, every cell of it after the first in ``open_cells``."""
    def grow(_, reach):
        return reach | (any_4_neighbour(reach) & open_cells)

    return jax.lax.fori_loop(0, steps, grow, target)


def make_modular_agent(env, mode: str, config: "ModularConfig | None" = None) -> Agent:
    """``mode`` 'fbe' (nearest frontier) or 'random' (Random Sample)."""
    if mode not in ("fbe", "random"):
        raise ValueError(f"mode={mode!r}: must be 'fbe' or 'random'")
    cfg = config or ModularConfig()
    map_cfg = env.map_cfg
    cell = map_cfg.cell_size * cfg.pool
    size = map_cfg.size // cfg.pool
    win = min(cfg.window, size - size % 16)
    local = LocalPolicyConfig(cell_size=cell, forward_step=env.unwrapped.config.forward_step,
                              turn_angle_deg=env.unwrapped.config.turn_angle_deg, reached_radius=0.75 * cell)
    inflate = max(1, int(round(cfg.agent_radius / cell)))
    approach = max(1, int(round(cfg.approach_radius / cell)))
    reach = int(math.ceil(local.forward_step / cell)) + 1  # cells the local policy reads around the agent
    stop_angle = jnp.deg2rad(cfg.stop_half_angle_deg)
    rejected_shape = (size, size) if cfg.verify_goal_pixels else (0, 0)
    votes_shape = (size, size) if cfg.goal_votes else (0, 0)
    remember_stalls = cfg.remember_stalls and cfg.squeeze_steps > 0  # only squeezes plan past the marks
    stalls_shape = (size, size) if remember_stalls else (0, 0)
    # A 4-connected walk to any cell of the approach disc is at most sqrt(2) x its radius long.
    approach_steps = int(math.ceil(approach * math.sqrt(2.0)))
    if cfg.goal_votes and not hasattr(env, "camera"):
        raise ValueError(f"ModularConfig.goal_votes={cfg.goal_votes} needs env.camera (the MappingWrapper's) "
                         "to project the frame's pixels onto the map")
    camera = env.camera if cfg.goal_votes else None  # the votes project the frame's pixels
    labels_needed = [f"{name}={getattr(cfg, name)}" for name in ("verify_goal_pixels", "goal_votes")
                     if getattr(cfg, name)]  # the options that read the frame's labels

    def init(key):
        return ModularState(blocked=jnp.zeros((size, size), bool), rejected=jnp.zeros(rejected_shape, bool),
                            goal=jnp.full((2,), size // 2, jnp.int32), age=jnp.full((), cfg.resample_every, jnp.int32),
                            squeeze=jnp.zeros((), jnp.int32), tight=jnp.zeros((), bool),
                            unreachable=jnp.zeros((), bool), confirmations=jnp.zeros((), jnp.int32),
                            votes=jnp.zeros(votes_shape, jnp.int8), stalls=jnp.zeros(stalls_shape, bool),
                            last_xy=jnp.zeros((2,), jnp.float32), last_action=jnp.full((), -1, jnp.int32))

    def act(carry: ModularState, obs, key):
        if labels_needed and "labels" not in obs:
            raise ValueError(f"ModularConfig.{' and '.join(labels_needed)} needs obs['labels'] "
                             "(the agent's segmentation of the current frame, from MappingWrapper)")
        m2: map2d_lib.Map2D = obs["map2d"]
        pose = obs["pose"]
        start_of_episode = obs["steps"] == 0
        carry = jax.tree.map(lambda fresh, old: jnp.where(start_of_episode, fresh, old), init(key), carry)
        # Position on the pooled map (continuous row, col) and the window's corner.
        half = map_cfg.size // 2
        agent_rc = jnp.stack([pose[1] / cell + half / cfg.pool, pose[0] / cell + half / cfg.pool])
        corner = jnp.clip(jnp.floor(agent_rc).astype(jnp.int32) - win // 2, 0, size - win)
        window_rc = agent_rc - corner
        crop = lambda a: jax.lax.dynamic_slice(a, (corner[0], corner[1]), (win, win))
        # Collision memory: a forward move that did not move the agent.
        collided = (carry.last_action == motion.MOVE_FORWARD) & (jnp.linalg.norm(pose[:2] - carry.last_xy) < 1e-3)
        marked = mark_collision(crop(carry.blocked), window_rc, pose[2], local)
        blocked_win = jnp.where(collided & cfg.collision_memory, marked, crop(carry.blocked))
        blocked_full = jax.lax.dynamic_update_slice(carry.blocked, blocked_win, (corner[0], corner[1]))

        channels = jnp.stack([jnp.int32(map2d_lib.OBSTACLE), jnp.int32(map2d_lib.EXPLORED),
                              map2d_lib.FIRST_CLASS + obs["goal"].astype(jnp.int32)])
        class_max = cfg.goal_must_lead or cfg.walls_bound_approach  # layers[3]: the strongest object class
        layers = _window_channels(m2, corner, win, cfg.pool, channels, class_max=class_max)
        obstacle, explored, target = layers[0] > 0, layers[1] > 0, layers[2] >= cfg.object_threshold
        if cfg.goal_must_lead:
            target = target & (layers[2] >= layers[3])
        votes = carry.votes
        if cfg.goal_votes:
            votes_win = _count_votes(crop(carry.votes), obs, pose, corner, win, cfg.pool, camera, map_cfg)
            votes = jax.lax.dynamic_update_slice(carry.votes, votes_win, (corner[0], corner[1]))
            target = target & (votes_win >= cfg.goal_votes)
        if cfg.verify_goal_pixels:
            rejected_win = crop(carry.rejected)
            target = target & ~rejected_win
        traversable = box_sum(obstacle | blocked_win, inflate) == 0
        if remember_stalls:
            stalls_win = crop(carry.stalls)
            traversable = traversable & ~stalls_win
        if cfg.squeeze_steps:
            # Collision marks, already a 30 cm box where the agent hit something, not inflated again.
            narrow = (box_sum(obstacle, inflate - 1) == 0) & ~blocked_win
            if cfg.squeeze_tight:
                narrow = jnp.where(carry.tight, ~obstacle & ~blocked_win, narrow)
            traversable = jnp.where(carry.squeeze > 0, narrow, traversable)
        # The agent's own cell is always traversable (the map may mark it after a scrape).
        ai, aj = jnp.floor(window_rc[0]).astype(jnp.int32), jnp.floor(window_rc[1]).astype(jnp.int32)
        rows, cols = jnp.arange(win)[:, None], jnp.arange(win)[None, :]
        within = lambda r: (jnp.abs(rows - ai) <= r) & (jnp.abs(cols - aj) <= r)  # the square of half-side r cells
        near_agent = within(1)
        traversable = traversable | near_agent
        seen_object = jnp.any(target)
        near_object = disc_any(target, approach) if cfg.approach_shape == "disc" else box_sum(target, approach) > 0
        if cfg.walls_bound_approach:
            # Walls: obstacle cells that no object class claims (furniture, e.g. a tv's cabinet, does not bound).
            wall = obstacle & (layers[3] < cfg.object_threshold)
            near_object = near_object & _reach_through_open(target, ~wall, approach_steps)
        object_goal = near_object & traversable

        if mode == "fbe":
            explore_goal = frontier_cells(traversable & explored, explored)
            carry_goal, age = carry.goal, carry.age
        else:
            # Random Sample: a random traversable cell of the window, redrawn when stale or reached.
            here = jnp.floor(agent_rc).astype(jnp.int32)
            reached_goal = jnp.linalg.norm((carry.goal - here).astype(jnp.float32)) * cell < 0.5
            redraw = (carry.age >= cfg.resample_every) | reached_goal
            scores = jax.random.uniform(key, (win, win)) + traversable.astype(jnp.float32)
            pick = jnp.unravel_index(jnp.argmax(scores), (win, win))
            drawn = jnp.stack(pick).astype(jnp.int32) + corner
            carry_goal = jnp.where(redraw, drawn, carry.goal)
            age = jnp.where(redraw, 0, carry.age + 1)
            g = carry_goal - corner
            explore_goal = (rows == jnp.clip(g[0], 0, win - 1)) & (cols == jnp.clip(g[1], 0, win - 1))
        sources = jnp.where(seen_object, object_goal, explore_goal)
        sources = jnp.where(jnp.any(sources), sources, near_agent)  # nothing to do: stay put (turn)
        # Only the cells the local policy looks at (one step around the agent) must be exact.
        watch = within(reach) & traversable
        field = geodesic_distance(traversable, sources, cell_size=cell, max_iters=cfg.max_iters, watch=watch)
        action, reached, stalled = steer(field, window_rc, pose[2], local)
        unreachable = jnp.zeros((), bool)
        if mode == "random" and cfg.redraw_unreachable:
            unreachable = ~seen_object & ~jnp.isfinite(grid_value(field, window_rc))
            age = jnp.where(unreachable, cfg.resample_every, age)  # redraw at the next step
            stalled = stalled & ~(unreachable & ~carry.unreachable)  # a first unreachable goal: redraw only
        stalls = carry.stalls
        if remember_stalls:
            full_inflation_stall = stalled & (carry.squeeze == 0)
            stalls_win = stalls_win | (full_inflation_stall & within(inflate))
            stalls = jax.lax.dynamic_update_slice(carry.stalls, stalls_win, (corner[0], corner[1]))
        squeeze, tight = carry.squeeze, carry.tight
        if cfg.squeeze_steps:
            tighten = stalled & (carry.squeeze > 0) & ~carry.tight if cfg.squeeze_tight else jnp.zeros((), bool)
            restart = (stalled & (carry.squeeze == 0)) | tighten
            squeeze = jnp.where(restart, cfg.squeeze_steps, jnp.maximum(carry.squeeze - 1, 0))
            tight = tighten | (carry.tight & (squeeze > 0))
        if mode == "fbe" and cfg.spin_at_frontier:
            # On the nearest frontier already (its unexplored side beside or behind the agent):
            # every step leads away from it, so steering dithers left and right; look instead.
            action = jnp.where(reached & ~seen_object, motion.TURN_LEFT, action)
        # At the object: face the nearest goal cell, then STOP.
        d2 = jnp.where(target, (rows + 0.5 - window_rc[0]) ** 2 + (cols + 0.5 - window_rc[1]) ** 2, jnp.inf)
        ti, tj = jnp.unravel_index(jnp.argmin(d2), (win, win))
        bearing = jnp.arctan2(ti + 0.5 - window_rc[0], tj + 0.5 - window_rc[1])
        error = motion.wrap_angle(bearing - pose[2])
        at_object = seen_object & reached
        facing = jnp.abs(error) <= stop_angle
        rejected, confirmations = carry.rejected, jnp.zeros((), jnp.int32)
        if cfg.verify_goal_pixels:
            depth = obs["depth"].reshape(obs["labels"].shape)
            near = depth <= cfg.verify_max_depth
            goal = obs["labels"] == obs["goal"].astype(jnp.uint8)
            goal_pixels = jnp.sum(goal & near)
            confirmed = goal_pixels >= cfg.verify_goal_pixels
            if cfg.verify_goal_share:
                objects = (obs["labels"] != BACKGROUND) & near
                if cfg.verify_share_margin < 1.0:
                    margin = round(cfg.verify_share_margin * max(goal.shape))  # pixels
                    objects = objects & (box_sum(goal & near, margin) > 0.5)
                confirmed = confirmed & (goal_pixels >= cfg.verify_goal_share * jnp.sum(objects))
            checked = at_object & facing
            # Frames in a row that confirmed: kept while the agent turns away and back at the goal.
            confirmations = jnp.where(at_object, carry.confirmations, 0)
            confirmations = jnp.where(checked, jnp.where(confirmed, confirmations + 1, 0), confirmations)
            look_again = confirmations < cfg.verify_frames
            facing_action = jnp.where(confirmed & ~look_again, motion.STOP, motion.TURN_LEFT)
            refuted = checked & ~confirmed
            faced_disc = (rows - ti) ** 2 + (cols - tj) ** 2 <= approach ** 2
            rejected_win = rejected_win | (refuted & faced_disc & target)
            rejected = jax.lax.dynamic_update_slice(carry.rejected, rejected_win, (corner[0], corner[1]))
        else:
            facing_action = motion.STOP
        final = jnp.where(facing, facing_action, jnp.where(error > 0, motion.TURN_LEFT, motion.TURN_RIGHT))
        action = jnp.where(at_object, final, action).astype(jnp.int32)
        new_carry = ModularState(blocked=blocked_full, rejected=rejected, goal=carry_goal, age=age,
                                 squeeze=squeeze, tight=tight, unreachable=unreachable,
                                 confirmations=confirmations, votes=votes, stalls=stalls, last_xy=pose[:2],
                                 last_action=action)
        return new_carry, action

    return Agent(mode, init, act, dataclasses.asdict(cfg))


@register_agent("fbe")
def fbe_agent(env, **kwargs) -> Agent:
    """Frontier-based exploration: nearest frontier; the goal object once it is in the map."""
    return make_modular_agent(env, "fbe", ModularConfig(**kwargs) if kwargs else None)


@register_agent("random_sample")
def random_sample_agent(env, **kwargs) -> Agent:
    """Random Sample: random long-term goals on the map; the goal object once it is in the map."""
    return make_modular_agent(env, "random", ModularConfig(**kwargs) if kwargs else None)


# The first rule set of the modular agents: each rule added since the first recorded baseline rows
# (FBE 18.2% SR with the noisy segmenter on the easy val split, RESULTS.md) set back to the value the
# README gives for the rule before it. The other fields (pool, window, radii, thresholds) are those
# of the first rows. The paper's tables compare against these; ``fbe`` and ``random_sample`` are the
# tuned baselines.
PAPER_RULES: dict[str, object] = {
    "approach_shape": "square",
    "verify_goal_pixels": 0,
    "verify_frames": 1,
    "verify_max_depth": 2.0,
    "verify_goal_share": 0.0,
    "spin_at_frontier": False,
    "squeeze_steps": 0,
    "squeeze_tight": False,
    "redraw_unreachable": False,
    "goal_must_lead": False,
    "goal_votes": 0,
    "walls_bound_approach": False,
    "remember_stalls": False,
}


@register_agent("fbe_paper")
def fbe_paper_agent(env, **kwargs) -> Agent:
    """FBE as first recorded (:data:`PAPER_RULES`): the paper's frontier baseline."""
    return dataclasses.replace(make_modular_agent(env, "fbe", ModularConfig(**{**PAPER_RULES, **kwargs})),
                               name="fbe_paper")


@register_agent("random_sample_paper")
def random_sample_paper_agent(env, **kwargs) -> Agent:
    """Random Sample as first recorded (:data:`PAPER_RULES`): the paper's random-goal baseline."""
    return dataclasses.replace(make_modular_agent(env, "random", ModularConfig(**{**PAPER_RULES, **kwargs})),
                               name="random_sample_paper")
