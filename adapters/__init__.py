"""Host adapters (GenFusion-, ViewCrafter-, GSFixer-style loops), installed as ``v2g.adapters``.

Never imported by ``import v2g``; import the host module you need, e.g. ``v2g.adapters.gsplat``.
"""
