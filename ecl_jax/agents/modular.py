"""The modular (map + planner) agents of the paper's baselines: FBE and Random Sample.

Both read the agent's own 2-D map (:class:`~ecl_jax.mapping.map2d.Map2D`, from
:class:`~ecl_jax.mapping.wrapper.MappingWrapper`) and take one step the same way
(``act`` in :func:`make_modular_agent`):

1. the map is max-pooled (5 cm -> 10 cm cells by default) and a fixed window around the
   agent is cut out (:func:`_planning_window`, :func:`_window_channels`);
2. the goal category's mapped cells are found (:func:`_goal_cells`, :func:`_count_votes`),
   obstacles inflated by the agent's radius (:func:`_traversable_cells`,
   :func:`_squeeze_cells`, :func:`_remember_collision`);
3. the long-term goal is the set of cells from which to look at a goal cell
   (:func:`_approach_cells`) once one is mapped; otherwise all frontier cells for FBE, so
   descending the distance field leads to the nearest one, or a random cell for Random
   Sample (:func:`_random_goal`);
4. one geodesic solve from the goal cells and
   :func:`~ecl_jax.planning.local_policy.steer` give the action, amended by the rules
   for a plan that stalls (:func:`_squeeze_countdown`, :func:`_mark_stall`,
   :func:`_redraw_unreachable`) and for a frontier under the agent (:func:`_spin_at_frontier`);
5. within reach of a goal cell the agent turns to face it and calls STOP
   (:func:`_face_and_stop`), once its current frame confirms the goal
   (:func:`_frame_confirms_goal`, :func:`_check_before_stop`).

Each rule is a pure function below, documented with what it does and why; each option of
:class:`ModularConfig` that turns one off leaves it out of the traced program.
"""

from __future__ import annotations

