"""Image seeds of synthetic datasets: disjoint across splits (:func:`image_seed`).

Image ``i`` of a dataset with seed ``S`` and split ``k`` is rendered from
``image_seed(S, k, i)``; :mod:`seethrough_pgm.synth.dataset` (which re-exports these names)
writes datasets with them, :func:`seethrough_pgm.synth.looks.contact_sheet` shows them.
"""

from __future__ import annotations

__all__ = ["SPLITS", "image_seed"]

#: Split ids used in image seeds.
SPLITS = {"none": 0, "train": 1, "val": 2, "test": 3}
_SEED_STRIDE = 10_000_000


def image_seed(seed: int, split: str, i: int) -> int:
    """Seed of image ``i``: ``(4 * seed + SPLITS[split]) * 10**7 + i`` (disjoint across splits)."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; known: {list(SPLITS)}")
    if not 0 <= i < _SEED_STRIDE:
        raise ValueError(f"image index must be in [0, {_SEED_STRIDE}), got {i}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    return (4 * int(seed) + SPLITS[split]) * _SEED_STRIDE + int(i)
