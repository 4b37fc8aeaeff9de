"""Settings of the coarse-to-fine discriminator (paper Section III-E), validated at construction."""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

from ecl_jax.explorer.config import _fail, _is_int, _is_number


@dataclasses.dataclass(frozen=True)
class DiscriminatorConfig:
    """The discriminator's rule, decisions and rewards (metres, env steps).

    Rule: ``num_levels`` N_D (14) thresholds eta = ``eta_low`` (0.5) + b (1 - eta_low) / N_D;
    a proposal point is confirmed when its goal probability and those of ``min_agree`` (4)
    of its ``neighbours`` (8) nearest points exceed eta; at most ``max_points`` proposal
    points are tested. The proposal O* is the goal-labelled M3D points within
    ``region_radius`` of the agent when the local policy arrives at the 2-D proposal (it
    would STOP); the discriminator accepts when a point within ``stop_radius`` is
    confirmed (STOP follows), else it rejects: the cells within ``reject_radius`` of the
    agent lose their semantics in M2D and M3D for the rest of the episode.

    Switches (Table VII): ``use_recog3d`` False accepts every arrival (the local policy's
    own STOP rule alone); ``use_proposal2d`` False gives the local policy no goal cells from
    M2D, so it only explores, and the discriminator tests the M3D points around the agent at
    every step.

    Training (the semi-MDP of :class:`~ecl_jax.discriminator.env.DiscriminatorEnv`): the
    walk between decisions lasts at most ``walk_steps`` (the paper samples actions every
    25 steps) and ends at an arrival; rewards ``reject_true`` (-10, a rejection within
    ``d_s`` = 1 m of the goal by the privileged geodesic distance), ``reject_false`` (+5),
    ``success_reward`` (+15). Policy input: ``num_points`` proposal points.
    """

    num_levels: int = 14
    eta_low: float = 0.5
    neighbours: int = 8
    min_agree: int = 4
    max_points: int = 128
    region_radius: float = 1.5
    stop_radius: float = 1.0
    reject_radius: float = 1.0
    use_recog3d: bool = True
    use_proposal2d: bool = True
    walk_steps: int = 25
    d_s: float = 1.0
    reject_true: float = -10.0
    reject_false: float = 5.0
    success_reward: float = 15.0
    num_points: int = 256

    def __post_init__(self) -> None:
        fail = lambda field, allowed: _fail("DiscriminatorConfig", field, getattr(self, field), allowed)
        for field, least in (("num_levels", 1), ("neighbours", 1), ("min_agree", 0), ("max_points", 1),
                             ("walk_steps", 1), ("num_points", 1)):
            if not _is_int(getattr(self, field)) or getattr(self, field) < least:
                fail(field, f"must be an integer >= {least}")
        if self.min_agree > self.neighbours:
            fail("min_agree", f"must be at most neighbours={self.neighbours}")
        if not _is_number(self.eta_low) or not 0.0 <= self.eta_low < 1.0:
            fail("eta_low", "must be a number in [0, 1)")
        for field in ("region_radius", "stop_radius", "reject_radius", "d_s"):
            if not _is_number(getattr(self, field)) or getattr(self, field) <= 0:
                fail(field, "must be a number > 0 (m)")
        for field in ("reject_true", "reject_false", "success_reward"):
            if not _is_number(getattr(self, field)):
                fail(field, "must be a finite number")
        for field in ("use_recog3d", "use_proposal2d"):
            if not isinstance(getattr(self, field), bool):
                fail(field, "must be True or False")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "DiscriminatorConfig":
        unknown = sorted(set(values) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ValueError(f"DiscriminatorConfig: unknown fields {unknown}")
        return cls(**dict(values))

    def recognition_args(self) -> dict:
        """The keyword arguments of :func:`~ecl_jax.discriminator.recognition.level_accepts`."""
        return {"num_levels": self.num_levels, "low": self.eta_low, "k": self.neighbours,
                "min_agree": self.min_agree, "max_points": self.max_points}