import dataclasses
import functools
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
    """Settings of the modular agents (metres, degrees, steps), each with the rule it sets.

    ``pool``, ``window``: map cells per planning cell and the planning window's side in
    planning cells (:func:`_planning_window`). ``agent_radius``: obstacle inflation
    (:func:`_traversable_cells`). ``object_threshold``: a mapped class probability that makes a
    goal cell (:func:`_goal_cells`) or an object, not wall, obstacle
    (:func:`_approach_cells`). ``approach_radius``, ``approach_shape``: the cells to stop
    at (:func:`_approach_cells`). ``stop_half_angle_deg``: facing the goal
    (:func:`_face_and_stop`). ``resample_every``: Random Sample's goal age
    (:func:`_random_goal`). ``max_iters``: sweeps of the geodesic solve; ``plan_check_every``:
    sweeps between its checks (:func:`~ecl_jax.geodesic.geodesic_distance`'s ``check_every``);
    ``compact_planning``: the batch's solves leave it as they stop, instead of all waiting for the
    slowest (``compact``; the same distances), in stages that shrink by ``plan_stage_shrink`` (``shrink``).
    ``crop_planning``: each solve sweeps only the boxes around the agent that can still change the
    cells the local policy reads (``crops`` of 3/4 and 1/2 of the window; the same values
    there, bit for bit; off with kept plans, which read their field beyond those cells).
    ``plan_check_every=16, compact_planning=False`` is
    the planner of the first versions, kept as the reference. ``replan_every``: the oldest plan
    an exploring agent steers by (:func:`_needs_replan`; 1, the reference, solves every step).
    ``reuse_unchanged_plan``: a step whose solve would read the last solve's inputs bit for bit
    keeps its field instead (:func:`_same_solve`; the same field, so the same actions; False, the
    reference, solves every step).
    ``collision_memory``: :func:`_remember_collision`. ``verify_*``: the check before STOP
    (:func:`_frame_confirms_goal`, :func:`_check_before_stop`; ``verify_goal_pixels=0``
    turns it off). ``spin_at_frontier``: :func:`_spin_at_frontier` (FBE only).
    ``squeeze_steps``, ``squeeze_tight``: :func:`_squeeze_cells`, :func:`_squeeze_countdown`
    (0 steps turns squeezing off). ``redraw_unreachable``: :func:`_redraw_unreachable`
    (Random Sample only). ``goal_must_lead``: :func:`_goal_cells`. ``goal_votes``:
    :func:`_count_votes` (0 turns votes off). ``walls_bound_approach``:
    :func:`_approach_cells`. ``remember_stalls``: :func:`_mark_stall` (needs squeezes).
    """

    pool: int = 2
    window: int = 128
    agent_radius: float = 0.18
    object_threshold: float = 0.5
    approach_radius: float = 0.7
    approach_shape: str = "disc"
    stop_half_angle_deg: float = 20.0
    resample_every: int = 20
    max_iters: int = 512
    plan_check_every: int = 8
    compact_planning: bool = True
    plan_stage_shrink: int = 2
    crop_planning: bool = True
    replan_every: int = 1
    reuse_unchanged_plan: bool = True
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
        if not count("replan_every", 1):
            fail("replan_every", "must be a positive integer (steps a plan is kept; 1 solves every step)")
        if not count("plan_stage_shrink", 2):
            fail("plan_stage_shrink", "must be an integer of at least 2 (the compact solve's batch shrinks by it)")
        if not count("plan_check_every", 1):
            fail("plan_check_every", "must be a positive integer (sweeps of the geodesic solve between its checks)")
        for field in ("collision_memory", "spin_at_frontier", "squeeze_tight", "redraw_unreachable", "goal_must_lead",
                      "walls_bound_approach", "remember_stalls", "compact_planning", "reuse_unchanged_plan",
                      "crop_planning"):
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
    ``last_xy`` (2,) pose of the previous step; ``last_action`` ();
    ``plan`` (win, win) float32 the distance field steered by, in the window at
    ``plan_corner`` (2,) int32, solved on ``plan_traversable`` (win, win) bool ``plan_age`` ()
    int32 steps ago (``replan_every`` > 1 or ``reuse_unchanged_plan``; (0, 0) fields otherwise)
    from the goal cells ``plan_sources`` (win, win) bool with the agent in the window's cell
    ``plan_cell`` (2,) int32 (``reuse_unchanged_plan``; (0, 0) otherwise)."""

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
    plan: jax.Array
    plan_corner: jax.Array
    plan_traversable: jax.Array
    plan_age: jax.Array
    plan_sources: jax.Array
    plan_cell: jax.Array


def _window_channels(m2: map2d_lib.Map2D, corner: jax.Array, win: int, pool: int, channels: jax.Array,
                     class_max: bool = False) -> jax.Array:
    """(len(channels) [+ 1], win, win) float in [0, 1]: the map's window at pooled ``corner``,
    max-pooled over ``pool`` x ``pool`` cells; with ``class_max`` one more layer, the largest
    probability of any object class (the maxima over cells and over classes commute). Only the
    window is read (not the whole map), and its bytes pooled first, in one pass: the picks and the
    class maximum then read a ``pool``^2-th of them (1.8x for this function on the CPU)."""
    side = win * pool
    start = (corner[0] * pool, corner[1] * pool)
    cells = map2d_lib.read_channels(m2, start, (side, side))
    stamp = jax.lax.dynamic_slice(m2.stamp, start, (side, side))
    cells = jnp.where((stamp == m2.epoch.astype(jnp.uint8))[..., None], cells, jnp.uint8(0))
    pooled = cells.reshape(win, pool, win, pool, cells.shape[-1]).max(axis=(1, 3))  # (win, win, K) bytes
    picked = jnp.moveaxis(pooled[..., channels], -1, 0)
    if class_max:
        picked = jnp.concatenate([picked, pooled[..., map2d_lib.FIRST_CLASS:].max(axis=-1)[None]], axis=0)
    return picked.astype(jnp.float32) / 255.0


def _count_votes(votes_win: jax.Array, obs, pose: jax.Array, corner: jax.Array, win: int, pool: int,
                 camera, map_cfg) -> jax.Array:
    """``votes_win`` (win, win) int8 plus the current frame's vote on each pooled cell of the
    window at ``corner`` (``goal_votes``): +1 where some of the frame's object pixels projected
    into the cell are labelled the goal class, -1 where it has object pixels but none of the
    goal, 0 where it has none (saturating at +-127). Any goal pixel, not most: a tv on its
    cabinet shares every cell with it. Pixels as the 2-D map takes them: hits no higher than
    ``semantic_max_height``, by ``obs['labels']``, the segmenter's most probable label. The
    map's max-fusion remembers the strongest label a cell ever had, not how often it had it;
    the noisy segmenter draws its errors afresh every frame, so a real goal collects votes
    while a confusion seldom repeats, and a goal cell needs ``goal_votes`` net votes."""
    depth = as_depth(obs["depth"], camera)
    points = map_points(depth, pose, camera)
    cell = map2d_lib.to_cell(points[..., :2], map_cfg) // pool - corner
    labels = obs["labels"].reshape(depth.shape)
    counted = (hit_mask(depth, camera) & (points[..., 2] <= map_cfg.semantic_max_height) & (labels != BACKGROUND)
               & jnp.all((cell >= 0) & (cell < win), axis=-1))
    is_goal = labels == obs["goal"].astype(labels.dtype)
    index = jnp.where(counted, cell[..., 0] * win + cell[..., 1], win * win).reshape(-1)  # out of bounds: dropped
    # One scatter-max: 2 where some pixel is the goal, 1 where only other objects, 0 where none; in
    # bytes (a quarter of the int32 window to clear, and int32 max-scatters onto few cells measured
    # slower on the GPU: BENCHMARKS.md, the scatter suite).
    seen = jnp.zeros(win * win, jnp.uint8).at[index].max(jnp.where(is_goal, 2, 1).astype(jnp.uint8).reshape(-1),
                                                         mode="drop")
    vote = jnp.asarray([0, -1, 1], jnp.int32)[seen.astype(jnp.int32)].reshape(win, win)
    return jnp.clip(votes_win.astype(jnp.int32) + vote, -127, 127).astype(jnp.int8)


@jax.custom_batching.custom_vmap
def _restart_where(start: jax.Array, fresh: tuple, old: tuple) -> tuple:
    """The arrays ``old`` replaced by ``fresh`` where ``start`` (one environment starts an
    episode). Under ``vmap`` the batch's arrays are only selected at steps where some
    environment starts one: the agent's maps are (Sp, Sp) per environment, and a ``where``
    over them at every step is a pass over the whole batch's maps, to change nothing on most
    steps."""
    return tuple(jnp.where(start, f, o) for f, o in zip(fresh, old))


@_restart_where.def_vmap
def _restart_where_batch(axis_size, in_batched, start, fresh, old):
    batched = lambda x, b: x if b else jnp.broadcast_to(x, (axis_size,) + x.shape)
    fresh = tuple(batched(x, b) for x, b in zip(fresh, in_batched[1]))
    old = tuple(batched(x, b) for x, b in zip(old, in_batched[2]))
    start = batched(start, in_batched[0])

    def select():
        return tuple(jnp.where(start.reshape((axis_size,) + (1,) * (o.ndim - 1)), f, o) for f, o in zip(fresh, old))

    return jax.lax.cond(jnp.any(start), select, lambda: old), tuple(True for _ in old)


def _crop(grid: jax.Array, corner: jax.Array, win: int) -> jax.Array:
    """The (win, win) window of a pooled-map ``grid`` at ``corner``."""
    return jax.lax.dynamic_slice(grid, (corner[0], corner[1]), (win, win))


def _paste(grid: jax.Array, window: jax.Array, corner: jax.Array) -> jax.Array:
    """``grid`` with its window at ``corner`` replaced by ``window``."""
    return jax.lax.dynamic_update_slice(grid, window, (corner[0], corner[1]))


def _planning_window(pose: jax.Array, cell: float, map_size: int, pool: int, win: int):
    """Where the agent plans: (agent_rc (2,) its continuous (row, col) on the pooled map,
    corner (2,) int32 the window's top-left pooled cell, window_rc (2,) the agent's (row, col)
    in the window). The window, ``win`` pooled cells of side ``cell`` m, is centred on the
    agent and clipped to the map, so every step plans on arrays of one shape."""
    half = map_size // 2
    size = map_size // pool
    agent_rc = jnp.stack([pose[1] / cell + half / pool, pose[0] / cell + half / pool])
    corner = jnp.clip(jnp.floor(agent_rc).astype(jnp.int32) - win // 2, 0, size - win)
    return agent_rc, corner, agent_rc - corner


def _plan_crops(win: int) -> tuple:
    """The boxes (sides in cells, decreasing) that a cropped solve (``crop_planning``) sweeps in a
    ``win`` x ``win`` window once the cells still needed fit: 3/4 and 1/2 of its side. On the
    recorded solves of easy val episodes these leave 25.5 whole-window sweeps of the plain 48.7 on
    average; a box of 1/4 more would leave 24.0, for one more compiled loop."""
    return tuple(sorted({2 * max(1, round(win * f / 2)) for f in (0.75, 0.5)}, reverse=True))


def _cells_within(window_rc: jax.Array, win: int, radius: int) -> jax.Array:
    """(win, win) bool: the square of half-side ``radius`` cells around the agent's cell."""
    ai, aj = jnp.floor(window_rc[0]).astype(jnp.int32), jnp.floor(window_rc[1]).astype(jnp.int32)
    rows, cols = jnp.arange(win)[:, None], jnp.arange(win)[None, :]
    return (jnp.abs(rows - ai) <= radius) & (jnp.abs(cols - aj) <= radius)


