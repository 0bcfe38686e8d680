"""Renderer tests run single-threaded: their scenes are tiny, and on a shared 2-core machine the intra-op thread
pool's wake-ups cost more than the work (a 9x7 render takes ~9 ms on one thread, 40-80 ms on two under load)."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True, scope="module")
def _single_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
