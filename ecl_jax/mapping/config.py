"""Configurations of the 2-D semantic map and the 3-D semantic point cloud.

Both are frozen (hashable, safe as static arguments) and validated at construction;
a bad value raises ``ValueError`` naming the field and the allowed values.
"""

from __future__ import annotations

import dataclasses
import math

from ecl_jax.perception.segmenter import NUM_OBJECT_CLASSES
from ecl_jax.scenes.config import HouseConfig


def covering_size(max_extent: float, cell_size: float, multiple: int = 16) -> int:
    """Cells per side of a square map centred on the start that holds a square house of
    side ``max_extent`` (m) from any start and heading: half-side >= the diagonal."""
    n = math.ceil(2.0 * math.sqrt(2.0) * max_extent / cell_size)
    return multiple * math.ceil(n / multiple)


def map_size_for(house_cfg: HouseConfig, cell_size: float = 0.05, multiple: int = 16) -> int:
    """Cells per side of a start-centred map that holds every house of ``house_cfg`` from its
    episodes' starts: twice its ``map_reach`` when set (960 cells, the paper's 48 m, for the hard
    preset, whose episodes start with the headings that fit), else :func:`covering_size` of its
    ``max_extent`` (912 by default: any start and heading)."""
    if house_cfg.map_reach:
        n = math.ceil(2.0 * house_cfg.map_reach / cell_size)
        return multiple * math.ceil(n / multiple)
    return covering_size(house_cfg.max_extent, cell_size, multiple)


@dataclasses.dataclass(frozen=True)
class MapConfig:
    """The 2-D semantic map M2D (lengths in metres).

    ``size`` cells per side of ``cell_size`` m, centred on the episode start. The
    default, 912 cells (45.6 m), covers a house of ``HouseConfig().max_extent`` = 16 m
    from any start and heading; the hard preset's houses take the paper's 48 m
    (:func:`map_size_for`); :func:`check_map_covers` checks a real pool.
    ``obstacle_heights`` is the band of point heights above the floor that count as obstacles; points up to ``semantic_max_height`` are projected
    into the class channels (ceilings are not). Explored space reaches
    ``explored_range`` of z-depth along every pixel column. ``semantic_topk`` classes
    per pixel (the most probable) are written to the class channels. The agent's
    trajectory is drawn with ``trajectory_samples`` points per step; ``max_step`` bounds
    the agent's move between two updates (trajectory points farther than that behind it
    may fall outside the update's window and are dropped). ``count_observations`` keeps
    per-cell observation counts and the novelty sum of the explorer's reward R_n
    (:class:`~ecl_jax.mapping.map2d.Map2D` ``counts``, ``novelty``; S^2 bytes more).
    ``packed_window`` stores the channels as 32-bit words (``Map2D.cells`` (S, S K / 4) uint32, the
    same bytes), so that an update's window moves as words (``size`` a multiple of 4; otherwise,
    and with ``False``, the reference byte layout (S, S, K) uint8). The maps are the same.
    """

    size: int = covering_size(HouseConfig().max_extent, 0.05)
    cell_size: float = 0.05
    obstacle_heights: tuple[float, float] = (0.1, 1.2)
    semantic_max_height: float = 2.2
    explored_range: float = 5.0
    semantic_topk: int = 2
    trajectory_samples: int = 8
    max_step: float = 1.0
    num_classes: int = NUM_OBJECT_CLASSES
    count_observations: bool = False
    packed_window: bool = True

    def __post_init__(self) -> None:
        def fail(field, allowed):
            raise ValueError(f"MapConfig.{field}={getattr(self, field)!r}: {allowed}")

        if not isinstance(self.count_observations, bool):
            fail("count_observations", "must be True or False")
        if not isinstance(self.packed_window, bool):
            fail("packed_window", "must be True or False")

        if not isinstance(self.size, int) or not 16 <= self.size <= 8192:
            fail("size", "must be an integer number of cells in [16, 8192]")
        if not 0.01 <= self.cell_size <= 0.5:
            fail("cell_size", "must be in [0.01, 0.5] m")
        lo, hi = self.obstacle_heights
        if not 0.0 <= lo < hi <= 5.0:
            fail("obstacle_heights", "must be (lo, hi) with 0 <= lo < hi <= 5 m above the floor")
        if not self.semantic_max_height > 0.0:
            fail("semantic_max_height", "must be positive (m above the floor)")
        if not 0.0 < self.explored_range <= 20.0:
            fail("explored_range", "must be in (0, 20] m")
        if not isinstance(self.num_classes, int) or self.num_classes < 1:
            fail("num_classes", "must be a positive integer")
        if not isinstance(self.semantic_topk, int) or not 1 <= self.semantic_topk <= self.num_classes:
            fail("semantic_topk", f"must be an integer in [1, num_classes={self.num_classes}]")
        if not isinstance(self.trajectory_samples, int) or not 1 <= self.trajectory_samples <= 64:
            fail("trajectory_samples", "must be an integer in [1, 64]")
        if not 0.0 < self.max_step <= 5.0:
            fail("max_step", "must be in (0, 5] m")

    @property
    def num_channels(self) -> int:
        """K = C + 2: obstacle, explored, then the C object classes."""
        return self.num_classes + 2

    @property
    def extent(self) -> float:
        """Side of the map in metres."""
        return self.size * self.cell_size


@dataclasses.dataclass(frozen=True)
class CloudConfig:
    """The 3-D semantic point cloud M3D.

    ``points_per_frame`` points (the paper's 512) are sampled per frame among pixels
    that hit something and whose most probable label is an object (background
    points, i.e. floor, wall, ceiling, are dropped); a sliding window keeps the last
    ``window`` frames (the paper's h = 16), so Q = points_per_frame * window.
    Points in the same ``voxel_size`` cube are max-fused. ``neighbours`` is the
    number of nearest other points per point (the paper's 8). ``knn_cell`` (m) is
    the cell of the grid neighbour search (a multiple of ``voxel_size`` is best).
    ``fuse_every_step`` / ``neighbours_every_step``: what :class:`MappingWrapper`
    recomputes at each step (the window itself is always updated).
    """

    points_per_frame: int = 512
    window: int = 16
    voxel_size: float = 0.05
    neighbours: int = 8
    knn_cell: float = 0.15
    fuse_every_step: bool = True
    neighbours_every_step: bool = False
    num_classes: int = NUM_OBJECT_CLASSES

    def __post_init__(self) -> None:
        def fail(field, allowed):
            raise ValueError(f"CloudConfig.{field}={getattr(self, field)!r}: {allowed}")

        if not isinstance(self.points_per_frame, int) or not 1 <= self.points_per_frame <= 1 << 16:
            fail("points_per_frame", "must be an integer in [1, 65536]")
        if not isinstance(self.window, int) or not 1 <= self.window <= 1024:
            fail("window", "must be an integer number of frames in [1, 1024]")
        if not 0.005 <= self.voxel_size <= 1.0:
            fail("voxel_size", "must be in [0.005, 1] m")
        if not isinstance(self.neighbours, int) or not 1 <= self.neighbours < self.points_per_frame * self.window:
            fail("neighbours", f"must be an integer in [1, points_per_frame * window = {self.points_per_frame * self.window})")
        if not self.voxel_size <= self.knn_cell <= 5.0:
            fail("knn_cell", f"must be in [voxel_size={self.voxel_size}, 5] m")
        if not isinstance(self.num_classes, int) or self.num_classes < 1:
            fail("num_classes", "must be a positive integer")

    @property
    def num_points(self) -> int:
        """Q = points_per_frame * window."""
        return self.points_per_frame * self.window
