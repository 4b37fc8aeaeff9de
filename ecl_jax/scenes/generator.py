"""Procedural houses: a floor plan by binary space partition (or a hallway with the two
sides partitioned), walls with doors, and furniture placed by room-type co-occurrence
priors.

Everything is drawn from one ``numpy.random.Generator`` seeded by ``seed``, so
``generate_house(seed, config)`` is a pure function of its arguments.

Connectivity: with ``layout="bsp"`` the plan is a BSP tree; at every split at least one
door is cut through the split wall between a room on each side, so by induction every
room reaches every other. With ``layout="corridor"`` every room that borders the hallway
gets a door onto it, and doors through the partitions' walls are added (in random order)
wherever they join two parts not yet joined, until the plan is one part. Furniture keeps
out of a clearance zone at each door, and a final check on the navigation grid removes
any piece (newest first: clutter before furniture) that would cut a room off.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ecl_jax.scenes import furniture
from ecl_jax.scenes.classes import class_id
from ecl_jax.scenes.config import HouseConfig
from ecl_jax.scenes.house import GEOM_TYPES, Door, GeomBuilder, House, ObjectInstance, Room

_MAX_PLAN_TRIES = 200
_DOOR_END_CLEARANCE = 0.25  # metres between a door and the perpendicular wall
_DOOR_ZONE_DEPTH = 0.9  # metres kept free of furniture on each side of a door
_GAP = 0.06  # metres between pieces of furniture

# Room-type priors: (category, probability, min count, max count, placement).
# Placement: "wall" backs onto a wall, "corner" a wall near a corner, "free"
# anywhere with a random heading, "center" near the room centre, "tv" on a low
# cabinet against a wall, "dining" a table with chairs around it.
ROOM_PRIORS: dict[str, list[tuple[str, float, int, int, str]]] = {
    "living_room": [("couch", 1.0, 1, 2, "wall"), ("tv", 0.9, 1, 1, "tv"), ("table", 0.6, 1, 1, "center_low"),
                    ("potted_plant", 0.8, 1, 2, "corner"), ("chair", 0.5, 1, 2, "free"),
                    ("shelf", 0.5, 1, 1, "wall"), ("lamp", 0.5, 1, 1, "corner")],
    "bedroom": [("bed", 1.0, 1, 1, "wall"), ("cabinet", 0.7, 1, 2, "wall"), ("tv", 0.3, 1, 1, "tv"),
                ("potted_plant", 0.4, 1, 1, "corner"), ("chair", 0.4, 1, 1, "free"),
                ("lamp", 0.4, 1, 1, "corner"), ("shelf", 0.3, 1, 1, "wall")],
    "bathroom": [("toilet", 1.0, 1, 1, "wall"), ("sink", 0.9, 1, 1, "wall"), ("bathtub", 0.5, 1, 1, "wall"),
                 ("cabinet", 0.3, 1, 1, "wall"), ("potted_plant", 0.2, 1, 1, "corner")],
    "kitchen": [("dining", 1.0, 1, 1, "dining"), ("refrigerator", 0.9, 1, 1, "wall"),
                ("cabinet", 0.9, 1, 3, "wall"), ("sink", 0.6, 1, 1, "wall"), ("potted_plant", 0.4, 1, 1, "corner")],
    "office": [("table", 1.0, 1, 1, "desk"), ("shelf", 0.8, 1, 2, "wall"), ("cabinet", 0.4, 1, 1, "wall"),
               ("potted_plant", 0.6, 1, 1, "corner"), ("lamp", 0.5, 1, 1, "corner"), ("couch", 0.2, 1, 1, "wall")],
    "corridor": [("potted_plant", 0.7, 1, 2, "corner"), ("cabinet", 0.3, 1, 1, "wall"), ("shelf", 0.2, 1, 1, "wall")],
}
_ROOM_TYPE_ORDER = ("living_room", "bedroom", "bathroom", "kitchen", "bedroom", "office", "bathroom",
                    "bedroom", "office", "bedroom", "bathroom", "office", "bedroom", "bathroom", "office")
_CORRIDOR_BRANCH_LEAVES = 9  # room rectangles from which a hallway may get a branch
_BAND_TRIES = 20  # partitions of one side of the hallway tried before the plan is drawn again
_SURFACE_CLUTTER_SHARE = 0.55  # clutter on tables, cabinets and shelves (the rest on the floor)
_CLUTTER_CLEARANCE = 0.45  # metres of free floor kept between floor clutter and other pieces


@dataclasses.dataclass
class _Rect:
    xmin: float
    ymin: float
    xmax: float
    ymax: float

    @property
    def w(self) -> float:
        return self.xmax - self.xmin

    @property
    def d(self) -> float:
        return self.ymax - self.ymin


@dataclasses.dataclass
class _Split:
    axis: int  # 0: split line along x (constant y); 1: along y (constant x)
    line: float
    lo: float
    hi: float
    left: list[int]  # leaf indices on the low side
    right: list[int]


def _plan(rng: np.random.Generator, cfg: HouseConfig):
    """Room rectangles and BSP split lines, or None if this draw failed."""
    n = int(rng.integers(cfg.min_rooms, cfg.max_rooms + 1))
    area = float(np.sum(rng.uniform(*cfg.room_area, size=n)))
    aspect = rng.uniform(1.0, 1.7)
    width = min(np.sqrt(area * aspect), cfg.max_extent)
    depth = min(area / width, cfg.max_extent)
    if rng.uniform() < 0.5:
        width, depth = depth, width
    leaves: list[_Rect] = []
    splits: list[_Split] = []
    if _bsp(rng, cfg, _Rect(0.0, 0.0, float(width), float(depth)), n, leaves, splits) is None:
        return None
    return leaves, splits


def _bsp(rng, cfg: HouseConfig, rect: _Rect, k: int, leaves: list[_Rect], splits: list[_Split]) -> "list[int] | None":
    """Cuts ``rect`` into ``k`` leaves (appended to ``leaves``, their split walls to
    ``splits``); their indices, or None when a leaf came out narrower than ``min_room_side``."""
    if k == 1:
        if min(rect.w, rect.d) < cfg.min_room_side:
            return None
        leaves.append(rect)
        return [len(leaves) - 1]
    axis = 1 if rect.w > rect.d * rng.uniform(0.8, 1.25) else 0
    length = rect.w if axis == 1 else rect.d
    k_low = int(rng.integers(1, k))
    frac = np.clip(k_low / k + rng.uniform(-0.12, 0.12), 0.15, 0.85)
    cut = (rect.xmin if axis == 1 else rect.ymin) + frac * length
    if axis == 1:
        low, high = _Rect(rect.xmin, rect.ymin, cut, rect.ymax), _Rect(cut, rect.ymin, rect.xmax, rect.ymax)
    else:
        low, high = _Rect(rect.xmin, rect.ymin, rect.xmax, cut), _Rect(rect.xmin, cut, rect.xmax, rect.ymax)
    left = _bsp(rng, cfg, low, k_low, leaves, splits)
    right = _bsp(rng, cfg, high, k - k_low, leaves, splits) if left is not None else None
    if right is None:
        return None
    span = (rect.ymin, rect.ymax) if axis == 1 else (rect.xmin, rect.xmax)
    splits.append(_Split(0 if axis == 0 else 1, cut, span[0], span[1], left, right))
    return left + right


def _touching_interval(rect: _Rect, split: _Split) -> "tuple[float, float] | None":
    """The part of the split line that ``rect`` borders, or None."""
    eps = 1e-6
    if split.axis == 0:  # line y = const
        if abs(rect.ymin - split.line) > eps and abs(rect.ymax - split.line) > eps:
            return None
        return rect.xmin, rect.xmax
    if abs(rect.xmin - split.line) > eps and abs(rect.xmax - split.line) > eps:
        return None
    return rect.ymin, rect.ymax


def _doors(rng, cfg: HouseConfig, leaves: list[_Rect], splits: list[_Split]) -> "list[Door] | None":
    doors: list[Door] = []
    for sp in splits:
        candidates = []
        for a in sp.left:
            ia = _touching_interval(leaves[a], sp)
            if ia is None:
                continue
            for b in sp.right:
                ib = _touching_interval(leaves[b], sp)
                if ib is None:
                    continue
                lo, hi = max(ia[0], ib[0]), min(ia[1], ib[1])
                if hi - lo >= cfg.door_width[0] + 2 * _DOOR_END_CLEARANCE:
                    candidates.append((a, b, lo, hi))
        if not candidates:
            return None
        order = rng.permutation(len(candidates))
        n_doors = 1 + int(len(candidates) > 1 and rng.uniform() < cfg.extra_door_prob)
        for ci in order[:n_doors]:
            a, b, lo, hi = candidates[ci]
            width = min(rng.uniform(*cfg.door_width), hi - lo - 2 * _DOOR_END_CLEARANCE)
            start = rng.uniform(lo + _DOOR_END_CLEARANCE, hi - _DOOR_END_CLEARANCE - width)
            doors.append(Door(a, b, sp.axis, sp.line, float(start), float(start + width)))
    return doors


@dataclasses.dataclass
class _CorridorPlan:
    """A hallway plan: room rectangles (``leaves``), the walls between them (``splits``),
    which leaves are the hallway, and the openings (doors over a whole shared wall) that
    join the hallway's branch to it and the two arms of each L-shaped room."""

    leaves: list[_Rect]
    splits: list[_Split]
    corridor: list[int]
    openings: list[Door]