def _remember_collision(blocked_win: jax.Array, last_action: jax.Array, last_xy: jax.Array, pose: jax.Array,
                        window_rc: jax.Array, local: LocalPolicyConfig) -> jax.Array:
    """``blocked_win`` (win, win) bool with the cells just ahead marked blocked when the last
    action was a MOVE_FORWARD that did not move the agent (``collision_memory``); the marks
    stay for the episode. The map can miss what stopped the agent (an obstacle below the
    camera's view or between its rays), and without the mark the next plan would walk into it
    again."""
    collided = (last_action == motion.MOVE_FORWARD) & (jnp.linalg.norm(pose[:2] - last_xy) < 1e-3)
    return jnp.where(collided, mark_collision(blocked_win, window_rc, pose[2], local), blocked_win)


def _goal_cells(goal_prob: jax.Array, strongest: "jax.Array | None", threshold: float) -> jax.Array:
    """(win, win) bool: cells where the goal category's mapped probability ``goal_prob``
    reaches ``threshold``; with ``strongest`` (the largest probability of any object class,
    ``goal_must_lead``) only where no other class holds a larger one (a tie keeps the cell).
    The map keeps each class's largest probability over the episode, so a cell once taken for
    the goal from afar would stay a goal cell after nearer frames labelled it otherwise; the
    segmenter's confidence falls with depth, so the nearer, truer label is usually the
    stronger."""
    target = goal_prob >= threshold
    if strongest is not None:
        target = target & (goal_prob >= strongest)
    return target


def _traversable_cells(obstacle: jax.Array, blocked: jax.Array, inflate: int) -> jax.Array:
    """(win, win) bool: cells with no obstacle or collision mark within ``inflate`` cells (the
    agent's radius) in the max norm. Unexplored cells count as traversable: planning is
    optimistic, so paths lead into the unknown."""
    return box_sum(obstacle | blocked, inflate) == 0


