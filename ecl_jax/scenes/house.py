"""Host-side description of one scene: geoms with labels, rooms, doors and objects.

A ``House`` is plain numpy (struct of arrays over geoms) so that it can be built,
inspected, saved and turned into MJCF without touching a device. Conventions:

* World frame: x east, y north, z up, metres. The floor is the plane z = 0.
* ``geom_size`` follows MuJoCo: box half-extents; sphere (r, 0, 0); capsule and
  cylinder (r, half-length, 0); ellipsoid semi-axes; plane (half-x, half-y, grid).
* ``geom_quat`` is (w, x, y, z), MuJoCo's order.
* ``geom_class`` holds ids from :mod:`ecl_jax.scenes.classes`; ``geom_instance`` is
  0 for structure and 1..n for furniture instances.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

GEOM_TYPES: dict[str, int] = {
    "plane": int(mujoco.mjtGeom.mjGEOM_PLANE),
    "sphere": int(mujoco.mjtGeom.mjGEOM_SPHERE),
    "capsule": int(mujoco.mjtGeom.mjGEOM_CAPSULE),
    "ellipsoid": int(mujoco.mjtGeom.mjGEOM_ELLIPSOID),
    "cylinder": int(mujoco.mjtGeom.mjGEOM_CYLINDER),
    "box": int(mujoco.mjtGeom.mjGEOM_BOX),
}
GEOM_TYPE_NAMES: dict[int, str] = {v: k for k, v in GEOM_TYPES.items()}


@dataclasses.dataclass(frozen=True)
class Room:
    """An axis-aligned room: interior rectangle between wall centre lines, metres."""

    xmin: float
    ymin: float
    xmax: float
    ymax: float
    room_type: str

    @property
    def width(self) -> float:
        return self.xmax - self.xmin

    @property
    def depth(self) -> float:
        return self.ymax - self.ymin

    @property
    def area(self) -> float:
        return self.width * self.depth

    @property
    def center(self) -> tuple[float, float]:
        return 0.5 * (self.xmin + self.xmax), 0.5 * (self.ymin + self.ymax)


@dataclasses.dataclass(frozen=True)
class Door:
    """An opening in the wall between rooms ``room_a`` and ``room_b``.

    ``axis`` is 0 for a wall along x (constant y) and 1 for a wall along y
    (constant x); ``line`` is that constant coordinate, ``lo``/``hi`` the opening's
    extent along the wall, metres.
    """

    room_a: int
    room_b: int
    axis: int
    line: float
    lo: float
    hi: float

    @property
    def width(self) -> float:
        return self.hi - self.lo

    @property
    def center(self) -> tuple[float, float]:
        mid = 0.5 * (self.lo + self.hi)
        return (mid, self.line) if self.axis == 0 else (self.line, mid)


@dataclasses.dataclass(frozen=True)
class ObjectInstance:
    """One piece of furniture: an instance id, its class id, room and footprint centre."""

    instance_id: int
    class_id: int
    room: int
    x: float
    y: float
    yaw: float


@dataclasses.dataclass
class House:
    """One generated (or imported) scene. Arrays are over geoms, length G."""

    geom_type: np.ndarray  # (G,) int32, mjtGeom values
    geom_size: np.ndarray  # (G, 3) float64, metres
    geom_pos: np.ndarray  # (G, 3) float64, metres
    geom_quat: np.ndarray  # (G, 4) float64, (w, x, y, z)
    geom_rgba: np.ndarray  # (G, 4) float32 in [0, 1]
    geom_class: np.ndarray  # (G,) int32
    geom_instance: np.ndarray  # (G,) int32
    rooms: list[Room]
    doors: list[Door]
    objects: list[ObjectInstance]
    bounds: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax of the outer walls
    wall_height: float
    seed: int

    @property
    def num_geoms(self) -> int:
        return int(self.geom_type.shape[0])

    def room_regions(self) -> list[int]:
        """The room (region) each rectangle of ``rooms`` belongs to, numbered 0.. in order of
        first appearance. Rectangles joined by an *opening*, a door over their whole shared
        wall (the two arms of an L-shaped room, a hallway and its branch), are one room; a
        door narrower than the wall joins two rooms."""
        parent = list(range(len(self.rooms)))

        def root(i):
            while parent[i] != i:
                i = parent[i]
            return i

        for door in self.doors:
            if is_opening(door, self.rooms[door.room_a], self.rooms[door.room_b]):
                parent[root(door.room_a)] = root(door.room_b)
        numbers: dict[int, int] = {}
        return [numbers.setdefault(root(i), len(numbers)) for i in range(len(self.rooms))]

    def type_counts(self) -> dict[str, int]:
        """Number of geoms of each type name."""
        return {name: int(np.sum(self.geom_type == code)) for name, code in GEOM_TYPES.items()}

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, House):
            return NotImplemented
        arrays = ("geom_type", "geom_size", "geom_pos", "geom_quat", "geom_rgba", "geom_class", "geom_instance")
        return (
            all(np.array_equal(getattr(self, a), getattr(other, a)) for a in arrays)
            and self.rooms == other.rooms
            and self.doors == other.doors
            and self.objects == other.objects
            and tuple(self.bounds) == tuple(other.bounds)
            and self.wall_height == other.wall_height
            and self.seed == other.seed
        )


def shared_wall(a: Room, b: Room, axis: int, line: float) -> "tuple[float, float] | None":
    """The stretch (lo, hi) of the wall ``axis``/``line`` (as :class:`Door`'s) that rooms
    ``a`` and ``b`` both border, or None."""
    eps = 1e-6
    sides = [(r.ymin, r.ymax, r.xmin, r.xmax) if axis == 0 else (r.xmin, r.xmax, r.ymin, r.ymax) for r in (a, b)]
    if not all(abs(lo - line) < eps or abs(hi - line) < eps for lo, hi, _, _ in sides):
        return None
    lo, hi = max(sides[0][2], sides[1][2]), min(sides[0][3], sides[1][3])
    return (lo, hi) if hi > lo + eps else None


def is_opening(door: Door, a: Room, b: Room) -> bool:
    """True when ``door`` spans the whole wall that rooms ``a`` and ``b`` share."""
    wall = shared_wall(a, b, door.axis, door.line)
    return wall is not None and door.lo <= wall[0] + 1e-6 and door.hi >= wall[1] - 1e-6


class GeomBuilder:
    """Accumulates labelled geoms; ``build`` returns the struct-of-arrays."""

    def __init__(self) -> None:
        self._rows: list[tuple] = []

    def __len__(self) -> int:
        return len(self._rows)

    def add(
        self,
        type_name: str,
        size,
        pos,
        class_id: int,
        instance_id: int,
        rgba,
        quat=(1.0, 0.0, 0.0, 0.0),
    ) -> None:
        if type_name not in GEOM_TYPES:
            raise ValueError(f"geom type {type_name!r} unknown; valid types are {', '.join(GEOM_TYPES)}")
        size3 = np.zeros(3)
        size_in = np.atleast_1d(np.asarray(size, dtype=np.float64))
        size3[: size_in.size] = size_in
        if np.any(size3[: _num_size_params(type_name)] <= 0):
            raise ValueError(f"geom size {tuple(size_in)} for a {type_name} must be positive")
        self._rows.append(
            (GEOM_TYPES[type_name], size3, np.asarray(pos, np.float64), np.asarray(quat, np.float64),
             np.asarray(rgba, np.float32), int(class_id), int(instance_id))
        )

    def build(self) -> dict[str, np.ndarray]:
        if not self._rows:
            return {
                "geom_type": np.zeros((0,), np.int32), "geom_size": np.zeros((0, 3)),
                "geom_pos": np.zeros((0, 3)), "geom_quat": np.zeros((0, 4)),
                "geom_rgba": np.zeros((0, 4), np.float32), "geom_class": np.zeros((0,), np.int32),
                "geom_instance": np.zeros((0,), np.int32),
            }
        cols = list(zip(*self._rows))
        return {
            "geom_type": np.asarray(cols[0], np.int32),
            "geom_size": np.stack(cols[1]),
            "geom_pos": np.stack(cols[2]),
            "geom_quat": np.stack(cols[3]),
            "geom_rgba": np.stack(cols[4]).astype(np.float32),
            "geom_class": np.asarray(cols[5], np.int32),
            "geom_instance": np.asarray(cols[6], np.int32),
        }


def _num_size_params(type_name: str) -> int:
    return {"plane": 2, "sphere": 1, "capsule": 2, "cylinder": 2, "ellipsoid": 3, "box": 3}[type_name]


def yaw_quat(yaw: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of a rotation by ``yaw`` radians about +z."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of (w, x, y, z) quaternions."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])


def quat_to_mat(quat: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a (w, x, y, z) quaternion (normalised first)."""
    mat = np.zeros(9)
    q = np.asarray(quat, np.float64)
    mujoco.mju_quat2Mat(mat, q / np.linalg.norm(q))
    return mat.reshape(3, 3)
