"""The seed scheme: which seeds belong to which split, and which to which training stage.

Seeds carry their split: train in [0, 1e9), val in [1e9, 2e9), test in [2e9, 3e9). Inside a split,
stage s draws the indices [s * STAGE_OFFSET, (s + 1) * STAGE_OFFSET), so the stages of a staged
(DAgger) run never share a scene.
"""

from __future__ import annotations

SPLIT_SIZE = 1_000_000_000
SPLITS = {"train": 0, "val": SPLIT_SIZE, "test": 2 * SPLIT_SIZE}
STAGE_OFFSET = 10_000_000  # stage s draws split indices [s * STAGE_OFFSET, (s + 1) * STAGE_OFFSET)


def split_of(seed: int) -> str:
    for name, base in SPLITS.items():
        if base <= seed < base + SPLIT_SIZE:
            return name
    raise ValueError(f"seed {seed} lies in no split (0 <= seed < {3 * SPLIT_SIZE})")


def split_seed(split: str, index: int) -> int:
    """The `index`-th seed of a split."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose from {', '.join(SPLITS)}")
    if not 0 <= index < SPLIT_SIZE:
        raise ValueError(f"index {index} out of range")
    return SPLITS[split] + index


def episode_seed(split: str, stage: int, index: int) -> int:
    """Seed of episode `index` (of any regime) in `stage` of `split`."""
    if not 0 <= index < STAGE_OFFSET:
        raise ValueError(f"episode index {index} outside [0, {STAGE_OFFSET})")
    return split_seed(split, stage * STAGE_OFFSET + index)