def _squeeze_cells(obstacle: jax.Array, blocked: jax.Array, inflate: int, tight: "jax.Array | None") -> jax.Array:
    """(win, win) bool: the traversable cells of a squeeze (``squeeze_steps``), obstacles
    inflated by one cell less and collision marks (already a box where the agent hit
    something) not inflated; with ``tight`` true (``squeeze_tight``) no inflation at all.
    The full inflation, a square on a max-pooled map, can shut a gap the agent fits through
    (a start between furniture) or leave one too narrow for a straight step; the pooled map
    can even shut a passage that the agent's start, navigable on the fine grid, proves is
    there, while collision marks still close whatever the agent cannot fit through."""
    narrow = (box_sum(obstacle, inflate - 1) == 0) & ~blocked
    if tight is not None:
        narrow = jnp.where(tight, ~obstacle & ~blocked, narrow)
    return narrow


def _reach_through_open(target: jax.Array, open_cells: jax.Array, steps: int) -> jax.Array:
    """(win, win) bool: the cells joined to a ``target`` cell by a 4-connected walk of at most
    ``steps`` cells, every cell of it after the first in ``open_cells``."""
    def grow(_, reach):
        return reach | (any_4_neighbour(reach) & open_cells)

    return jax.lax.fori_loop(0, steps, grow, target)


def _approach_cells(target: jax.Array, approach: int, shape: str, walls: "jax.Array | None" = None) -> jax.Array:
    """(win, win) bool: the cells from which to look at a goal cell of ``target``: within
    ``approach`` cells of one in Euclidean distance (``shape='disc'``) or per axis
    (``'square'``, whose corners lie 1.41 x the radius away, where an agent can stop outside
    the 1 m that success allows). With ``walls`` (``walls_bound_approach``: obstacle cells that
    no object class holds, so furniture does not bound) a cell must also be joined to a goal
    cell by a 4-connected walk of at most sqrt(2) x ``approach`` cells that crosses no wall:
    the Euclidean disc reaches through walls, and an agent that finds the goal's own side
    closed would otherwise walk round to the next room and face the goal through the wall."""
    near_object = disc_any(target, approach) if shape == "disc" else box_sum(target, approach) > 0
    if walls is not None:
        near_object = near_object & _reach_through_open(target, ~walls, int(math.ceil(approach * math.sqrt(2.0))))
    return near_object


def _random_goal(key: jax.Array, traversable: jax.Array, goal: jax.Array, age: jax.Array, agent_rc: jax.Array,
                 corner: jax.Array, cell: float, resample_every: int):
    """Random Sample's exploration goal: (goal (2,) int32 pooled cell, age () int32,
    sources (win, win) bool the goal's cell in the window, clipped to it). A random
    traversable cell of the window, redrawn after ``resample_every`` steps or once the agent
    is within 0.5 m of it."""
    win = traversable.shape[0]
    here = jnp.floor(agent_rc).astype(jnp.int32)
    reached_goal = jnp.linalg.norm((goal - here).astype(jnp.float32)) * cell < 0.5
    redraw = (age >= resample_every) | reached_goal
    scores = jax.random.uniform(key, (win, win)) + traversable.astype(jnp.float32)
    pick = jnp.unravel_index(jnp.argmax(scores), (win, win))
    drawn = jnp.stack(pick).astype(jnp.int32) + corner
    goal = jnp.where(redraw, drawn, goal)
    age = jnp.where(redraw, 0, age + 1)
    return goal, age, _goal_in_window(goal, corner, win)


def _goal_in_window(goal: jax.Array, corner: jax.Array, win: int) -> jax.Array:
    """(win, win) bool: the pooled cell ``goal`` in the window at ``corner``, clipped to it (a
    goal beyond the window pulls the agent towards its edge on that side)."""
    g = goal - corner
    rows, cols = jnp.arange(win)[:, None], jnp.arange(win)[None, :]
    return (rows == jnp.clip(g[0], 0, win - 1)) & (cols == jnp.clip(g[1], 0, win - 1))


def _redraw_unreachable(field: jax.Array, window_rc: jax.Array, seen_object: jax.Array, age: jax.Array,
                        stalled: jax.Array, was_unreachable: jax.Array, resample_every: int):
    """Random Sample's ``redraw_unreachable``: (unreachable (), age (), stalled ()). An
    exploration goal with no path to the agent's cell is redrawn at the next step, and only
    a second one in a row (the agent is likely in a pocket itself) counts as a stall. The
    goal is drawn among the window's traversable cells, not the reachable ones (that would
    take a second solve), so it can lie in a closed-off pocket, where the agent would turn
    in place until its age ran out and start a squeeze it does not need."""
    unreachable = ~seen_object & ~jnp.isfinite(grid_value(field, window_rc))
    age = jnp.where(unreachable, resample_every, age)
    stalled = stalled & ~(unreachable & ~was_unreachable)
    return unreachable, age, stalled


