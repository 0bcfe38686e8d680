from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

import v2g


def test_paper_numbers():
    assert v2g.warmup_weight(0) == 0.0
    assert v2g.warmup_weight(1) == pytest.approx(0.014 / 100)
    assert v2g.warmup_weight(50) == pytest.approx(0.007)
    assert v2g.warmup_weight(100) == pytest.approx(0.014)
    assert v2g.warmup_weight(10_000) == pytest.approx(0.014)
    assert v2g.warmup_weight(3, warmup_updates=0) == pytest.approx(0.014)
    assert v2g.cap_scale(2.0, 1.0) == pytest.approx(0.45)
    assert v2g.cap_scale(0.5, 1.0) == 1.0
    assert v2g.cap_scale(0.5, None) == 1.0


@given(n=st.integers(0, 10_000), lam=st.floats(0.0, 1.0), warmup=st.integers(0, 500))
def test_warmup_is_monotone_and_bounded(n, lam, warmup):
    w = v2g.warmup_weight(n, lambda_v2g=lam, warmup_updates=warmup)
    assert 0.0 <= w <= lam + 1e-15
    assert v2g.warmup_weight(n + 1, lambda_v2g=lam, warmup_updates=warmup) >= w
    if n == 0:
        assert w == 0.0
    if n >= warmup and n > 0:
        assert w == pytest.approx(lam)


@given(term=st.floats(0.0, 1e6), base=st.floats(0.0, 1e6), ratio=st.floats(0.01, 2.0))
def test_capped_term_never_exceeds_the_cap(term, base, ratio):
    scale = v2g.cap_scale(term, base, cap_ratio=ratio)
    assert 0.0 <= scale <= 1.0
    assert term * scale <= ratio * base * (1 + 1e-9) + 1e-300
    if term <= ratio * base:
        assert scale == 1.0


def test_errors():
    with pytest.raises(v2g.ConfigError, match="valid_updates >= 0"):
        v2g.warmup_weight(-1)
    with pytest.raises(v2g.ConfigError, match="warmup_updates >= 0"):
        v2g.warmup_weight(1, warmup_updates=-3)
    with pytest.raises(v2g.ConfigError, match="cap_ratio > 0"):
        v2g.cap_scale(1.0, 1.0, cap_ratio=0.0)
