"""Train/val/test splits of generated scenes with seeds that never overlap.

The scene seed of index ``i`` in a split is ``3 * (base_seed * 2**20 + i) + split_id``:
seeds of different splits differ modulo 3, so no two splits share a scene.
Defaults follow the paper's Gibson-tiny protocol (25 train, 5 val scenes).
"""

from __future__ import annotations

SPLIT_IDS: dict[str, int] = {"train": 0, "val": 1, "test": 2}
DEFAULT_NUM_SCENES: dict[str, int] = {"train": 25, "val": 5, "test": 5}
_MAX_INDEX = 2**20


def scene_seeds(split: str, num: "int | None" = None, base_seed: int = 0) -> list[int]:
    """The ``num`` scene seeds of ``split`` (default: the split's default count)."""
    if split not in SPLIT_IDS:
        raise ValueError(f"split={split!r}: must be one of {', '.join(SPLIT_IDS)}")
    num = DEFAULT_NUM_SCENES[split] if num is None else num
    if not isinstance(num, int) or not 1 <= num <= _MAX_INDEX:
        raise ValueError(f"num={num!r}: must be an integer in [1, {_MAX_INDEX}]")
    if not isinstance(base_seed, int) or base_seed < 0:
        raise ValueError(f"base_seed={base_seed!r}: must be a non-negative integer")
    return [3 * (base_seed * _MAX_INDEX + i) + SPLIT_IDS[split] for i in range(num)]


def split_of_seed(seed: int) -> str:
    """The split a scene seed belongs to."""
    return {v: k for k, v in SPLIT_IDS.items()}[int(seed) % 3]
