"""Furniture templates: each category as several primitive geoms.

A template draws random dimensions and returns its geoms in the object's local
frame (origin on the floor at the footprint centre, z up, the object's *front*
facing local +x, its back at -x) together with the footprint half-extents
``(hx, hy)`` along local x and y. ``place`` moves them into the world by a yaw.
"""

from __future__ import annotations

import colorsys
import dataclasses
from typing import Callable

import numpy as np

from ecl_jax.scenes.house import quat_mul, yaw_quat

# 90-degree rotations that lay a z-axis primitive (capsule, cylinder) along x or y.
ALONG_X = np.array([np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0])
ALONG_Y = np.array([np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0])
IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


@dataclasses.dataclass
class Part:
    type_name: str
    size: tuple
    pos: tuple
    rgba: np.ndarray
    quat: np.ndarray = dataclasses.field(default_factory=lambda: IDENTITY.copy())


@dataclasses.dataclass(frozen=True)
class Surface:
    """A level top that small objects can stand on, in the template's local frame: centred
    on the footprint centre at height ``z``, half-extents ``(hx, hy)``, ``clearance`` metres
    free above it (``inf`` for an open top)."""

    z: float
    hx: float
    hy: float
    clearance: float = float("inf")


@dataclasses.dataclass
class Template:
    parts: list[Part]
    half_extents: tuple[float, float]  # footprint (hx, hy), local frame
    height: float
    surfaces: list[Surface] = dataclasses.field(default_factory=list)
    base_z: float = 0.0  # height of its bottom: above 0 it stands on another piece's surface


def instance_color(rng: np.random.Generator) -> np.ndarray:
    """A random albedo drawn the same way for every category (colour is no cue)."""
    h, s, v = rng.uniform(0, 1), rng.uniform(0.2, 0.85), rng.uniform(0.35, 0.95)
    return np.array([*colorsys.hsv_to_rgb(h, s, v), 1.0], np.float32)