def _mark_stall(stalls_win: jax.Array, stalled: jax.Array, squeeze: jax.Array, agent_box: jax.Array) -> jax.Array:
    """``stalls_win`` (win, win) bool with ``agent_box`` (the cells within the agent's radius)
    closed to the full-inflation plan when that plan stalls (``remember_stalls``; a squeeze's
    stall marks nothing, and squeezes ignore the marks). When the way a squeeze found is
    longer than the squeeze, the full inflation would plan the stalled way again and lead the
    agent back to the stall, and the agent would shuttle between the two; closed there, the
    plan takes another way or has none, and stalls and squeezes again."""
    return stalls_win | (stalled & (squeeze == 0) & agent_box)


def _squeeze_countdown(stalled: jax.Array, squeeze: jax.Array, tight: jax.Array, steps: int, squeeze_tight: bool):
    """The squeeze's state after this step: (squeeze () int32 steps left, tight () bool).
    A stall of the full-inflation plan (no heading's step lowers the distance: the agent's
    cell has no path, or no straight step follows the way) starts ``steps`` steps planned
    with :func:`_squeeze_cells`; with ``squeeze_tight`` a squeeze that stalls too restarts
    its countdown with no inflation at all, which lasts until the countdown ends."""
    tighten = stalled & (squeeze > 0) & ~tight if squeeze_tight else jnp.zeros((), bool)
    restart = (stalled & (squeeze == 0)) | tighten
    squeeze = jnp.where(restart, steps, jnp.maximum(squeeze - 1, 0))
    return squeeze, tighten | (tight & (squeeze > 0))


def _local_change(traversable: jax.Array, plan_traversable: jax.Array, window_rc: jax.Array, plan_rc: jax.Array,
                  radius: int) -> jax.Array:
    """() bool: some cell within ``radius`` cells (max norm) of the agent, at ``window_rc`` in
    ``traversable`` (win, win) and ``plan_rc`` in the plan's ``plan_traversable``, changed
    (cells outside a window count as closed)."""
    def around(grid, rc):
        cell = jnp.floor(rc).astype(jnp.int32)
        return jax.lax.dynamic_slice(jnp.pad(grid, radius), (cell[0], cell[1]), (2 * radius + 1, 2 * radius + 1))

    return jnp.any(around(traversable, window_rc) != around(plan_traversable, plan_rc))


def _needs_replan(age: jax.Array, replan_every: int, seen_object: jax.Array, squeeze: jax.Array,
                  redrawn: jax.Array, local_change: jax.Array, cached_steer: tuple) -> jax.Array:
    """() bool: the agent solves a new plan this step (``replan_every`` > 1) instead of steering
    by the last one (its distance field, in the window it was solved in). The far map changes
    every step (each frame moves frontiers), but the way on seldom does: the kept plan is
    steered by until it is ``replan_every`` steps old, unless a goal object is mapped (the
    approach and the check before STOP plan every step), a squeeze runs, Random Sample drew a
    goal (``redrawn``), the traversable cells the local policy reads changed
    (``local_change``), or the kept plan has nothing left to give (``cached_steer``'s
    (action, reached, stalled): the agent reached its goal, or no step lowers the distance,
    the cases the stall and frontier rules act on, which then read a fresh plan)."""
    _, reached, stalled = cached_steer
    return (age + 1 >= replan_every) | seen_object | (squeeze > 0) | redrawn | local_change | reached | stalled


def _same_solve(traversable: jax.Array, sources: jax.Array, agent_cell: jax.Array, plan_traversable: jax.Array,
                plan_sources: jax.Array, plan_cell: jax.Array) -> jax.Array:
    """() bool: the solve of this step would read the same inputs, bit for bit, as the one that made
    the kept field (``reuse_unchanged_plan``): the traversable cells and the goal cells (win, win)
    bool, and the agent's cell (2,) int32 in the window, which with the traversable cells gives the
    watched ones. The solve is a function of these alone, so the kept field is the one it would
    give. The planning window moves with the agent, so the inputs stay the same mostly while it
    turns in place, or stands still at its goal, and the frame maps nothing new."""
    return jnp.all(agent_cell == plan_cell) & jnp.all(traversable == plan_traversable) & jnp.all(sources == plan_sources)


def _spin_at_frontier(action: jax.Array, reached: jax.Array, seen_object: jax.Array) -> jax.Array:
    """FBE's ``spin_at_frontier``: TURN_LEFT in place while the agent stands on the nearest
    frontier and no goal is mapped. The camera sees nothing behind the agent, so its own
    cell can be the nearest frontier, with the unexplored side behind it; every step leads
    away from distance 0, and steering would turn left and right for ever."""
    return jnp.where(reached & ~seen_object, motion.TURN_LEFT, action)


def _nearest_goal_cell(target: jax.Array, window_rc: jax.Array, yaw: jax.Array):
    """The goal cell of ``target`` nearest the agent: ((ti, tj) its window cell, error ()
    the turn in radians, wrapped to [-pi, pi), from the agent's heading to its centre)."""
    win = target.shape[0]
    rows, cols = jnp.arange(win)[:, None], jnp.arange(win)[None, :]
    d2 = jnp.where(target, (rows + 0.5 - window_rc[0]) ** 2 + (cols + 0.5 - window_rc[1]) ** 2, jnp.inf)
    ti, tj = jnp.unravel_index(jnp.argmin(d2), (win, win))
    bearing = jnp.arctan2(ti + 0.5 - window_rc[0], tj + 0.5 - window_rc[1])
    return (ti, tj), motion.wrap_angle(bearing - yaw)


