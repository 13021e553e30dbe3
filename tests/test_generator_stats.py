"""Cycle statistics: percentiles over a window, and put latencies kept only while recording, bounded."""

from __future__ import annotations

from dmpd.generator.stats import CycleStats


def test_put_latencies_are_kept_only_when_recording_and_never_beyond_keep() -> None:
    live = CycleStats(window=16)
    for _ in range(1000):  # a client stamping every put must not grow a running generator
        live.record_put(5_000_000)
    assert live.put_latency == []
    bench = CycleStats(window=16, keep=3)
    for ns in (1, 2, 3, 4):
        bench.record_put(ns)
    assert bench.put_latency == [1, 2, 3]


def test_summary_reports_percentiles_in_microseconds_and_counts_misses() -> None:
    st = CycleStats(window=100)
    for i in range(100):
        st.record(late_ns=1_000 * (i + 1), compute_ns=50_000)
    st.misses = 2
    s = st.summary()
    assert s["cycles"] == 100 and s["misses"] == 2
    assert s["late_max_us"] == 100.0 and s["compute_p50_us"] == 50.0
    assert 49.0 <= s["late_p50_us"] <= 52.0
