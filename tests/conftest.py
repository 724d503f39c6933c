"""Shared fixtures: the box room (helpers/box_scene.py), the bad-input fixtures
(helpers/bad_input.py), and the real sample data, which tests skip outside CI when
it is absent."""

from __future__ import annotations

import inspect
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

pytest.register_assert_rewrite("helpers")  # their asserts report like a test's

from helpers.box_scene import BoxScene, build_box_scene  # noqa: E402

pytest_plugins = ["helpers.bad_input"]

REPO_ROOT = Path(__file__).resolve().parents[1]


def sample_data_root() -> Path:
    return Path(os.environ.get("RELOC_SAMPLE_DATA", REPO_ROOT.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def sample_data() -> Path:
    """Root of the real sample data; fails in CI (RELOC_REQUIRE_SAMPLE_DATA=1), else skips."""
    root = sample_data_root()
    if not root.is_dir():
        if os.environ.get("RELOC_REQUIRE_SAMPLE_DATA") == "1":
            pytest.fail(f"sample data required but not found at {root}")
        pytest.skip(f"sample data not found at {root} (set RELOC_SAMPLE_DATA)")
    return root


@pytest.fixture(scope="session")
def box_scenes(tmp_path_factory: pytest.TempPathFactory) -> Callable[..., BoxScene]:
    """``box_scenes(**options)``: the box room ``build_box_scene`` renders with these
    options, built once a session for each set of options. Tests only read it: one
    that changes a scene copies it, or builds its own with ``build_box_scene``."""
    signature = inspect.signature(build_box_scene)
    built: dict[tuple[tuple[str, Any], ...], BoxScene] = {}

    def get(**options: Any) -> BoxScene:
        bound = signature.bind_partial(**options)
        bound.apply_defaults()  # so that options spelled out as their defaults share one
        key = tuple(bound.arguments.items())
        if key not in built:
            built[key] = build_box_scene(tmp_path_factory.mktemp("box"), **options)
        return built[key]

    return get


@pytest.fixture(scope="module")
def box(request: pytest.FixtureRequest, box_scenes: Callable[..., BoxScene]) -> BoxScene:
    """The module's box room: ``build_box_scene``'s defaults (64x48, two training
    sequences of 8 frames, 3 test frames), or the options of its ``BOX_OPTIONS``."""
    return box_scenes(**getattr(request.module, "BOX_OPTIONS", {}))