def _frame_confirms_goal(labels: jax.Array, depth: jax.Array, goal_class: jax.Array, min_pixels: int,
                         max_depth: float, share: float, share_margin: float) -> jax.Array:
    """() bool: the current frame's segmentation ``labels`` (H, W) shows the goal: at least
    ``min_pixels`` goal pixels no farther than ``max_depth`` m of z-depth ``depth`` (H, W)
    (success needs the agent within 1 m of the object), and, with ``share`` > 0, at least
    that share of the near object pixels around them (within ``share_margin`` x the frame's
    larger side of a goal pixel; 1 takes the whole near view). The map fuses every frame by
    its maximum, so one false detection, or an object seen through a gap, stays a goal for
    the episode; the frame's own labels are drawn afresh. A large object of a similar class
    fills a close-up frame with blobs, some taken for the goal, but each is surrounded by its
    object's own class; the margin keeps a real goal that is small beside a larger object (a
    tv on its cabinet), which the whole near view would refuse."""
    near = depth <= max_depth
    goal = labels == goal_class.astype(jnp.uint8)
    goal_pixels = jnp.sum(goal & near)
    confirmed = goal_pixels >= min_pixels
    if share:
        objects = (labels != BACKGROUND) & near
        if share_margin < 1.0:
            margin = round(share_margin * max(goal.shape))  # pixels
            objects = objects & (box_sum(goal & near, margin) > 0.5)
        confirmed = confirmed & (goal_pixels >= share * jnp.sum(objects))
    return confirmed


def _check_before_stop(confirmed: jax.Array, at_object: jax.Array, facing: jax.Array, confirmations: jax.Array,
                       frames: int):
    """The check before STOP: (confirmations () int32, facing_action () int32, refuted ()
    bool). Facing the goal at the object, a confirming frame adds one to the count of frames
    in a row that confirmed and a refuting one resets it (and refutes the goal); walking away
    resets it too. STOP needs ``frames`` of them: after each confirming frame but the last the
    agent turns left (and back, facing again), so the segmenter's errors, drawn afresh each
    frame, get that many chances to be caught."""
    checked = at_object & facing
    confirmations = jnp.where(at_object, confirmations, 0)
    confirmations = jnp.where(checked, jnp.where(confirmed, confirmations + 1, 0), confirmations)
    facing_action = jnp.where(confirmed & (confirmations >= frames), motion.STOP, motion.TURN_LEFT)
    return confirmations, facing_action, checked & ~confirmed


def _reject_faced_goal(rejected_win: jax.Array, refuted: jax.Array, target: jax.Array, faced: tuple,
                       approach: int) -> jax.Array:
    """``rejected_win`` (win, win) bool with the goal cells of ``target`` within ``approach``
    cells of the ``faced`` one rejected for the rest of the episode when the frame
    ``refuted`` it: the agent then plans to the next goal cell if any is left, else explores."""
    win = target.shape[0]
    rows, cols = jnp.arange(win)[:, None], jnp.arange(win)[None, :]
    faced_disc = (rows - faced[0]) ** 2 + (cols - faced[1]) ** 2 <= approach ** 2
    return rejected_win | (refuted & faced_disc & target)


def _face_and_stop(action: jax.Array, at_object: jax.Array, facing: jax.Array, error: jax.Array,
                   facing_action) -> jax.Array:
    """The action at the object (within reach of a goal cell): turn toward the nearest goal
    cell until it lies within the stop half-angle of straight ahead, so the object is in
    view as success requires, then ``facing_action`` (STOP, or the check before STOP's)."""
    final = jnp.where(facing, facing_action, jnp.where(error > 0, motion.TURN_LEFT, motion.TURN_RIGHT))
    return jnp.where(at_object, final, action).astype(jnp.int32)


MODES = ("fbe", "random", "goal")


