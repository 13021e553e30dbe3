"""The summary's percentiles (a partial sort in a scratch ring) are numpy's linear percentiles."""

from __future__ import annotations

import numpy as np
import pytest

from dmpd.generator.stats import CycleStats, _percentiles


@pytest.mark.parametrize("n", [1, 2, 3, 7, 100, 2048])
def test_percentiles_match_numpy_linear_percentiles(n: int) -> None:
    rng = np.random.default_rng(n)
    samples = rng.integers(0, 10**7, n)
    scratch = np.zeros(2048, dtype=np.int64)
    qs = (0.0, 12.3, 50.0, 99.0, 100.0)
    got = _percentiles(samples, scratch, qs)
    assert got == pytest.approx(list(np.percentile(samples, qs)), rel=1e-12, abs=1e-6)


def test_summary_leaves_the_window_as_recorded() -> None:
    st = CycleStats(window=8)
    for i in range(12):  # the ring wraps: the window holds the last 8, in ring order
        st.record(late_ns=1_000 * (12 - i), compute_ns=1_000 * i)
    before = st._late.copy(), st._compute.copy()
    s = st.summary()
    assert np.array_equal(st._late, before[0]) and np.array_equal(st._compute, before[1])
    assert s["compute_p50_us"] == pytest.approx(float(np.percentile(np.arange(4, 12), 50)), abs=0.05)
    assert s["late_max_us"] == 12.0
