"""Fixtures of the demo-scene tests."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def demo_root(tmp_path_factory):
    """The demo scene, generated once per test session into a temporary cache."""
    from v2g.reference_pipelines.demo_scene.generate import ensure_demo_scene

    return ensure_demo_scene(tmp_path_factory.mktemp("v2g_cache"))
