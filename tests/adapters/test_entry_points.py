"""The adapters are published as plugins in the ``v2g`` entry-point group (pyproject) and describe themselves."""

from __future__ import annotations

import importlib.metadata

import v2g

ADAPTERS = {"genfusion", "gsfixer", "viewcrafter", "graphdeco", "gsplat"}


def test_entry_points_are_declared():
    names = {ep.name for ep in importlib.metadata.entry_points(group="v2g")}
    assert ADAPTERS <= names


def test_autoloaded_adapters_describe_themselves(monkeypatch):
    monkeypatch.delenv("V2G_DISABLE_PLUGIN_AUTOLOAD", raising=False)
    pm = v2g.get_plugin_manager()
    pm.check_pending()
    infos = {info["name"]: info for info in pm.hook.v2g_adapter_info()}
    assert ADAPTERS <= set(infos)
    for name in ("genfusion", "gsfixer", "viewcrafter"):
        module, func = infos[name]["install"].split(":")
        assert callable(getattr(importlib.import_module(module), func))
