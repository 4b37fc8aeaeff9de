"""Semantic classes of the generated houses: one table, looked up by name.

Class id 0 is ``void`` (a ray that hits nothing). Structural classes (floor, wall,
ceiling) come next, then the six ObjectNav goal categories of the paper, then the
distractor categories, then the *unlabelled* classes: objects the segmenters have no
label for (small clutter: boxes, vases, books), which they count as background, as a
detector trained on a fixed label set does with everything outside it. Instance id 0
means "no object instance" (void and structure); furniture and clutter instances are
numbered from 1 within a scene.
"""

from __future__ import annotations

CLASS_NAMES: tuple[str, ...] = (
    "void",
    "floor",
    "wall",
    "ceiling",
    # ObjectNav goal categories (the paper's six).
    "chair",
    "couch",
    "bed",
    "toilet",
    "tv",
    "potted_plant",
    # Distractors.
    "table",
    "cabinet",
    "shelf",
    "sink",
    "bathtub",
    "refrigerator",
    "lamp",
    # Unlabelled: no segmenter label, no map channel (see the module docstring).
    "clutter",
)
GOAL_CATEGORIES: tuple[str, ...] = ("chair", "couch", "bed", "toilet", "tv", "potted_plant")
STRUCTURAL_CLASSES: tuple[str, ...] = ("floor", "wall", "ceiling")
UNLABELLED_CLASSES: tuple[str, ...] = ("clutter",)
DISTRACTOR_CATEGORIES: tuple[str, ...] = tuple(
    name for name in CLASS_NAMES if name not in GOAL_CATEGORIES + STRUCTURAL_CLASSES + UNLABELLED_CLASSES + ("void",)
)
# Object classes: everything a semantic map keeps a channel for (goals first).
OBJECT_CATEGORIES: tuple[str, ...] = GOAL_CATEGORIES + DISTRACTOR_CATEGORIES

NUM_CLASSES: int = len(CLASS_NAMES)
NUM_GOAL_CATEGORIES: int = len(GOAL_CATEGORIES)
NUM_OBJECT_CATEGORIES: int = len(OBJECT_CATEGORIES)

_CLASS_ID = {name: i for i, name in enumerate(CLASS_NAMES)}

# Display colours (RGB, 0-255) for previews and map images; not used by the renderer.
CLASS_COLORS: dict[str, tuple[int, int, int]] = {
    "void": (0, 0, 0),
    "floor": (200, 200, 200),
    "wall": (90, 90, 90),
    "ceiling": (240, 240, 240),
    "chair": (230, 25, 75),
    "couch": (60, 180, 75),
    "bed": (255, 225, 25),
    "toilet": (0, 130, 200),
    "tv": (245, 130, 48),
    "potted_plant": (145, 30, 180),
    "table": (70, 240, 240),
    "cabinet": (240, 50, 230),
    "shelf": (210, 245, 60),
    "sink": (250, 190, 212),
    "bathtub": (0, 128, 128),
    "refrigerator": (170, 110, 40),
    "lamp": (128, 0, 0),
    "clutter": (150, 120, 90),
}


def class_id(name: str) -> int:
    """Returns the class id of ``name``; raises ``ValueError`` listing the valid names."""
    try:
        return _CLASS_ID[name]
    except KeyError:
        raise ValueError(
            f"unknown class name {name!r}; valid names are {', '.join(CLASS_NAMES)}"
        ) from None


def class_name(class_index: int) -> str:
    """Returns the name of class id ``class_index``."""
    if not 0 <= int(class_index) < NUM_CLASSES:
        raise ValueError(f"class id {class_index} is outside 0..{NUM_CLASSES - 1}")
    return CLASS_NAMES[int(class_index)]


def goal_index(name: str) -> int:
    """Returns the index of ``name`` among the goal categories (0..5)."""
    if name not in GOAL_CATEGORIES:
        raise ValueError(
            f"unknown goal category {name!r}; valid goal categories are {', '.join(GOAL_CATEGORIES)}"
        )
    return GOAL_CATEGORIES.index(name)


def goal_class_ids() -> tuple[int, ...]:
    """Class ids of the goal categories, in ``GOAL_CATEGORIES`` order."""
    return tuple(class_id(name) for name in GOAL_CATEGORIES)


def color_table() -> "list[tuple[int, int, int]]":
    """Display colours indexed by class id."""
    return [CLASS_COLORS[name] for name in CLASS_NAMES]
