"""The plugin manager of project ``v2g``."""

from __future__ import annotations

import os

import pluggy

from v2g import hookspecs

__all__ = ["get_plugin_manager"]

DISABLE_AUTOLOAD_ENV = "V2G_DISABLE_PLUGIN_AUTOLOAD"


def get_plugin_manager(*, autoload: bool | None = None) -> pluggy.PluginManager:
    """A new plugin manager with v2g's hook specs.

    Plugins published under the entry-point group ``v2g`` are loaded unless ``autoload=False`` or the environment
    variable ``V2G_DISABLE_PLUGIN_AUTOLOAD`` is set (to anything but ``""``/``"0"``).
    """
    pm = pluggy.PluginManager(hookspecs.PROJECT_NAME)
    pm.add_hookspecs(hookspecs)
    if autoload is None:
        autoload = os.environ.get(DISABLE_AUTOLOAD_ENV, "") in ("", "0")
    if autoload:
        pm.load_setuptools_entrypoints(hookspecs.PROJECT_NAME)
    return pm
