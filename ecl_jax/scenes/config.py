"""Configuration of the procedural house generator, validated at construction, and its
named presets.

``HouseConfig()`` (the preset ``easy``) gives the houses of every recorded easy-split row:
2-8 rooms by binary space partition. ``HouseConfig.preset("hard")`` gives ObjectNav-Hard:
8-16 rooms off a hallway, L-shaped rooms, some 0.8 m doors, small clutter that occludes,
one or two instances of each goal category a house has (and some it lacks), and the
world-fixed albedo texture. A scene directory keeps its config (``pool.json``), so what
reads it (``eval_objectnav.py``) takes its texture and episode distances from there.
"""

from __future__ import annotations

import dataclasses
import math

from ecl_jax.scenes.classes import GOAL_CATEGORIES, OBJECT_CATEGORIES

ROOM_TYPES: tuple[str, ...] = ("living_room", "bedroom", "bathroom", "kitchen", "office", "corridor")
LAYOUTS: tuple[str, ...] = ("bsp", "corridor")
MAX_ROOMS = 16


@dataclasses.dataclass(frozen=True)
class HouseConfig:
    """Everything that, with a seed, determines a generated house.

    Lengths in metres, areas in square metres. ``categories`` lists the object
    categories the furnisher may place (goal categories and distractors).

    Floor plan. ``layout="bsp"`` cuts the house by binary space partition into 2..
    ``max_rooms`` rooms, a door through every split. ``layout="corridor"`` lays a hallway
    (``corridor_width`` wide) along the house, with a branch off it in larger houses, and
    partitions the two sides into rooms that open onto it (rooms behind rooms, and a share
    ``1 - hallway_door_prob`` of those that border it, open onto their neighbours instead); it
    counts the hallway as one of its ``min_rooms``..``max_rooms`` rooms. ``l_rooms`` (lo,
    hi): L-shaped rooms per house, each two rectangles of the plan joined by an opening over
    their whole shared wall (``House.room_regions``); a house gets as many as its plan allows.
    ``floor_area`` (lo, hi), when set, bounds the area inside the outer walls. ``map_reach``,
    when positive, is the half-side (m) of the start-centred map the agents keep: the outer
    walls' diagonal is at most ``sqrt(2) * map_reach``, so that from every start some headings
    keep the whole house within ``map_reach`` along both axes of the start frame, and episodes
    start with such headings only (``generate_episodes(max_reach=...)``). ``min_long_side`` is
    the least length of the house's longer side.

    Doors are ``door_width`` (lo, hi) wide; a share ``narrow_door_prob`` of them exactly
    ``door_width[0]``. ``clutter_density``: small unlabelled objects (class ``clutter``)
    per m^2 of floor, on floors, tables, cabinets and shelves. ``goal_instances`` (lo,
    hi), when set, is the number of instances each goal category present gets (at most:
    the furnisher may fail to place one), and ``absent_goals`` (lo, hi) how many goal
    categories each house lacks altogether.

    Defaults for what is made of the scenes: ``texture_cell`` (m) the side of the cubes
    of the world-fixed albedo texture they are rendered with (``RenderConfig``; 0 flat),
    ``min_start_distance`` / ``max_start_distance`` (m) the geodesic distance range of
    episode starts to their goal (``generate_episodes``).
    """

    layout: str = "bsp"
    min_rooms: int = 2
    max_rooms: int = 8
    room_area: tuple[float, float] = (9.0, 22.0)
    min_room_side: float = 2.4
    max_extent: float = 16.0
    wall_thickness: float = 0.1
    wall_height: tuple[float, float] = (2.5, 3.0)
    door_width: tuple[float, float] = (0.9, 1.2)
    door_height: float = 2.1
    extra_door_prob: float = 0.3
    hallway_door_prob: float = 1.0
    furniture_density: float = 1.0
    categories: tuple[str, ...] = OBJECT_CATEGORIES
    ceiling: bool = True
    corridor_width: tuple[float, float] = (1.2, 1.6)
    l_rooms: tuple[int, int] = (0, 0)
    floor_area: "tuple[float, float] | None" = None
    map_reach: float = 0.0
    min_long_side: float = 0.0
    narrow_door_prob: float = 0.0
    clutter_density: float = 0.0
    goal_instances: "tuple[int, int] | None" = None
    absent_goals: tuple[int, int] = (0, 0)
    # Defaults of the renderer and the episodes for these scenes.
    texture_cell: float = 0.0
    min_start_distance: float = 1.0
    max_start_distance: float = 30.0
    # Navigation ground truth.
    cell_size: float = 0.05
    agent_radius: float = 0.18
    agent_height: float = 1.2
    success_radius: float = 1.0
    grid_margin: float = 0.5

    def __post_init__(self) -> None:
        def fail(field: str, value, allowed: str) -> None:
            raise ValueError(f"HouseConfig.{field}={value!r}: {allowed}")

        for f in dataclasses.fields(self):          # inf and nan slip past one-sided checks
            value = getattr(self, f.name)
            if any(isinstance(v, float) and not math.isfinite(v)
                   for v in (value if isinstance(value, tuple) else (value,))):
                fail(f.name, value, "must be finite")

        if self.layout not in LAYOUTS:
            fail("layout", self.layout, f"must be one of {', '.join(LAYOUTS)}")
        if not _count(self.min_rooms) or self.min_rooms < (3 if self.layout == "corridor" else 1):
            fail("min_rooms", self.min_rooms,
                 "must be an integer >= 1" + (" (>= 3 with layout='corridor': the hallway and two rooms)"
                                              if self.layout == "corridor" else ""))
        if not _count(self.max_rooms) or not self.min_rooms <= self.max_rooms <= MAX_ROOMS:
            fail("max_rooms", self.max_rooms, f"must be an integer in [min_rooms={self.min_rooms}, {MAX_ROOMS}]")
        lo, hi = _pair(self.room_area, "room_area", fail)
        if not 0 < lo <= hi:
            fail("room_area", self.room_area, "must be (lo, hi) with 0 < lo <= hi")
        if not 1.5 <= self.min_room_side <= math.sqrt(hi):
            fail("min_room_side", self.min_room_side, f"must be in [1.5, sqrt(room_area[1])={math.sqrt(hi):.2f}]")
        if not 0.02 <= self.wall_thickness <= 0.5:
            fail("wall_thickness", self.wall_thickness, "must be in [0.02, 0.5] m")
        wlo, whi = _pair(self.wall_height, "wall_height", fail)
        if not 2.0 <= wlo <= whi <= 5.0:
            fail("wall_height", self.wall_height, "must be (lo, hi) with 2.0 <= lo <= hi <= 5.0 m")
        dlo, dhi = _pair(self.door_width, "door_width", fail)
        if not 0.8 <= dlo <= dhi <= self.min_room_side - 0.6:
            fail("door_width", self.door_width,
                 f"must be (lo, hi) with 0.8 <= lo <= hi <= min_room_side - 0.6 = {self.min_room_side - 0.6:.2f} m")
        if not 1.5 <= self.door_height < wlo:
            fail("door_height", self.door_height, f"must be in [1.5, wall_height[0]={wlo})")
        for field in ("extra_door_prob", "narrow_door_prob", "hallway_door_prob"):
            if not 0.0 <= getattr(self, field) <= 1.0:
                fail(field, getattr(self, field), "must be in [0, 1]")
        if not 0.0 <= self.furniture_density <= 3.0:
            fail("furniture_density", self.furniture_density, "must be in [0, 3]")
        if not 0.0 <= self.clutter_density <= 1.0:
            fail("clutter_density", self.clutter_density, "must be in [0, 1] objects per m^2")
        unknown = [c for c in self.categories if c not in OBJECT_CATEGORIES]
        if unknown or not self.categories:
            fail("categories", self.categories,
                 f"must be a non-empty subset of {', '.join(OBJECT_CATEGORIES)}")
        clo, chi = _pair(self.corridor_width, "corridor_width", fail)
        if self.layout == "corridor" and not dhi <= clo <= chi <= 3.0:
            fail("corridor_width", self.corridor_width,
                 f"must be (lo, hi) with door_width[1]={dhi} <= lo <= hi <= 3 m (a hallway a door opens onto)")
        llo, lhi = _pair(self.l_rooms, "l_rooms", fail)
        if not (float(llo).is_integer() and float(lhi).is_integer() and 0 <= llo <= lhi <= self.max_rooms // 2):
            fail("l_rooms", self.l_rooms, f"must be integers (lo, hi) with 0 <= lo <= hi <= max_rooms // 2 = "
                                          f"{self.max_rooms // 2}")
        if self.layout == "bsp" and lhi > 0:
            fail("l_rooms", self.l_rooms, "must be (0, 0) with layout='bsp' (L-shaped rooms need layout='corridor')")
        if not 0.0 <= self.min_long_side <= self.max_extent:
            fail("min_long_side", self.min_long_side, f"must be in [0, max_extent={self.max_extent}] m")
        if self.map_reach != 0.0 and not self.min_long_side / math.sqrt(2) < self.map_reach <= 50.0:
            fail("map_reach", self.map_reach,
                 f"must be 0 (no bound) or in (min_long_side / sqrt(2) = {self.min_long_side / math.sqrt(2):.2f}, 50] m")
        needed = math.sqrt(self.max_rooms * hi) * 1.6
        if self.max_extent < max(needed * 0.5, self.min_room_side * 2):
            fail("max_extent", self.max_extent, f"is too small for {self.max_rooms} rooms of up to {hi} m^2")
        # The largest floor a house within max_extent (and a diagonal of sqrt(2) map_reach) can have.
        side = self.max_extent
        capacity = side * side if not self.map_reach else min(side * side, self.map_reach ** 2)
        least = self.min_rooms * lo  # the rooms alone, at their smallest
        if self.floor_area is not None:
            alo, ahi = _pair(self.floor_area, "floor_area", fail)
            if not 0 < alo <= ahi:
                fail("floor_area", self.floor_area, "must be None or (lo, hi) with 0 < lo <= hi m^2")
            if least > ahi:
                fail("floor_area", self.floor_area,
                     f"is too small: {self.min_rooms} rooms (min_rooms) of at least {lo} m^2 (room_area[0]) "
                     f"need {least:.0f} m^2")
            if alo > capacity:
                fail("floor_area", self.floor_area,
                     f"is too large: a house within max_extent={self.max_extent} m"
                     + (f" and map_reach={self.map_reach} m" if self.map_reach else "")
                     + f" holds at most {capacity:.0f} m^2")
            if self.min_long_side * self.min_room_side * 2 > ahi:
                fail("min_long_side", self.min_long_side,
                     f"makes the floor at least {self.min_long_side * self.min_room_side * 2:.0f} m^2 "
                     f"(two rooms deep), more than floor_area[1]={ahi}")
        elif least > capacity:
            fail("min_rooms", self.min_rooms,
                 f"is too many: {self.min_rooms} rooms of at least {lo} m^2 need {least:.0f} m^2, more than the "
                 f"{capacity:.0f} m^2 a house within max_extent={self.max_extent} m holds")
        if self.goal_instances is not None:
            glo, ghi = _pair(self.goal_instances, "goal_instances", fail)
            if not (float(glo).is_integer() and float(ghi).is_integer() and 1 <= glo <= ghi <= 20):
                fail("goal_instances", self.goal_instances, "must be None (no bound) or integers (lo, hi) with "
                                                            "1 <= lo <= hi <= 20")
        alo_g, ahi_g = _pair(self.absent_goals, "absent_goals", fail)
        goals = len(self.goal_categories)
        if not (float(alo_g).is_integer() and float(ahi_g).is_integer() and 0 <= alo_g <= ahi_g < goals):
            fail("absent_goals", self.absent_goals,
                 f"must be integers (lo, hi) with 0 <= lo <= hi < {goals} (the goal categories in categories)")
        if not 0.01 <= self.cell_size <= 0.25:
            fail("cell_size", self.cell_size, "must be in [0.01, 0.25] m")
        if not 0.05 <= self.agent_radius <= 0.5:
            fail("agent_radius", self.agent_radius, "must be in [0.05, 0.5] m")
        if not 0.3 <= self.agent_height <= 2.0:
            fail("agent_height", self.agent_height, "must be in [0.3, 2.0] m")
        if not 0.1 <= self.success_radius <= 5.0:
            fail("success_radius", self.success_radius, "must be in [0.1, 5] m")
        if not 0.0 <= self.grid_margin <= 2.0:
            fail("grid_margin", self.grid_margin, "must be in [0, 2] m")
        if not 0.0 <= self.texture_cell <= 10.0:
            fail("texture_cell", self.texture_cell, "must be in [0, 10] m (0: flat shading)")
        if not 0.0 <= self.min_start_distance < self.max_start_distance:
            fail("min_start_distance", self.min_start_distance,
                 f"must be in [0, max_start_distance={self.max_start_distance}) m")

    @classmethod
    def preset(cls, name: str, **overrides) -> "HouseConfig":
        """The config of preset ``name`` (:data:`PRESETS`) with ``overrides`` applied; unknown
        names raise listing the valid ones."""
        if name not in PRESETS:
            raise ValueError(f"unknown house preset {name!r}; presets are {', '.join(PRESETS)}")
        return cls.from_dict({**PRESETS[name], **overrides})

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(H, W) of the navigation grid covering the largest house."""
        n = int(math.ceil((self.max_extent + 2 * self.grid_margin) / self.cell_size))
        return n, n

    @property
    def goal_categories(self) -> tuple[str, ...]:
        return tuple(c for c in GOAL_CATEGORIES if c in self.categories)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> "HouseConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"HouseConfig has no field(s) {unknown}; fields are {sorted(known)}")
        fixed = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
        return cls(**fixed)

    def replace(self, **changes) -> "HouseConfig":
        return dataclasses.replace(self, **changes)


def _count(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _pair(value, field, fail):
    try:
        lo, hi = value
        return float(lo), float(hi)
    except (TypeError, ValueError):
        fail(field, value, "must be a pair (lo, hi)")


# Named presets: HouseConfig fields that differ from the defaults.
PRESETS: dict[str, dict] = {
    # Every recorded easy-split row: 2-8 rooms by binary space partition, 44-79 m^2 (val).
    "easy": {},
    # ObjectNav-Hard (issue 49). Episodes start with headings from which the house lies within
    # 23.9 m of the start along both axes, so the paper's 48 m map (960 cells of 5 cm) holds it;
    # the longer side exceeds 14 m, so the modular agents' 12.8 m planning window never holds a
    # whole house.
    "hard": {
        "layout": "corridor",
        "min_rooms": 8,
        "max_rooms": 16,
        "room_area": (9.0, 30.0),
        "max_extent": 25.0,
        "map_reach": 23.9,
        "min_long_side": 14.0,
        "floor_area": (120.0, 330.0),
        "door_width": (0.8, 1.1),
        "narrow_door_prob": 0.35,
        "extra_door_prob": 0.15,
        "l_rooms": (1, 3),
        "clutter_density": 0.1,
        "goal_instances": (1, 2),
        "absent_goals": (1, 3),
        "texture_cell": 0.5,
        "min_start_distance": 3.0,
        "max_start_distance": 80.0,
    },
}
