"""Neighbour lists obey the rule exactly: same sequence, training only, 0 < |dindex| <= N."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from reloc_cli.data.frame import Frame
from reloc_cli.errors import ConfigError
from reloc_cli.scene.neighbours import build_neighbours


def _frame(i: int, split: str, sequence: str, index: int) -> Frame:
    return Frame(
        name=f"f{i}",
        image_path=Path(f"/x/f{i}.png"),
        world_from_cam=np.eye(4),
        K=np.eye(3),
        width=4,
        height=4,
        split=split,  # type: ignore[arg-type]
        sequence=sequence,
        index=index,
    )


def _expected(frames: list[Frame], n: int) -> list[set[int]]:
    out = []
    for f in frames:
        if f.split != "train":
            out.append(set())
            continue
        out.append(
            {
                j
                for j, g in enumerate(frames)
                if g.split == "train"
                and g.sequence == f.sequence
                and 0 < abs(g.index - f.index) <= n
            }
        )
    return out


frames_strategy = st.lists(
    st.tuples(
        st.sampled_from(["train", "test"]), st.sampled_from(["a", "b", "c"]), st.integers(0, 30)
    ),
    max_size=40,
)


@settings(max_examples=150, deadline=None)
@given(frames_strategy, st.integers(0, 12))
def test_matches_brute_force(spec, n):
    frames = [_frame(i, *s) for i, s in enumerate(spec)]
    offsets, index = build_neighbours(frames, n)
    assert offsets.shape == (len(frames) + 1,) and offsets[0] == 0 and offsets[-1] == len(index)
    for f, want in enumerate(_expected(frames, n)):
        got = index[offsets[f] : offsets[f + 1]]
        assert len(got) == len(set(got.tolist())), "no duplicates"
        assert set(got.tolist()) == want


def test_small_example():
    frames = [
        _frame(0, "train", "s1", 0),
        _frame(1, "train", "s1", 1),
        _frame(2, "train", "s1", 5),
        _frame(3, "test", "s1", 2),
        _frame(4, "train", "s2", 1),
    ]
    offsets, index = build_neighbours(frames, 2)
    lists = [index[offsets[f] : offsets[f + 1]].tolist() for f in range(5)]
    assert lists == [[1], [0], [], [], []]


def test_negative_distance_rejected():
    with pytest.raises(ConfigError):
        build_neighbours([], -1)
