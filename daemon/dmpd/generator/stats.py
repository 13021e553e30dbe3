"""Cycle statistics of the generator: lateness, compute time, missed cycles, put-to-command latency.

Samples go into preallocated rings (the last ``window`` cycles) so that recording allocates nothing;
percentiles are computed only when a summary is asked for (once a second), by a partial sort of a copy in a
preallocated scratch ring (numpy's linear percentile, without np.percentile's overhead: ~15 us instead of
~200 us on the 2-core VM). ``keep`` > 0 also keeps every sample of a run up to that many (benchmarks).
"""

from __future__ import annotations

import numpy as np

WINDOW = 2048


def _percentiles(samples: np.ndarray, scratch: np.ndarray, qs: tuple[float, ...]) -> list[float]:
    """Percentiles ``qs`` (0..100) of ``samples`` (1-D, not empty) by linear interpolation between the
    closest ranks, as ``np.percentile`` does by default; sorts a copy in ``scratch`` partially."""
    n = samples.shape[0]
    work = scratch[:n]
    np.copyto(work, samples)
    ranks = []
    for q in qs:
        pos = q / 100.0 * (n - 1)
        lo = int(pos)
        ranks += [lo, min(lo + 1, n - 1)]
    work.partition(sorted(set(ranks)))
    out = []
    for q in qs:
        pos = q / 100.0 * (n - 1)
        lo = int(pos)
        a, b = float(work[lo]), float(work[min(lo + 1, n - 1)])
        out.append(a + (b - a) * (pos - lo))
    return out


class CycleStats:
    """Lateness (wake-up minus deadline) and compute time per cycle in ns, misses, put latencies."""

    def __init__(self, window: int = WINDOW, keep: int = 0) -> None:
        self._late = np.zeros(window, dtype=np.int64)
        self._compute = np.zeros(window, dtype=np.int64)
        self._scratch = np.zeros(window, dtype=np.int64)
        self._window = window
        self._i = 0
        self.cycles = 0
        self.misses = 0
        self.late_max = 0
        self.compute_max = 0
        self._keep = keep
        self.all_late = np.zeros(keep, dtype=np.int64)
        self.all_compute = np.zeros(keep, dtype=np.int64)
        self.put_latency: list[int] = []

    def record_put(self, latency_ns: int) -> None:
        """A put-to-command latency; kept only when recording (``keep`` > 0, benchmarks), at most ``keep``:
        a long-running generator must not grow a list with every put a client stamps."""
        if len(self.put_latency) < self._keep:
            self.put_latency.append(latency_ns)

    def record(self, late_ns: int, compute_ns: int) -> None:
        i = self._i
        self._late[i] = late_ns
        self._compute[i] = compute_ns
        i += 1
        self._i = 0 if i == self._window else i
        if self.cycles < self._keep:
            self.all_late[self.cycles] = late_ns
            self.all_compute[self.cycles] = compute_ns
        self.cycles += 1
        if late_ns > self.late_max:
            self.late_max = late_ns
        if compute_ns > self.compute_max:
            self.compute_max = compute_ns

    def summary(self) -> dict[str, float | int]:
        """Percentiles over the window (microseconds), all-time maxima, miss and cycle counts."""
        n = min(self.cycles, self._late.shape[0])
        out: dict[str, float | int] = {"cycles": self.cycles, "misses": self.misses}
        if n:
            late = _percentiles(self._late[:n], self._scratch, (50.0, 99.0))
            comp = _percentiles(self._compute[:n], self._scratch, (50.0, 99.0))
            out.update(
                late_p50_us=round(late[0] / 1e3, 1),
                late_p99_us=round(late[1] / 1e3, 1),
                late_max_us=round(self.late_max / 1e3, 1),
                compute_p50_us=round(comp[0] / 1e3, 1),
                compute_p99_us=round(comp[1] / 1e3, 1),
                compute_max_us=round(self.compute_max / 1e3, 1),
            )
        return out