def _plan_corridor(rng, cfg: HouseConfig) -> "_CorridorPlan | None":
    """A hallway along the house's long side (x), a branch off it across the north side in
    larger houses, each side cut into rooms by BSP; None if this draw failed."""
    n_rooms = int(rng.integers(cfg.min_rooms, cfg.max_rooms + 1))  # the hallway counts as one
    n_l = min(int(rng.integers(cfg.l_rooms[0], cfg.l_rooms[1] + 1)), (n_rooms - 1) // 2)
    leaves_wanted = n_rooms - 1 + n_l
    c = float(rng.uniform(*cfg.corridor_width))
    area = float(np.sum(rng.uniform(*cfg.room_area, size=leaves_wanted)))
    aspect = float(rng.uniform(1.3, 1.9))
    width = np.sqrt(area * aspect)
    area += c * width  # the hallway's own floor
    if cfg.floor_area is not None:
        area = float(np.clip(area, *cfg.floor_area))
    diagonal = np.sqrt(2.0) * cfg.map_reach
    if diagonal:  # diagonal^2 = area (aspect + 1 / aspect)
        area = min(area, 0.99 * diagonal ** 2 / (aspect + 1.0 / aspect))
    width = max(min(np.sqrt(area * aspect), cfg.max_extent), cfg.min_long_side)
    depth = area / width
    if depth > cfg.max_extent or depth > width or (diagonal and np.hypot(width, depth) > diagonal):
        return None
    side = depth - c
    south = float(side * rng.uniform(0.4, 0.6))
    north = side - south
    if min(south, north) < cfg.min_room_side:
        return None
    branch = leaves_wanted >= _CORRIDOR_BRANCH_LEAVES and rng.uniform() < 0.7
    leaves: list[_Rect] = []
    splits: list[_Split] = []
    y0, y1 = south, south + c
    bands = [_Rect(0.0, 0.0, width, y0)]
    if branch:
        bx = float(width * rng.uniform(0.35, 0.6))
        bands += [_Rect(0.0, y1, bx, depth), _Rect(bx + c, y1, width, depth)]
    else:
        bands.append(_Rect(0.0, y1, width, depth))
    # Rectangles per side in proportion to its floor (at least one each).
    areas = np.array([b.w * b.d for b in bands])
    if leaves_wanted < len(bands):
        return None
    counts = np.ones(len(bands), int)
    for _ in range(leaves_wanted - len(bands)):
        counts[int(np.argmax(areas / counts * rng.uniform(0.85, 1.15, len(bands))))] += 1
    band_leaves = []
    for band, k in zip(bands, counts):
        for _ in range(_BAND_TRIES):  # a long band in many rooms often leaves one too narrow
            n_leaves, n_splits = len(leaves), len(splits)
            got = _bsp(rng, cfg, band, int(k), leaves, splits)
            if got is not None:
                break
            del leaves[n_leaves:], splits[n_splits:]
        else:
            return None
        band_leaves.append(got)
    spine = len(leaves)
    leaves.append(_Rect(0.0, y0, width, y1))
    corridor = [spine]
    north_leaves = [i for got in band_leaves[1:] for i in got]
    splits.append(_Split(0, y0, 0.0, width, band_leaves[0], [spine]))
    openings: list[Door] = []
    if branch:
        arm = len(leaves)
        leaves.append(_Rect(bx, y1, bx + c, depth))
        corridor.append(arm)
        splits.append(_Split(0, y1, 0.0, width, [spine], north_leaves + [arm]))
        splits.append(_Split(1, bx, y1, depth, band_leaves[1], [arm]))
        splits.append(_Split(1, bx + c, y1, depth, [arm], band_leaves[2]))
        openings.append(Door(spine, arm, 0, y1, bx, bx + c))
    else:
        splits.append(_Split(0, y1, 0.0, width, [spine], north_leaves))
    # L-shaped rooms: two rectangles across a partition wall where one's whole side lies along
    # the other's, flush with it at one end (flush at neither end the union is a T, at both a
    # rectangle).
    candidates = []
    for sp in splits:
        for a in sp.left:
            for b in sp.right:
                ia, ib = _touching_interval(leaves[a], sp), _touching_interval(leaves[b], sp)
                if a in corridor or b in corridor or ia is None or ib is None:
                    continue
                lo, hi = max(ia[0], ib[0]), min(ia[1], ib[1])
                if hi - lo < cfg.min_room_side:
                    continue
                full = [abs(i[0] - lo) < 1e-6 and abs(i[1] - hi) < 1e-6 for i in (ia, ib)]
                flush = [abs(i[0] - lo) < 1e-6 or abs(i[1] - hi) < 1e-6 for i in (ia, ib)]
                if full[0] != full[1] and all(flush):
                    candidates.append(Door(a, b, sp.axis, sp.line, float(lo), float(hi)))
    used: set[int] = set()
    for ci in rng.permutation(len(candidates)) if candidates else []:
        door = candidates[ci]
        if len(openings) - len(corridor) + 1 >= n_l or door.room_a in used or door.room_b in used:
            continue
        area_l = leaves[door.room_a].w * leaves[door.room_a].d + leaves[door.room_b].w * leaves[door.room_b].d
        if area_l > 2.0 * cfg.room_area[1]:
            continue
        used.update((door.room_a, door.room_b))
        openings.append(door)
    n_l_made = len(openings) - (len(corridor) - 1)
    if n_l_made < cfg.l_rooms[0] or not cfg.min_rooms <= len(leaves) - len(openings) <= cfg.max_rooms:
        return None
    return _CorridorPlan(leaves, splits, corridor, openings)


def _door_width(rng, cfg: HouseConfig, room: float) -> float:
    """A door's width: ``door_width[0]`` with ``narrow_door_prob``, else uniform; at most ``room``."""
    narrow = cfg.narrow_door_prob > 0 and rng.uniform() < cfg.narrow_door_prob
    return min(cfg.door_width[0] if narrow else rng.uniform(*cfg.door_width), room)


def _corridor_doors(rng, cfg: HouseConfig, plan: _CorridorPlan) -> "list[Door] | None":
    """The openings, a door onto the hallway for a share ``hallway_door_prob`` of the rooms
    bordering it, doors through the partitions wherever they join two parts of the plan not yet
    joined (with ``extra_door_prob`` where they are), then a hallway door for any room still
    apart; None if the plan stays in parts."""
    leaves, corridor = plan.leaves, set(plan.corridor)
    parent = list(range(len(leaves)))

    def root(i):
        while parent[i] != i:
            i = parent[i]
        return i

    def join(a, b) -> bool:
        ra, rb = root(a), root(b)
        parent[ra] = rb
        return ra != rb

    doors = list(plan.openings)
    for door in doors:
        join(door.room_a, door.room_b)
    hallway, inner = [], []
    for sp in plan.splits:
        for a in sp.left:
            for b in sp.right:
                ia, ib = _touching_interval(leaves[a], sp), _touching_interval(leaves[b], sp)
                if ia is None or ib is None or (a in corridor and b in corridor):
                    continue
                lo, hi = max(ia[0], ib[0]), min(ia[1], ib[1])
                if hi - lo >= cfg.door_width[0] + 2 * _DOOR_END_CLEARANCE:
                    (hallway if (a in corridor or b in corridor) else inner).append((a, b, sp, lo, hi))
    rng.shuffle(hallway)
    rng.shuffle(inner)

    def cut(a, b, sp, lo, hi):
        width = _door_width(rng, cfg, hi - lo - 2 * _DOOR_END_CLEARANCE)
        start = rng.uniform(lo + _DOOR_END_CLEARANCE, hi - _DOOR_END_CLEARANCE - width)
        doors.append(Door(a, b, sp.axis, sp.line, float(start), float(start + width)))

    for a, b, sp, lo, hi in hallway:  # one door onto the hallway per room, for most rooms
        if root(a) != root(b) and rng.uniform() < cfg.hallway_door_prob:
            join(a, b)
            cut(a, b, sp, lo, hi)
    for a, b, sp, lo, hi in inner:
        if root(a) != root(b) or rng.uniform() < cfg.extra_door_prob:
            join(a, b)
            cut(a, b, sp, lo, hi)
    for a, b, sp, lo, hi in hallway:  # rooms the partitions left apart open onto the hallway after all
        if join(a, b):
            cut(a, b, sp, lo, hi)
    if len({root(i) for i in range(len(leaves))}) > 1:
        return None
    return doors


def _assign_room_types(rng, leaves: list[_Rect]) -> list[str]:
    n = len(leaves)
    types = [""] * n
    remaining = list(range(n))
    for i in remaining[:]:
        r = leaves[i]
        if n >= 4 and max(r.w, r.d) / min(r.w, r.d) >= 2.4 and min(r.w, r.d) <= 3.0 and "corridor" not in types:
            types[i] = "corridor"
            remaining.remove(i)
    _types_by_area(rng, [leaves[i].w * leaves[i].d for i in range(n)], remaining, types)
    return types


def _types_by_area(rng, areas: list[float], remaining: list[int], types: list[str]) -> None:
    """Fills ``types[i]`` for the ``remaining`` indices from their ``areas``."""
    wanted = list(_ROOM_TYPE_ORDER[: len(remaining)])
    by_area = sorted(remaining, key=lambda i: -areas[i])
    # Largest room: living room; smallest rooms: bathrooms; the rest shuffled.
    if "living_room" in wanted:
        types[by_area[0]] = "living_room"
        wanted.remove("living_room")
        by_area = by_area[1:]
    n_bath = wanted.count("bathroom")
    for i in by_area[len(by_area) - n_bath:]:
        types[i] = "bathroom"
    wanted = [t for t in wanted if t != "bathroom"]
    rest = by_area[: len(by_area) - n_bath]
    for i, t in zip(rest, rng.permutation(np.array(wanted, dtype=object)) if wanted else []):
        types[i] = str(t)


def _corridor_room_types(rng, plan: _CorridorPlan) -> tuple[list[str], list[str]]:
    """(room type of each leaf, the type whose priors furnish it). The hallway's leaves are
    ``corridor``; the other rooms (an L-shaped room counts once, by its whole area) get types
    by area; the smaller arm of an L is furnished as a corridor (sparsely), so that an L
    room holds one room's furniture."""
    leaves = plan.leaves
    region = list(range(len(leaves)))
    for door in plan.openings:
        a, b = sorted((door.room_a, door.room_b))
        region = [a if r == b else r for r in region]
    area = {r: 0.0 for r in region}
    for i, r in enumerate(region):
        area[r] += leaves[i].w * leaves[i].d
    heads = sorted(area)
    hallway = {region[i] for i in plan.corridor}
    types_of = {r: "corridor" for r in hallway}
    rooms = [r for r in heads if r not in hallway]
    by_index = [""] * len(heads)
    _types_by_area(rng, [area[r] for r in heads], [heads.index(r) for r in rooms], by_index)
    types_of.update({r: by_index[heads.index(r)] for r in rooms})
    types = [types_of[r] for r in region]
    furnish = list(types)
    for i, r in enumerate(region):
        arms = [j for j in range(len(leaves)) if region[j] == r]
        if r not in hallway and len(arms) > 1 and leaves[i].w * leaves[i].d < max(leaves[j].w * leaves[j].d for j in arms):
            furnish[i] = "corridor"
    return types, furnish


def _wall_geoms(builder: GeomBuilder, cfg, bounds, splits, doors, height, wall_rgba, rng):
    t = cfg.wall_thickness
    wall = class_id("wall")
    xmin, ymin, xmax, ymax = bounds
    lines = [(0, ymin, xmin - t / 2, xmax + t / 2), (0, ymax, xmin - t / 2, xmax + t / 2),
             (1, xmin, ymin - t / 2, ymax + t / 2), (1, xmax, ymin - t / 2, ymax + t / 2)]
    lines += [(sp.axis, sp.line, sp.lo - t / 2, sp.hi + t / 2) for sp in splits]
    for axis, line, lo, hi in lines:
        holes = sorted((d.lo, d.hi) for d in doors if d.axis == axis and abs(d.line - line) < 1e-6 and lo < d.lo < hi)
        cursor = lo
        segments = []
        for h_lo, h_hi in holes:
            segments.append((cursor, h_lo))
            cursor = h_hi
        segments.append((cursor, hi))
        for s_lo, s_hi in segments:
            if s_hi - s_lo < 1e-3:
                continue
            mid, half = 0.5 * (s_lo + s_hi), 0.5 * (s_hi - s_lo)
            pos = (mid, line, height / 2) if axis == 0 else (line, mid, height / 2)
            size = (half, t / 2, height / 2) if axis == 0 else (t / 2, half, height / 2)
            builder.add("box", size, pos, wall, 0, wall_rgba)
        for h_lo, h_hi in holes:  # lintel above the opening
            mid, half = 0.5 * (h_lo + h_hi), 0.5 * (h_hi - h_lo)
            zc, zh = 0.5 * (cfg.door_height + height), 0.5 * (height - cfg.door_height)
            pos = (mid, line, zc) if axis == 0 else (line, mid, zc)
            size = (half, t / 2, zh) if axis == 0 else (t / 2, half, zh)
            builder.add("box", size, pos, wall, 0, wall_rgba)


class _Furnisher:
    """Places furniture room by room, keeping footprints apart and doors clear."""

    def __init__(self, rng, cfg: HouseConfig, rooms: list[Room], doors: list[Door],
                 quota: "dict[str, int] | None" = None):
        self.rng, self.cfg, self.rooms = rng, cfg, rooms
        # Instances each goal category may still get (``goal_instances``); None: no bound.
        self.quota = quota
        self.blocked: list[tuple[float, float, float, float]] = []  # axis-aligned boxes
        t = cfg.wall_thickness
        half_w = _DOOR_ZONE_DEPTH
        for d in doors:
            if d.axis == 0:
                self.blocked.append((d.lo - 0.15, d.line - half_w, d.hi + 0.15, d.line + half_w))
            else:
                self.blocked.append((d.line - half_w, d.lo - 0.15, d.line + half_w, d.hi + 0.15))
        self.inset = t / 2 + 0.02
        self.placed: list[tuple[str, furniture.Template, float, float, float, int]] = []

    def _aabb(self, tpl, x, y, yaw, gap=_GAP):
        hx, hy = tpl.half_extents
        c, s = abs(np.cos(yaw)), abs(np.sin(yaw))
        ex, ey = c * hx + s * hy, s * hx + c * hy
        return (x - ex - gap, y - ey - gap, x + ex + gap, y + ey + gap)

    def _fits(self, room: Room, box) -> bool:
        x0, y0, x1, y1 = box
        r = (room.xmin + self.inset - _GAP, room.ymin + self.inset - _GAP, room.xmax - self.inset + _GAP, room.ymax - self.inset + _GAP)
        if x0 < r[0] - 1e-9 or y0 < r[1] - 1e-9 or x1 > r[2] + 1e-9 or y1 > r[3] + 1e-9:
            return False
        return all(x1 <= b[0] or b[2] <= x0 or y1 <= b[1] or b[3] <= y0 for b in self.blocked)

    def _allowed(self, category: str) -> bool:
        return self.quota is None or self.quota.get(category, 1) > 0

    def _commit(self, category, tpl, x, y, yaw, room_index):
        if self.quota is not None and category in self.quota:
            self.quota[category] -= 1
        self.blocked.append(self._aabb(tpl, x, y, yaw))
        self.placed.append((category, tpl, x, y, yaw, room_index))

    def _wall_pose(self, room: Room, tpl, corner: bool):
        """A pose with the template's back against a random wall of ``room``."""
        side = int(self.rng.integers(4))
        hx, hy = tpl.half_extents
        along_lo = (room.xmin if side in (0, 1) else room.ymin) + self.inset + hy
        along_hi = (room.xmax if side in (0, 1) else room.ymax) - self.inset - hy
        if along_hi < along_lo:
            return None
        if corner:
            u = along_lo if self.rng.uniform() < 0.5 else along_hi
        else:
            u = self.rng.uniform(along_lo, along_hi)
        if side == 0:  # south wall, facing +y
            return u, room.ymin + self.inset + hx, np.pi / 2
        if side == 1:  # north wall, facing -y
            return u, room.ymax - self.inset - hx, -np.pi / 2
        if side == 2:  # west wall, facing +x
            return room.xmin + self.inset + hx, u, 0.0
        return room.xmax - self.inset - hx, u, np.pi  # east wall, facing -x

    def try_place(self, category: str, room_index: int, mode: str, tries: int = 40) -> bool:
        room = self.rooms[room_index]
        rng = self.rng
        if not self._allowed("tv" if mode == "tv" else category):
            return False
        for _ in range(tries):
            if mode == "tv":
                stand = furniture.cabinet(rng, height=float(rng.uniform(0.45, 0.6)))
                stand.surfaces = []  # the tv stands on it
                pose = self._wall_pose(room, stand, corner=False)
                if pose is None:
                    continue
                x, y, yaw = pose
                if not self._fits(room, self._aabb(stand, x, y, yaw)):
                    continue
                tpl = furniture.tv(rng, base_z=stand.height, max_width=2 * stand.half_extents[1] - 0.02)
                back = stand.half_extents[0] - tpl.half_extents[0] - 0.02
                tx, ty = x - back * np.cos(yaw), y - back * np.sin(yaw)
                self._commit("cabinet", stand, x, y, yaw, room_index)
                self.placed.append(("tv", tpl, tx, ty, yaw, room_index))
                if self.quota is not None and "tv" in self.quota:
                    self.quota["tv"] -= 1
                return True
            if mode == "dining" or mode == "desk":
                tpl = furniture.table(rng)
                if mode == "desk":
                    pose = self._wall_pose(room, tpl, corner=False)
                    if pose is None:
                        continue
                    x, y, yaw = pose
                else:
                    cx, cy = room.center
                    x, y = cx + rng.uniform(-0.5, 0.5), cy + rng.uniform(-0.5, 0.5)
                    yaw = float(rng.choice([0.0, np.pi / 2]))
                if not self._fits(room, self._aabb(tpl, x, y, yaw)):
                    continue
                self._commit("table", tpl, x, y, yaw, room_index)
                self._chairs_around(tpl, x, y, yaw, room_index, desk=mode == "desk")
                return True
            tpl = furniture.TEMPLATES[category](rng) if mode != "center_low" else furniture.table(rng, low=True)
            if mode in ("wall", "corner"):
                pose = self._wall_pose(room, tpl, corner=mode == "corner")
                if pose is None:
                    continue
                x, y, yaw = pose
            elif mode == "center_low":
                cx, cy = room.center
                x, y = cx + rng.uniform(-0.8, 0.8), cy + rng.uniform(-0.8, 0.8)
                yaw = float(rng.choice([0.0, np.pi / 2]))
            else:  # free
                m = self.inset + 0.3 + max(tpl.half_extents)
                if room.xmax - room.xmin < 2 * m or room.ymax - room.ymin < 2 * m:
                    return False
                x, y = rng.uniform(room.xmin + m, room.xmax - m), rng.uniform(room.ymin + m, room.ymax - m)
                yaw = float(rng.uniform(-np.pi, np.pi))
            if self._fits(room, self._aabb(tpl, x, y, yaw)):
                self._commit(category, tpl, x, y, yaw, room_index)
                return True
        return False

    def _chairs_around(self, tpl, x, y, yaw, room_index, desk: bool):
        """Chairs facing the table: along its long sides (and ends), or one at a desk."""
        hx, hy = tpl.half_extents
        c, s = np.cos(yaw), np.sin(yaw)
        slots = [(hx, 0.0, np.pi)] if desk else []
        if not desk:
            n_side = 1 if hy < 0.6 else 2
            for k in range(n_side):
                off = 0.0 if n_side == 1 else (-0.5 + k) * hy
                slots += [(hx, off, np.pi), (-hx, off, 0.0)]
            slots += [(0.0, hy, -np.pi / 2), (0.0, -hy, np.pi / 2)]
        for lx, ly, face in slots:
            if not desk and self.rng.uniform() < 0.25:
                continue
            if not self._allowed("chair"):
                return
            chair = furniture.chair(self.rng)
            push = chair.half_extents[0] + 2 * _GAP + 0.01
            dx, dy = (lx + np.sign(lx) * push, ly) if lx != 0 else (lx, ly + np.sign(ly) * push)
            wx, wy = x + c * dx - s * dy, y + s * dx + c * dy
            cyaw = yaw + face
            if self._fits(self.rooms[room_index], self._aabb(chair, wx, wy, cyaw)):
                self._commit("chair", chair, wx, wy, cyaw, room_index)

    def furnish(self, room_types: list[str], order: "list[int] | None" = None) -> None:
        """Furnishes room ``i`` by the priors of ``room_types[i]``, rooms in ``order``
        (default: index order)."""
        allowed = set(self.cfg.categories)
        for room_index in range(len(room_types)) if order is None else order:
            room_type = room_types[room_index]
            for category, prob, lo, hi, mode in ROOM_PRIORS[room_type]:
                needed = {"dining": ("table",), "desk": ("table",), "tv": ("tv", "cabinet")}.get(mode, (category,))
                if mode == "center_low":
                    needed = ("table",)
                if not all(c in allowed for c in needed):
                    continue
                if self.rng.uniform() >= min(1.0, prob * self.cfg.furniture_density):
                    continue
                count = int(self.rng.integers(lo, hi + 1))
                if self.cfg.furniture_density > 1.0:
                    count = int(round(count * self.cfg.furniture_density))
                for _ in range(count):
                    self.try_place(category, room_index, mode)
        if "chair" not in allowed:
            self.placed = [p for p in self.placed if p[0] != "chair"]

    def clutter(self, order: list[int]) -> None:
        """Small unlabelled objects, ``clutter_density`` per m^2 of each room (Poisson): a
        share on the tops of its tables, cabinets and shelves, the rest on the floor, mostly
        against a wall. Floor pieces keep to the free floor (doors clear), surface pieces
        apart from each other on their surface."""
        rng = self.rng
        on_surface: dict[tuple[int, int], list[tuple[float, float, float]]] = {}  # (piece, surface) -> discs
        for room_index in order:
            room = self.rooms[room_index]
            tops = [(p, k) for p, (_, tpl, *_rest, r) in enumerate(self.placed) if r == room_index
                    for k in range(len(tpl.surfaces))]
            for _ in range(int(rng.poisson(self.cfg.clutter_density * room.area))):
                if tops and rng.uniform() < _SURFACE_CLUTTER_SHARE:
                    self._clutter_on_surface(tops[int(rng.integers(len(tops)))], on_surface)
                else:
                    self._clutter_on_floor(room_index)

    def _clutter_on_surface(self, top, on_surface) -> None:
        rng = self.rng
        piece, k = top
        _, host, hx, hy, hyaw, room_index = self.placed[piece]
        surface = host.surfaces[k]
        tpl = furniture.clutter(rng, on_floor=False, base_z=surface.z, max_height=0.85 * surface.clearance,
                                max_half=min(surface.hx, surface.hy))
        if tpl is None:
            return
        r = tpl.half_extents[0]
        u, v = rng.uniform(-surface.hx + r, surface.hx - r), rng.uniform(-surface.hy + r, surface.hy - r)
        discs = on_surface.setdefault(top, [])
        if any(np.hypot(u - a, v - b) < r + q + 0.02 for a, b, q in discs):
            return
        discs.append((u, v, r))
        c, s = np.cos(hyaw), np.sin(hyaw)
        self.placed.append(("clutter", tpl, hx + c * u - s * v, hy + s * u + c * v, float(rng.uniform(-np.pi, np.pi)),
                            room_index))

    def _clutter_on_floor(self, room_index: int, tries: int = 10) -> None:
        rng = self.rng
        room = self.rooms[room_index]
        tpl = furniture.clutter(rng, on_floor=True)
        for _ in range(tries):
            if rng.uniform() < 0.7:
                pose = self._wall_pose(room, tpl, corner=rng.uniform() < 0.4)
                if pose is None:
                    continue
                x, y, yaw = pose
            else:
                m = self.inset + max(tpl.half_extents)
                if room.width < 2 * m or room.depth < 2 * m:
                    return
                x, y = rng.uniform(room.xmin + m, room.xmax - m), rng.uniform(room.ymin + m, room.ymax - m)
                yaw = float(rng.uniform(-np.pi, np.pi))
            # Clear of other pieces by an agent's width, and a free-standing piece of the walls
            # too, so that clutter narrows the floor but never closes a way.
            padded = self._aabb(tpl, x, y, yaw, gap=_CLUTTER_CLEARANCE)
            inner = (room.xmin + self.inset, room.ymin + self.inset, room.xmax - self.inset, room.ymax - self.inset)
            against_wall = any(abs(a - b) < 0.02 for a, b in zip(self._aabb(tpl, x, y, yaw, gap=0.0), inner))
            within = (inner[0] <= padded[0] and inner[1] <= padded[1] and padded[2] <= inner[2]
                      and padded[3] <= inner[3])
            if (self._fits(room, self._aabb(tpl, x, y, yaw)) and (against_wall or within)
                    and all(padded[2] <= b[0] or b[2] <= padded[0] or padded[3] <= b[1] or b[3] <= padded[1]
                            for b in self.blocked)):
                self._commit("clutter", tpl, x, y, yaw, room_index)
                return


def generate_house(seed: int, config: "HouseConfig | None" = None) -> House:
    """Generates the house for ``seed`` under ``config`` (default ``HouseConfig()``)."""
    from ecl_jax.scenes import navigation  # local import: navigation imports this module's types

    cfg = HouseConfig() if config is None else config
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed={seed!r}: must be a non-negative integer")
    rng = np.random.default_rng([int(seed), 0xEC1])
    for _ in range(_MAX_PLAN_TRIES):
        if cfg.layout == "corridor":
            plan = _plan_corridor(rng, cfg)
            doors = None if plan is None else _corridor_doors(rng, cfg, plan)
        else:
            plan = _plan(rng, cfg)
            doors = None if plan is None else _doors(rng, cfg, *plan)
        if doors is not None:
            break
    else:
        raise ValueError(f"could not lay out a floor plan for seed {seed} under {cfg}; relax room_area or min_room_side"
                         + (", or widen floor_area, map_reach or max_extent" if cfg.layout == "corridor" else ""))
    if cfg.layout == "corridor":
        leaves, splits = plan.leaves, plan.splits
        room_types, furnish_types = _corridor_room_types(rng, plan)
    else:
        leaves, splits = plan
        room_types = furnish_types = _assign_room_types(rng, leaves)
    rooms = [Room(r.xmin, r.ymin, r.xmax, r.ymax, t) for r, t in zip(leaves, room_types)]
    bounds = (0.0, 0.0, max(r.xmax for r in leaves), max(r.ymax for r in leaves))
    height = float(rng.uniform(*cfg.wall_height))
    wall_rgba = furniture.instance_color(rng)
    wall_rgba[:3] = 0.55 + 0.45 * wall_rgba[:3]
    floor_rgba = furniture.instance_color(rng)

    quota, order = None, None
    if cfg.goal_instances is not None or cfg.absent_goals[1] > 0:
        goals = list(cfg.goal_categories)
        absent = set(rng.choice(goals, int(rng.integers(cfg.absent_goals[0], cfg.absent_goals[1] + 1)), replace=False))
        most = cfg.goal_instances or (1 << 30, 1 << 30)
        quota = {g: 0 if g in absent else int(rng.integers(most[0], most[1] + 1)) for g in goals}
        order = [int(i) for i in rng.permutation(len(rooms))]  # the quota goes to rooms anywhere in the house
    furnisher = _Furnisher(rng, cfg, rooms, doors, quota)
    furnisher.furnish(furnish_types, order)
    if cfg.clutter_density > 0:
        furnisher.clutter(order or list(range(len(rooms))))

    def assemble(placed) -> House:
        builder = GeomBuilder()
        margin = 0.5
        half = (0.5 * (bounds[2] - bounds[0]) + margin, 0.5 * (bounds[3] - bounds[1]) + margin)
        center = (0.5 * (bounds[0] + bounds[2]), 0.5 * (bounds[1] + bounds[3]))
        builder.add("plane", (half[0], half[1], 0.5), (center[0], center[1], 0.0), class_id("floor"), 0, floor_rgba)
        if cfg.ceiling:
            t = cfg.wall_thickness
            builder.add("box", (half[0] - margin + t, half[1] - margin + t, 0.05), (center[0], center[1], height + 0.05),
                        class_id("ceiling"), 0, np.array([0.92, 0.92, 0.9, 1.0], np.float32))
        _wall_geoms(builder, cfg, bounds, splits, doors, height, wall_rgba, rng)
        objects = []
        for k, (category, tpl, x, y, yaw, room_index) in enumerate(placed):
            instance = k + 1
            cid = class_id(category)
            for type_name, size, pos, quat, rgba in furniture.place(tpl, x, y, yaw):
                builder.add(type_name, size, pos, cid, instance, rgba, quat)
            objects.append(ObjectInstance(instance, cid, room_index, float(x), float(y), float(yaw)))
        return House(**builder.build(), rooms=rooms, doors=doors, objects=objects, bounds=bounds,
                     wall_height=height, seed=int(seed))

    placed = list(furnisher.placed)
    house = assemble(placed)
    # Drop furniture (newest first) until every room is reachable from every other. In a
    # hallway plan only pieces in a room cut off, or in a room with a door to one, can be why.
    while placed and not navigation.rooms_connected(house, cfg):
        if cfg.layout == "corridor":
            component = navigation.main_component(navigation.free_cells(house, cfg))
            cut_off = {k for k, mask in enumerate(navigation.room_masks(house, cfg)) if not np.any(component & mask)}
            near = cut_off | {d.room_a if d.room_b in cut_off else d.room_b for d in doors
                              if d.room_a in cut_off or d.room_b in cut_off}
            suspects = [k for k, piece in enumerate(placed) if piece[5] in near]
            gone = placed.pop(suspects[-1] if suspects else -1)
            if gone[1].surfaces:  # what stood on it goes with it
                x0, y0, x1, y1 = furnisher._aabb(gone[1], gone[2], gone[3], gone[4])
                placed = [p for p in placed if not (p[1].base_z > 0 and x0 <= p[2] <= x1 and y0 <= p[3] <= y1)]
        else:
            placed.pop()
        house = assemble(placed)
    return house


def with_room_floors(house: House) -> House:
    """``house`` with its one floor plane replaced by one bounded plane per room, each in its
    own colour (as rooms of real houses differ in flooring); not used by the default scenes.

    Each room's plane covers its rectangle between wall centre lines, and reaches out to the
    old plane's edge on the sides that lie on the outer walls. The colours come from their own
    stream of ``house.seed``, so the rest of the house is unchanged; the navigation ground
    truth too (planes never block). Raises ``ValueError`` for a house without rooms or without
    exactly one floor plane (imported scenes).
    """
    floor = np.nonzero((house.geom_type == GEOM_TYPES["plane"]) & (house.geom_class == class_id("floor")))[0]
    if not house.rooms or floor.size != 1:
        raise ValueError(f"with_room_floors needs a generated house (rooms and one floor plane); this one has "
                         f"{len(house.rooms)} rooms and {floor.size} floor planes")
    (index,) = floor
    (cx, cy, _), (hx, hy, _) = house.geom_pos[index], house.geom_size[index]
    xmin, ymin, xmax, ymax = house.bounds
    rng = np.random.default_rng([int(house.seed), 0xEC1, 1])
    builder = GeomBuilder()
    for room in house.rooms:
        x0 = cx - hx if abs(room.xmin - xmin) < 1e-6 else room.xmin
        x1 = cx + hx if abs(room.xmax - xmax) < 1e-6 else room.xmax
        y0 = cy - hy if abs(room.ymin - ymin) < 1e-6 else room.ymin
        y1 = cy + hy if abs(room.ymax - ymax) < 1e-6 else room.ymax
        builder.add("plane", (0.5 * (x1 - x0), 0.5 * (y1 - y0), house.geom_size[index, 2]),
                    (0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.0), class_id("floor"), 0, furniture.instance_color(rng))
    arrays = {name: np.concatenate([getattr(house, name)[:index], planes, getattr(house, name)[index + 1:]])
              for name, planes in builder.build().items()}
    return dataclasses.replace(house, **arrays)
