"""Photometric neighbours: training frames of the same sequence close in frame index.

The paper picks a neighbouring image "from the same sequence with difference
in index less or equal to 10"; we store, for each training frame, every
training frame with 0 < |index difference| <= N, so the sampler can choose.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from reloc_cli.data.frame import Frame
from reloc_cli.errors import ConfigError


def build_neighbours(frames: list[Frame], max_index_distance: int) -> tuple[np.ndarray, np.ndarray]:
    """Neighbour lists as offsets + index.

    Returns:
        offsets_F1: (F + 1,) int64; frame f's neighbours are index[offsets[f]:offsets[f + 1]].
        index_E: (E,) int64 frame indices, sorted by frame index within each list.
        Test frames (and training frames alone in their sequence) have empty lists.
    """
    if max_index_distance < 0:
        raise ConfigError(f"--neighbours must be >= 0, got {max_index_distance}")
    by_sequence: dict[str, list[int]] = defaultdict(list)
    for i, frame in enumerate(frames):
        if frame.split == "train":
            by_sequence[frame.sequence].append(i)

    lists: list[np.ndarray] = [np.zeros(0, np.int64)] * len(frames)
    for members in by_sequence.values():
        members_S = np.array(sorted(members, key=lambda i: (frames[i].index, i)), np.int64)
        index_S = np.array([frames[i].index for i in members_S], np.int64)
        for j, f in enumerate(members_S):
            # Binary search on the sorted indices: O(S log S) per sequence.
            lo = np.searchsorted(index_S, index_S[j] - max_index_distance, side="left")
            hi = np.searchsorted(index_S, index_S[j] + max_index_distance, side="right")
            window = np.arange(lo, hi)
            keep = index_S[window] != index_S[j]
            lists[int(f)] = members_S[window[keep]]

    offsets = np.zeros(len(frames) + 1, np.int64)
    offsets[1:] = np.cumsum([len(x) for x in lists])
    index = np.concatenate(lists) if lists else np.zeros(0, np.int64)
    return offsets, index.astype(np.int64)
