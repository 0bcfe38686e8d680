"""Fixtures of the data tests."""

from __future__ import annotations

import pytest

from .scenes import make_tiny_scene


@pytest.fixture
def tiny_scene(tmp_path):
    """A 10-view 40 x 30 scene with depth_gt (the last view has none): ``(root, truth)``."""
    root = tmp_path / "scene"
    return root, make_tiny_scene(root, depth=True)
