"""Settings of the dual-thinking explorer (paper Section III-D), validated at construction.

:class:`ExplorerConfig` holds what the explorer's decisions and rewards need (lengths in
metres, steps in env steps); the network's widths are :class:`NetworkConfig`. Both are
frozen dataclasses; a bad value raises ``ValueError`` naming the field, the value and what is
allowed.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping


def _fail(owner: str, field: str, value, allowed: str):
    raise ValueError(f"{owner}.{field}={value!r}: {allowed}")


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


@dataclasses.dataclass(frozen=True)
class ExplorerConfig:
    """The explorer's decisions and rewards.

    Decisions: ``num_goals`` N_E candidates (4), a new goal every ``decide_every`` u steps
    (20); frontiers of the 2-D map max-pooled ``select_pool`` x ``select_pool`` cells,
    clustered in ``block`` x ``block`` blocks of that grid, scored by U(f) - ``alpha`` d_g
    (0.2) with U counting navigable unexplored cells within ``gain_radius``; local mode keeps
    those with ``d_thre`` (2 m) < d_g < d_max / 2; compass guides at ``guide_distance``
    (``use_frontiers`` / ``use_guides``: Table VII's Guid-F and Guid-G). ``agent_radius``
    inflates obstacles for the selection's geodesic distances (``select_iters`` sweeps).

    Policy inputs: an egocentric, north-up crop of ``map_crop`` cells of ``map_scale`` map
    cells each; ``num_points`` points drawn from the fused M3D.

    Rewards (per env step, summed over a decision with the discount, paper Sec. III-F):
    ``slack`` (lambda, -0.001), R_d = the privileged geodesic distance's decrease
    (``use_progress``; training only), R_n = ``novelty_scale`` x the change of
    sum_i A_i / sqrt(n_i) (``use_novelty``; the paper gives R_n only up to a factor: A_i in
    m^2 would make a step that sees 3 m^2 anew worth 12 times the most R_d a step can give),
    and ``success_reward`` on success (0: the paper's explorer gets none).
    """

    num_goals: int = 4
    decide_every: int = 20
    select_pool: int = 4
    block: int = 12
    alpha: float = 0.2
    gain_radius: float = 2.0
    d_thre: float = 2.0
    guide_distance: float = 6.0
    use_frontiers: bool = True
    use_guides: bool = True
    agent_radius: float = 0.18
    select_iters: int = 1024
    map_crop: int = 64
    map_scale: int = 6
    num_points: int = 1024
    slack: float = -0.001
    use_progress: bool = True
    use_novelty: bool = True
    novelty_scale: float = 0.1
    success_reward: float = 0.0

    def __post_init__(self) -> None:
        fail = lambda field, allowed: _fail("ExplorerConfig", field, getattr(self, field), allowed)
        for field, least in (("num_goals", 1), ("decide_every", 1), ("select_pool", 1), ("block", 1),
                             ("select_iters", 1), ("map_crop", 16), ("map_scale", 1), ("num_points", 1)):
            if not _is_int(getattr(self, field)) or getattr(self, field) < least:
                fail(field, f"must be an integer >= {least}")
        if self.map_crop % 16:
            fail("map_crop", "must be a multiple of 16 (the map encoder halves it four times)")
        for field in ("alpha", "d_thre", "novelty_scale", "success_reward"):
            if not _is_number(getattr(self, field)) or getattr(self, field) < 0:
                fail(field, "must be a number >= 0")
        for field in ("gain_radius", "guide_distance", "agent_radius"):
            if not _is_number(getattr(self, field)) or getattr(self, field) <= 0:
                fail(field, "must be a number > 0 (m)")
        if not _is_number(self.slack) or self.slack > 0:
            fail("slack", "must be a number <= 0 (the per-step penalty lambda)")
        for field in ("use_frontiers", "use_guides", "use_progress", "use_novelty"):
            if not isinstance(getattr(self, field), bool):
                fail(field, "must be True or False")
        if not (self.use_frontiers or self.use_guides):
            fail("use_guides", "must be True when use_frontiers is False (the explorer would have no goal)")

    def check_map(self, map_size: int) -> None:
        """Raises ``ValueError`` unless the map's side splits into selection blocks."""
        if map_size % self.select_pool or (map_size // self.select_pool) % self.block:
            raise ValueError(f"ExplorerConfig.block={self.block}, select_pool={self.select_pool}: the 2-D map's "
                             f"{map_size} cells must split into select_pool x block cell blocks")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "ExplorerConfig":
        unknown = sorted(set(values) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ValueError(f"ExplorerConfig: unknown fields {unknown}")
        return cls(**dict(values))


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """The explorer's network: UNet widths over M2D (four downsamplings, the paper's),
    PointNet widths over M3D (F_phi), F_theta over the RGB frame (``visual``; ResNet
    ``visual_width``), GRU ``core_size``, MLP head ``head_hidden``. ``pretrained``: an
    ECL run or encoders directory (``ecl_jax.pretrain.read_encoders``) whose F_theta and
    F_phi replace these (their own architecture then), frozen with ``freeze_pretrained``."""

    unet_features: tuple = (16, 32, 64, 64)
    point_features: tuple = (64, 128, 256)
    visual: bool = True
    visual_width: int = 16
    core_size: int = 256
    head_hidden: int = 128
    pretrained: str = ""
    freeze_pretrained: bool = True

    def __post_init__(self) -> None:
        fail = lambda field, allowed: _fail("NetworkConfig", field, getattr(self, field), allowed)
        for field in ("unet_features", "point_features"):
            value = tuple(getattr(self, field))
            if not value or not all(_is_int(v) and v >= 1 for v in value):
                fail(field, "must be a non-empty sequence of positive integers")
            object.__setattr__(self, field, value)
        if len(self.unet_features) != 4:
            fail("unet_features", "must have four widths (the paper's four downsampling blocks)")
        for field in ("visual_width", "core_size", "head_hidden"):
            if not _is_int(getattr(self, field)) or getattr(self, field) < 1:
                fail(field, "must be a positive integer")
        for field in ("visual", "freeze_pretrained"):
            if not isinstance(getattr(self, field), bool):
                fail(field, "must be True or False")
        if not isinstance(self.pretrained, str):
            fail("pretrained", "must be a path ('' for none)")