def _shade(color: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    out = color.copy()
    out[:3] *= rng.uniform(0.55, 0.85)
    return out


def chair(rng) -> Template:
    c = instance_color(rng)
    legs = _shade(c, rng)
    d, w = rng.uniform(0.42, 0.55), rng.uniform(0.40, 0.52)
    seat_h, back_h = rng.uniform(0.42, 0.50), rng.uniform(0.35, 0.50)
    t = 0.05
    parts = [Part("box", (d / 2, w / 2, t / 2), (0, 0, seat_h - t / 2), c)]
    r = rng.uniform(0.018, 0.03)
    leg_len = seat_h - t
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(Part("cylinder", (r, leg_len / 2), (sx * (d / 2 - r - 0.01), sy * (w / 2 - r - 0.01), leg_len / 2), legs))
    parts.append(Part("box", (0.025, w / 2, back_h / 2), (-d / 2 + 0.025, 0, seat_h + back_h / 2), c))
    return Template(parts, (d / 2, w / 2), seat_h + back_h)


def couch(rng) -> Template:
    c = instance_color(rng)
    d, w = rng.uniform(0.80, 1.00), rng.uniform(1.5, 2.4)
    base_h, seat_h, back_h = rng.uniform(0.18, 0.28), rng.uniform(0.40, 0.46), rng.uniform(0.75, 0.9)
    arm_r = rng.uniform(0.10, 0.14)
    parts = [
        Part("box", (d / 2, w / 2, base_h / 2), (0, 0, base_h / 2), _shade(c, rng)),
        Part("box", (d / 2 - 0.1, w / 2 - 2 * arm_r, (seat_h - base_h) / 2), (0.05, 0, (seat_h + base_h) / 2), c),
        Part("box", (0.1, w / 2, back_h / 2), (-d / 2 + 0.1, 0, back_h / 2), c),
    ]
    arm_z = seat_h + 0.12 - arm_r
    for sy in (-1, 1):
        parts.append(Part("box", (d / 2, arm_r, (arm_z) / 2), (0, sy * (w / 2 - arm_r), arm_z / 2), c))
        parts.append(Part("capsule", (arm_r, d / 2 - arm_r), (0, sy * (w / 2 - arm_r), arm_z), c, ALONG_X.copy()))
    return Template(parts, (d / 2, w / 2), back_h)


def bed(rng) -> Template:
    c = instance_color(rng)
    sheet = instance_color(rng)
    length, w = rng.uniform(1.9, 2.15), rng.choice([rng.uniform(0.9, 1.1), rng.uniform(1.4, 1.8)])
    frame_h, mat_h, head_h = rng.uniform(0.2, 0.32), rng.uniform(0.18, 0.25), rng.uniform(0.9, 1.2)
    parts = [
        Part("box", (length / 2, w / 2, frame_h / 2), (0, 0, frame_h / 2), c),
        Part("box", (length / 2 - 0.05, w / 2 - 0.03, mat_h / 2), (0.02, 0, frame_h + mat_h / 2), sheet),
        Part("box", (0.04, w / 2, head_h / 2), (-length / 2 + 0.04, 0, head_h / 2), c),
    ]
    n_pillows = 1 if w < 1.2 else 2
    for k in range(n_pillows):
        y = 0.0 if n_pillows == 1 else (-1 + 2 * k) * w / 4
        parts.append(Part("ellipsoid", (0.16, min(0.3, w / 4), 0.07), (-length / 2 + 0.28, y, frame_h + mat_h + 0.05), _shade(sheet, rng)))
    return Template(parts, (length / 2, w / 2), head_h)


def toilet(rng) -> Template:
    c = instance_color(rng)
    d = rng.uniform(0.62, 0.72)
    bowl_r, bowl_h = rng.uniform(0.17, 0.21), rng.uniform(0.36, 0.42)
    tank_w, tank_h = rng.uniform(0.34, 0.44), rng.uniform(0.35, 0.45)
    parts = [
        Part("cylinder", (bowl_r * 0.7, bowl_h / 2), (d / 2 - bowl_r - 0.02, 0, bowl_h / 2), c),
        Part("ellipsoid", (bowl_r * 1.25, bowl_r, 0.06), (d / 2 - bowl_r * 1.25, 0, bowl_h), c),
        Part("box", (0.09, tank_w / 2, tank_h / 2), (-d / 2 + 0.09, 0, bowl_h + tank_h / 2 - 0.05), _shade(c, rng)),
    ]
    return Template(parts, (d / 2, max(tank_w / 2, bowl_r)), bowl_h + tank_h)


def tv(rng, base_z: float = 0.0, max_width: float = 1.4) -> Template:
    c = instance_color(rng)
    w, h = rng.uniform(0.6, 1.0) * max_width, rng.uniform(0.45, 0.8)
    foot_d = 0.22
    neck_h = rng.uniform(0.06, 0.12)
    parts = [
        Part("box", (foot_d / 2, rng.uniform(0.15, 0.3), 0.015), (0, 0, base_z + 0.015), _shade(c, rng)),
        Part("cylinder", (0.025, neck_h / 2), (0, 0, base_z + 0.03 + neck_h / 2), _shade(c, rng)),
        Part("box", (0.03, w / 2, h / 2), (0.0, 0, base_z + 0.03 + neck_h + h / 2), c),
    ]
    return Template(parts, (foot_d / 2, w / 2), base_z + 0.03 + neck_h + h)


def potted_plant(rng) -> Template:
    pot = instance_color(rng)
    leaves = instance_color(rng)
    pot_r, pot_h = rng.uniform(0.12, 0.2), rng.uniform(0.2, 0.35)
    stem_h = rng.uniform(0.15, 0.5)
    fol = rng.uniform(0.18, 0.32)
    parts = [
        Part("cylinder", (pot_r, pot_h / 2), (0, 0, pot_h / 2), pot),
        Part("capsule", (0.02, stem_h / 2), (0, 0, pot_h + stem_h / 2), _shade(leaves, rng)),
        Part("sphere", (fol,), (0, 0, pot_h + stem_h + fol * 0.6), leaves),
        Part("ellipsoid", (fol * 0.8, fol * 0.6, fol * 0.5), (fol * 0.4, fol * 0.3, pot_h + stem_h), _shade(leaves, rng)),
    ]
    r = max(pot_r, fol * 1.2)
    return Template(parts, (r, r), pot_h + stem_h + fol * 1.6)


def table(rng, low: bool = False) -> Template:
    c = instance_color(rng)
    d, w = rng.uniform(0.7, 1.0), rng.uniform(0.9, 1.8)
    h = rng.uniform(0.38, 0.48) if low else rng.uniform(0.7, 0.78)
    t = 0.04
    parts = [Part("box", (d / 2, w / 2, t / 2), (0, 0, h - t / 2), c)]
    if rng.uniform() < 0.3:
        parts.append(Part("cylinder", (0.06, (h - t) / 2), (0, 0, (h - t) / 2), _shade(c, rng)))
        parts.append(Part("cylinder", (min(d, w) * 0.35, 0.02), (0, 0, 0.02), _shade(c, rng)))
    else:
        r = rng.uniform(0.02, 0.035)
        for sx in (-1, 1):
            for sy in (-1, 1):
                parts.append(Part("cylinder", (r, (h - t) / 2), (sx * (d / 2 - 0.06), sy * (w / 2 - 0.06), (h - t) / 2), _shade(c, rng)))
    return Template(parts, (d / 2, w / 2), h, [Surface(h, d / 2 - 0.04, w / 2 - 0.04)])


def cabinet(rng, height: "float | None" = None) -> Template:
    c = instance_color(rng)
    d, w = rng.uniform(0.4, 0.6), rng.uniform(0.6, 1.4)
    h = rng.uniform(0.5, 1.0) if height is None else height
    parts = [
        Part("box", (d / 2, w / 2, (h - 0.03) / 2), (0, 0, (h - 0.03) / 2), c),
        Part("box", (d / 2 + 0.01, w / 2 + 0.01, 0.015), (0, 0, h - 0.015), _shade(c, rng)),
        Part("capsule", (0.012, w / 4), (d / 2 + 0.015, 0, h * 0.75), _shade(c, rng), ALONG_Y.copy()),
    ]
    return Template(parts, (d / 2 + 0.03, w / 2 + 0.01), h, [Surface(h, d / 2 - 0.02, w / 2 - 0.02)])


def shelf(rng) -> Template:
    c = instance_color(rng)
    d, w, h = rng.uniform(0.28, 0.4), rng.uniform(0.7, 1.2), rng.uniform(1.2, 2.0)
    t = 0.025
    parts = [Part("box", (d / 2, t / 2, h / 2), (0, s * (w / 2 - t / 2), h / 2), c) for s in (-1, 1)]
    n_boards = int(rng.integers(3, 5))
    spacing = (h - 0.08) / (n_boards - 1)
    for k in range(n_boards):
        z = 0.05 + k * spacing
        parts.append(Part("box", (d / 2, w / 2 - t, t / 2), (0, 0, z), _shade(c, rng)))
    surfaces = [Surface(0.05 + k * spacing + t / 2, d / 2 - 0.02, w / 2 - t - 0.02,
                        spacing - t if k < n_boards - 1 else float("inf")) for k in range(n_boards)]
    return Template(parts, (d / 2, w / 2), h, surfaces)


def sink(rng) -> Template:
    c = instance_color(rng)
    basin_r = rng.uniform(0.2, 0.27)
    h = rng.uniform(0.8, 0.9)
    parts = [
        Part("cylinder", (0.08, (h - 0.1) / 2), (0, 0, (h - 0.1) / 2), _shade(c, rng)),
        Part("ellipsoid", (basin_r * 0.8, basin_r, 0.1), (0.02, 0, h - 0.08), c),
        Part("capsule", (0.015, 0.06), (-basin_r * 0.6, 0, h + 0.02), _shade(c, rng)),
    ]
    return Template(parts, (basin_r * 0.85, basin_r), h + 0.08)


def bathtub(rng) -> Template:
    c = instance_color(rng)
    length, w, h = rng.uniform(1.5, 1.75), rng.uniform(0.7, 0.8), rng.uniform(0.5, 0.6)
    parts = [
        Part("box", (w / 2, length / 2, h / 2 - 0.02), (0, 0, h / 2 - 0.02), c),
        Part("box", (w / 2 + 0.02, length / 2 + 0.02, 0.02), (0, 0, h - 0.02), _shade(c, rng)),
    ]
    return Template(parts, (w / 2 + 0.02, length / 2 + 0.02), h)


def refrigerator(rng) -> Template:
    c = instance_color(rng)
    d, w, h = rng.uniform(0.6, 0.75), rng.uniform(0.6, 0.9), rng.uniform(1.6, 1.95)
    parts = [
        Part("box", (d / 2, w / 2, h / 2), (0, 0, h / 2), c),
        Part("capsule", (0.015, h * 0.15), (d / 2 + 0.02, w / 2 - 0.08, h * 0.6), _shade(c, rng)),
    ]
    return Template(parts, (d / 2 + 0.04, w / 2), h)


def lamp(rng) -> Template:
    c = instance_color(rng)
    h = rng.uniform(1.2, 1.7)
    shade_r = rng.uniform(0.15, 0.24)
    parts = [
        Part("cylinder", (rng.uniform(0.12, 0.16), 0.015), (0, 0, 0.015), _shade(c, rng)),
        Part("capsule", (0.015, (h - 0.3) / 2), (0, 0, (h - 0.3) / 2 + 0.03), _shade(c, rng)),
        Part("cylinder", (shade_r, 0.12), (0, 0, h - 0.12), c),
    ]
    return Template(parts, (shade_r, shade_r), h)


def clutter(rng, on_floor: bool, base_z: float = 0.0, max_height: float = float("inf"),
            max_half: float = float("inf")) -> "Template | None":
    """A small unlabelled object (class ``clutter``): on the floor a box, a stack of two, a
    basket or a floor vase (0.2-0.9 m tall); on a surface at ``base_z`` a box, books, a
    vase, a bottle or a bowl (0.05-0.4 m). ``None`` when the drawn one does not fit
    ``max_height`` (m above ``base_z``) and ``max_half`` (footprint half-side, m)."""
    c = instance_color(rng)
    kinds = ("box", "stack", "basket", "floor_vase") if on_floor else ("box", "books", "vase", "bottle", "bowl")
    kind = kinds[int(rng.integers(len(kinds)))]
    z = base_z
    if kind in ("box", "stack"):
        scale = (0.12, 0.3, 0.2, 0.6) if on_floor else (0.05, 0.15, 0.08, 0.3)
        hx, hy, h = rng.uniform(*scale[:2]), rng.uniform(*scale[:2]), rng.uniform(*scale[2:])
        parts = [Part("box", (hx, hy, h / 2), (0, 0, z + h / 2), c)]
        height, half = h, max(hx, hy)
        if kind == "stack":
            hx2, hy2, h2 = hx * rng.uniform(0.6, 0.95), hy * rng.uniform(0.6, 0.95), rng.uniform(0.15, 0.35)
            parts.append(Part("box", (hx2, hy2, h2 / 2), (0, 0, z + h + h2 / 2), instance_color(rng)))
            height = h + h2
    elif kind == "books":
        w, d, h = rng.uniform(0.12, 0.2), rng.uniform(0.08, 0.14), rng.uniform(0.04, 0.22)
        parts = [Part("box", (d, w, h / 2), (0, 0, z + h / 2), c)]
        height, half = h, max(d, w)
    elif kind in ("basket", "floor_vase", "vase", "bottle"):
        r, h = {"basket": ((0.14, 0.26), (0.22, 0.45)), "floor_vase": ((0.1, 0.18), (0.45, 0.9)),
                "vase": ((0.05, 0.11), (0.15, 0.4)), "bottle": ((0.03, 0.05), (0.18, 0.35))}[kind]
        r, h = rng.uniform(*r), rng.uniform(*h)
        parts = [Part("cylinder", (r, h / 2), (0, 0, z + h / 2), c)]
        height, half = h, r
        if kind in ("floor_vase", "vase"):  # a bulge
            parts.append(Part("ellipsoid", (r * 1.3, r * 1.3, h * 0.25), (0, 0, z + h * 0.4), _shade(c, rng)))
            half = r * 1.3
    else:  # bowl
        r = rng.uniform(0.08, 0.16)
        h = r * rng.uniform(0.4, 0.7)
        parts = [Part("ellipsoid", (r, r, h), (0, 0, z), c)]
        height, half = h, r
    if height > max_height or half > max_half:
        return None
    return Template(parts, (half, half), z + height, base_z=base_z)


TEMPLATES: dict[str, Callable[..., Template]] = {
    "chair": chair, "couch": couch, "bed": bed, "toilet": toilet, "tv": tv,
    "potted_plant": potted_plant, "table": table, "cabinet": cabinet, "shelf": shelf,
    "sink": sink, "bathtub": bathtub, "refrigerator": refrigerator, "lamp": lamp,
}


def place(template: Template, x: float, y: float, yaw: float):
    """Yields (type_name, size, world_pos, world_quat, rgba) for each part."""
    c, s = np.cos(yaw), np.sin(yaw)
    qz = yaw_quat(yaw)
    for part in template.parts:
        px, py, pz = part.pos
        yield (part.type_name, part.size, (x + c * px - s * py, y + s * px + c * py, pz),
               quat_mul(qz, part.quat), part.rgba)