def make_modular_agent(env, mode: str, config: "ModularConfig | None" = None, *, keep_rejected: bool = False,
                       seek_goal: bool = True) -> Agent:
    """``mode`` 'fbe' (nearest frontier), 'random' (Random Sample) or 'goal': the exploration
    goal is the carry's ``goal`` (a pooled-map cell), set from outside, e.g. by a learned
    explorer's decision (:func:`set_goal`); it spins on reaching it as FBE does at a frontier.
    ``keep_rejected``: the carry's ``rejected`` mask exists and excludes goal cells even with
    the check before STOP off, so a caller (the discriminator) can reject cells there.
    ``seek_goal`` False: no cell of the map counts as a goal cell (the agent only explores)."""
    if mode not in MODES:
        raise ValueError(f"mode={mode!r}: must be one of {MODES}")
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
    rejected_shape = (size, size) if cfg.verify_goal_pixels or keep_rejected else (0, 0)
    votes_shape = (size, size) if cfg.goal_votes else (0, 0)
    remember_stalls = cfg.remember_stalls and cfg.squeeze_steps > 0  # only squeezes plan past the marks
    stalls_shape = (size, size) if remember_stalls else (0, 0)
    keep_plans = cfg.replan_every > 1
    reuse = cfg.reuse_unchanged_plan
    crops = _plan_crops(win) if cfg.crop_planning and cfg.compact_planning and not keep_plans else ()
    plan_shape = (win, win) if keep_plans or reuse else (0, 0)
    sources_shape = (win, win) if reuse else (0, 0)
    class_max = cfg.goal_must_lead or cfg.walls_bound_approach  # read the strongest object class too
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
                            last_xy=jnp.zeros((2,), jnp.float32), last_action=jnp.full((), -1, jnp.int32),
                            plan=jnp.full(plan_shape, jnp.inf, jnp.float32), plan_corner=jnp.zeros((2,), jnp.int32),
                            plan_traversable=jnp.zeros(plan_shape, bool), plan_age=jnp.zeros((), jnp.int32),
                            plan_sources=jnp.zeros(sources_shape, bool), plan_cell=jnp.full((2,), -1, jnp.int32))

    def act(carry: ModularState, obs, key):
        if labels_needed and "labels" not in obs:
            raise ValueError(f"ModularConfig.{' and '.join(labels_needed)} needs obs['labels'] "
                             "(the agent's segmentation of the current frame, from MappingWrapper)")
        pose = obs["pose"]
        start, fresh = obs["steps"] == 0, init(key)
        if mode == "goal":  # the goal set for the episode's first steps stays
            fresh = fresh.replace(goal=carry.goal, age=carry.age)
        maps = ("blocked", "rejected", "votes", "stalls")  # the (Sp, Sp) ones: selected only when some env starts
        restarted = _restart_where(start, tuple(getattr(fresh, k) for k in maps), tuple(getattr(carry, k) for k in maps))
        # Kept through a start: a kept plan is not steered by then (it replans), and a reused one only
        # where the solve would read the same inputs, so its field is the one the solve would give.
        kept = {k: getattr(carry, k) for k in ("plan", "plan_traversable", "plan_sources", "plan_cell")}
        carry = jax.tree.map(lambda f, o: jnp.where(start, f, o), fresh.replace(**kept), carry).replace(
            **dict(zip(maps, restarted)))
        agent_rc, corner, window_rc = _planning_window(pose, cell, map_cfg.size, cfg.pool, win)
        crop = lambda grid: _crop(grid, corner, win)
        blocked_win = crop(carry.blocked)
        if cfg.collision_memory:
            blocked_win = _remember_collision(blocked_win, carry.last_action, carry.last_xy, pose, window_rc, local)

        # The map's layers in the window: obstacle, explored, the goal class [, the strongest class].
        channels = jnp.stack([jnp.int32(map2d_lib.OBSTACLE), jnp.int32(map2d_lib.EXPLORED),
                              map2d_lib.FIRST_CLASS + obs["goal"].astype(jnp.int32)])
        layers = _window_channels(obs["map2d"], corner, win, cfg.pool, channels, class_max=class_max)
        obstacle, explored = layers[0] > 0, layers[1] > 0
        target = _goal_cells(layers[2], layers[3] if cfg.goal_must_lead else None, cfg.object_threshold)
        votes = carry.votes
        if cfg.goal_votes:
            votes_win = _count_votes(crop(carry.votes), obs, pose, corner, win, cfg.pool, camera, map_cfg)
            votes = _paste(carry.votes, votes_win, corner)
            target = target & (votes_win >= cfg.goal_votes)
        if cfg.verify_goal_pixels or keep_rejected:
            rejected_win = crop(carry.rejected)
            target = target & ~rejected_win
        if not seek_goal:
            target = jnp.zeros_like(target)

        traversable = _traversable_cells(obstacle, blocked_win, inflate)
        if remember_stalls:
            stalls_win = crop(carry.stalls)
            traversable = traversable & ~stalls_win
        if cfg.squeeze_steps:
            narrow = _squeeze_cells(obstacle, blocked_win, inflate, carry.tight if cfg.squeeze_tight else None)
            traversable = jnp.where(carry.squeeze > 0, narrow, traversable)
        near_agent = _cells_within(window_rc, win, 1)
        traversable = traversable | near_agent  # the map may mark the agent's own cell after a scrape

        seen_object = jnp.any(target)
        walls = obstacle & (layers[3] < cfg.object_threshold) if cfg.walls_bound_approach else None
        object_goal = _approach_cells(target, approach, cfg.approach_shape, walls) & traversable
        if mode == "fbe":
            explore_goal = frontier_cells(traversable & explored, explored)
            carry_goal, age = carry.goal, carry.age
        elif mode == "goal":
            explore_goal = _goal_in_window(carry.goal, corner, win)
            carry_goal, age = carry.goal, carry.age + 1
        else:
            carry_goal, age, explore_goal = _random_goal(key, traversable, carry.goal, carry.age, agent_rc, corner,
                                                         cell, cfg.resample_every)
        sources = jnp.where(seen_object, object_goal, explore_goal)
        sources = jnp.where(jnp.any(sources), sources, near_agent)  # nothing to do: stay put (turn)
        # Only the cells the local policy looks at (one step around the agent) must be exact.
        watch = _cells_within(window_rc, win, reach) & traversable
        solve = functools.partial(geodesic_distance, traversable, sources, cell_size=cell, max_iters=cfg.max_iters,
                                  check_every=cfg.plan_check_every, watch=watch, compact=cfg.compact_planning,
                                  shrink=cfg.plan_stage_shrink, crops=crops)
        agent_cell = jnp.floor(window_rc).astype(jnp.int32)
        if keep_plans or reuse:
            plan_rc = agent_rc - carry.plan_corner
            replan = jnp.ones((), bool)
            if keep_plans:
                redrawn = (age == 0) if mode == "random" else jnp.zeros((), bool)  # Random Sample drew a goal
                replan = start | _needs_replan(carry.plan_age, cfg.replan_every, seen_object, carry.squeeze, redrawn,
                                               _local_change(traversable, carry.plan_traversable, window_rc, plan_rc,
                                                             reach),
                                               steer(carry.plan, plan_rc, pose[2], local))
            solve_now = replan
            if reuse:
                solve_now = replan & ~_same_solve(traversable, sources, agent_cell, carry.plan_traversable,
                                                  carry.plan_sources, carry.plan_cell)
            field = jnp.where(solve_now, solve(active=solve_now), carry.plan)
            field_rc = jnp.where(replan, window_rc, plan_rc)
            plan = (field, jnp.where(replan, corner, carry.plan_corner),
                    jnp.where(replan, traversable, carry.plan_traversable), jnp.where(replan, 0, carry.plan_age + 1))
            plan_inputs = (jnp.where(replan, sources, carry.plan_sources) if reuse else carry.plan_sources,
                           jnp.where(replan, agent_cell, carry.plan_cell))
        else:
            field, field_rc = solve(), window_rc
            plan = (carry.plan, carry.plan_corner, carry.plan_traversable, carry.plan_age)
            plan_inputs = (carry.plan_sources, carry.plan_cell)
        action, reached, stalled = steer(field, field_rc, pose[2], local)

        unreachable = jnp.zeros((), bool)
        if mode == "random" and cfg.redraw_unreachable:
            unreachable, age, stalled = _redraw_unreachable(field, field_rc, seen_object, age, stalled,
                                                            carry.unreachable, cfg.resample_every)
        stalls = carry.stalls
        if remember_stalls:
            stalls_win = _mark_stall(stalls_win, stalled, carry.squeeze, _cells_within(window_rc, win, inflate))
            stalls = _paste(carry.stalls, stalls_win, corner)
        squeeze, tight = carry.squeeze, carry.tight
        if cfg.squeeze_steps:
            squeeze, tight = _squeeze_countdown(stalled, carry.squeeze, carry.tight, cfg.squeeze_steps,
                                                cfg.squeeze_tight)
        if mode in ("fbe", "goal") and cfg.spin_at_frontier:
            action = _spin_at_frontier(action, reached, seen_object)

        faced, error = _nearest_goal_cell(target, window_rc, pose[2])
        at_object = seen_object & reached
        facing = jnp.abs(error) <= stop_angle
        rejected, confirmations = carry.rejected, jnp.zeros((), jnp.int32)
        if cfg.verify_goal_pixels:
            confirmed = _frame_confirms_goal(obs["labels"], obs["depth"].reshape(obs["labels"].shape), obs["goal"],
                                             cfg.verify_goal_pixels, cfg.verify_max_depth, cfg.verify_goal_share,
                                             cfg.verify_share_margin)
            confirmations, facing_action, refuted = _check_before_stop(confirmed, at_object, facing,
                                                                       carry.confirmations, cfg.verify_frames)
            rejected_win = _reject_faced_goal(rejected_win, refuted, target, faced, approach)
            rejected = _paste(carry.rejected, rejected_win, corner)
        else:
            facing_action = motion.STOP
        action = _face_and_stop(action, at_object, facing, error, facing_action)
        new_carry = ModularState(blocked=_paste(carry.blocked, blocked_win, corner), rejected=rejected,
                                 goal=carry_goal, age=age, squeeze=squeeze, tight=tight, unreachable=unreachable,
                                 confirmations=confirmations, votes=votes, stalls=stalls, last_xy=pose[:2],
                                 last_action=action, plan=plan[0], plan_corner=plan[1], plan_traversable=plan[2],
                                 plan_age=plan[3], plan_sources=plan_inputs[0], plan_cell=plan_inputs[1])
        return new_carry, action

    return Agent(mode, init, act, dataclasses.asdict(cfg), reads_cloud=False)  # M2D and labels only


def set_goal(carry: ModularState, map_cell: jax.Array, pool: int) -> ModularState:
    """A 'goal'-mode carry heading for the 2-D map cell ``map_cell`` (2,) (5 cm cells) from now
    on (``pool``: the agent's ``ModularConfig.pool``)."""
    return carry.replace(goal=(jnp.asarray(map_cell, jnp.int32) // pool).astype(jnp.int32),
                         age=jnp.zeros((), jnp.int32))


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
