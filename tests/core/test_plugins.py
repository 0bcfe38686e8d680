from __future__ import annotations

import importlib.metadata
import sys
import types

import pytest
import torch

import v2g
from tests.core.conftest import ExactTeacher as _ExactTeacher
from tests.core.conftest import indexed_frames as _indexed_frames
from tests.core.conftest import look_cameras


@pytest.fixture
def pm():
    manager = v2g.get_plugin_manager(autoload=False)
    yield manager
    manager.check_pending()


def test_hook_names_are_prefixed():
    names = [n for n in dir(v2g.hookspecs) if n.startswith("v2g_")]
    assert set(names) == {
        "v2g_clip_restored",
        "v2g_pseudo_views_reset",
        "v2g_before_backward",
        "v2g_teacher_flow",
        "v2g_select_pair",
        "v2g_render_depth",
        "v2g_after_step",
        "v2g_adapter_info",
    }


def test_host_lifecycle_through_hooks(pm):
    cams = look_cameras(4, dtype=torch.float32)
    reg = v2g.V2GRegularizer(teacher=_ExactTeacher(cams, 3.0))
    pm.register(reg)
    pm.hook.v2g_clip_restored(frames=_indexed_frames(4), cameras=cams, clip_id="round0")
    assert reg.clip_ids == ["round0"]
    depth = torch.full((1, 1, 12, 16), 2.0, requires_grad=True)
    terms = pm.hook.v2g_before_backward(base_loss=torch.tensor(1.0), render_depth=lambda c, g: depth)
    assert len(terms) == 1 and terms[0].requires_grad
    pm.hook.v2g_pseudo_views_reset()
    assert reg.clip_ids == []


def test_first_result_hooks_replace_pieces(pm):
    cams = look_cameras(4, dtype=torch.float32)
    log = []

    class Plugin:
        @v2g.hookimpl
        def v2g_teacher_flow(self, images_a, images_b):
            return _ExactTeacher(cams, 3.0)(images_a, images_b)

        @v2g.hookimpl
        def v2g_select_pair(self, candidates, generator, step):
            return ("c", 0, 2)

        @v2g.hookimpl
        def v2g_render_depth(self, cameras, requires_grad):
            return torch.full((1, 1, 12, 16), 3.0), None

        @v2g.hookimpl
        def v2g_after_step(self, info):
            log.append(info["pair"])

    pm.register(Plugin())

    class Failing:
        def __call__(self, a, b):
            raise AssertionError("the configured teacher must not run when a plugin answers")

    reg = v2g.V2GRegularizer(teacher=Failing(), plugin_manager=pm)
    reg.add_clip(_indexed_frames(4), cams, clip_id="c")
    out = reg.step(base_loss=1.0)
    assert (
        out.info["pair"] == ("c", 0, 2) and log == [("c", 0, 2)] and out.info["raw_loss"] < 1e-4
    )  # fp16 cache


def test_entry_points_register_plugins(monkeypatch):
    module = types.ModuleType("fake_v2g_plugin")

    @v2g.hookimpl
    def v2g_after_step(info):
        info["seen_by_fake"] = True

    module.v2g_after_step = v2g_after_step
    monkeypatch.setitem(sys.modules, "fake_v2g_plugin", module)

    class _Dist:
        metadata = {"name": "fake-dist"}
        version = "1.0"
        entry_points = [importlib.metadata.EntryPoint("fake", "fake_v2g_plugin", "v2g")]
        files = ()

        def _normalized_name(self):
            return "fake_dist"

    monkeypatch.setattr(importlib.metadata, "distributions", lambda: [_Dist()])
    monkeypatch.delenv("V2G_DISABLE_PLUGIN_AUTOLOAD", raising=False)
    pm = v2g.get_plugin_manager()
    assert pm.get_plugin("fake") is module
    pm.check_pending()
    monkeypatch.setenv("V2G_DISABLE_PLUGIN_AUTOLOAD", "1")
    assert v2g.get_plugin_manager().get_plugin("fake") is None


def test_misspelled_hook_is_caught(pm):
    class Typo:
        @v2g.hookimpl
        def v2g_clip_restord(self, frames):
            pass

    pm.register(Typo())
    import pluggy

    with pytest.raises(pluggy.PluginValidationError, match="unknown hook"):
        pm.check_pending()
    pm.unregister(name=pm.get_name(next(iter(pm.get_plugins()))))


def test_teacher_hook_gets_clip_frames_and_cameras_and_old_signatures_still_work(pm):
    cams = look_cameras(4, dtype=torch.float32)
    seen = []

    class New:
        @v2g.hookimpl
        def v2g_teacher_flow(self, images_a, images_b, clip_id, index_a, index_b, cameras_a, cameras_b):
            seen.append((clip_id, index_a, index_b, len(cameras_a), len(cameras_b)))
            assert torch.equal(cameras_a.w2c, cams[index_a].w2c) and torch.equal(cameras_b.K, cams[index_b].K)
            return _ExactTeacher(cams, 3.0)(images_a, images_b)

    pm.register(New())
    reg = v2g.V2GRegularizer(teacher=_ExactTeacher(cams, 3.0), plugin_manager=pm)
    reg.add_clip(_indexed_frames(4), cams, clip_id="round2/clip1")
    assert seen and all(s[0] == "round2/clip1" for s in seen)
    assert sorted(zip(seen[0][1], seen[0][2]))[:2] == [(0, 1), (0, 2)] and seen[0][3] == len(seen[0][1])
