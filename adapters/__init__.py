"""Host adapters (GenFusion-, ViewCrafter-, GSFixer-style loops), installed as ``v2g.adapters``.

Never imported by ``import v2g``; import the host module you need (importing it loads no host code):

- :mod:`v2g.adapters.genfusion`, :mod:`v2g.adapters.gsfixer`, :mod:`v2g.adapters.viewcrafter`: ``install(...)``
  wraps the host at run time (``adapter.uninstall()`` restores it exactly), or patch the host by hand
  (``docs/integration/<host>.md``);
- :mod:`v2g.adapters.graphdeco`, :mod:`v2g.adapters.gsplat`: manual patches for upstream 3DGS and gsplat trainers;
- :mod:`v2g.adapters.conventions` (cameras), :mod:`v2g.adapters.depth` (depth providers),
  :mod:`v2g.adapters.drift` (pose-drift guard). See ``docs/adapters.md``.
"""
