"""``bi-flowgs bench``: methods x view settings x seeds under identical settings, and the report folder.

- :mod:`.methods`: method specs (``3dgs``, ``pseudo:R[+F]``, ``v2g:R[+F][@lam=L][@raw]``) and the restorer
  wrapper that applies one artefact-family set;
- :mod:`.runner`: one run with an evaluation callback (curves), timings, V2G statistics, teacher diagnostics
  and fingerprints of what it used;
- :mod:`.suite`: the loop over settings, joint evaluation (intersection across methods, :mod:`..evaluate`) and
  aggregation over seeds;
- :mod:`.report` and :mod:`.plots`: Markdown, PNG, JSON and a static HTML page.

The command line is :mod:`..cli.bench`. See ``docs/bench.md``.
"""

from __future__ import annotations

from .report import write_report
from .suite import BenchSettings, run_bench

__all__ = ["BenchSettings", "run_bench", "write_report"]
