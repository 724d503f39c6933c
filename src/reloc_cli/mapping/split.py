"""The map's test split: blocks of consecutive frames, not every Nth frame.

Every Nth frame puts each test view between two training views a few
centimetres away, which measures interpolation, not relocalization. Here the
registered frames, in time order (video) or name order (photos), are cut into
``blocks`` runs of equal length; the test frames are a block of
``fraction`` x the run's length in the middle of each run, so test views are
next to training views only at the two ends of each block.
"""

from __future__ import annotations

import numpy as np

from reloc_cli.errors import ConfigError
from reloc_cli.mapping.config import DEFAULT_BLOCKS, DEFAULT_FRACTION


def block_test_positions(
    count: int, fraction: float = DEFAULT_FRACTION, blocks: int = DEFAULT_BLOCKS
) -> list[int]:
    """Positions (0..count-1, in time order) of the test frames: ``blocks`` blocks
    holding about ``fraction`` of the frames, one in the middle of each equal run."""
    if not 0.0 < fraction < 1.0:
        raise ConfigError(f"--test-fraction must be in (0, 1), got {fraction}")
    if blocks < 1:
        raise ConfigError(f"--test-blocks must be at least 1, got {blocks}")
    if count < 2:
        return []
    total = min(count - 1, max(1, round(fraction * count)))
    blocks = min(blocks, total)
    sizes = np.full(blocks, total // blocks)
    sizes[: total % blocks] += 1
    edges = np.linspace(0, count, blocks + 1)
    out: list[int] = []
    for k in range(blocks):
        lo, hi = edges[k], edges[k + 1]
        start = round((lo + hi) / 2 - sizes[k] / 2)
        start = max(int(np.ceil(lo)), min(start, int(hi) - int(sizes[k])))
        out.extend(range(start, start + int(sizes[k])))
    return sorted(set(out))
