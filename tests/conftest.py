"""Settings for the whole suite.

The suite runs in two pytest-xdist workers (``-n 2`` in pyproject.toml; ``-n 0`` runs it in one process). Each
worker, and every process its tests start, computes with one thread: two workers of two threads each on a 2-core
machine spent more time contending than computing.
"""

from __future__ import annotations

import os

import pytest


def pytest_configure(config: pytest.Config) -> None:
    if os.environ.get("PYTEST_XDIST_WORKER"):
        os.environ["OMP_NUM_THREADS"] = "1"
        import torch

        torch.set_num_threads(1)
