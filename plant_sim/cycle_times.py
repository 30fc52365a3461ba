"""A per-cycle duration (the plant's cycle latency, its own step) in fixed memory, for a run
of any length.

The bus thread appends one float a cycle to :attr:`CycleTimes.block` (an ``array('d')``:
the same ``append`` as the per-run array it replaces); another thread, or the figures, *fold*
the block now and then: its samples go into

- the exact samples, for the first :data:`EXACT_SAMPLES` cycles (preallocated, so memory
  does not grow while they fill): a run that short reports ``numpy.percentile`` of every
  sample, to the bit what it reported when it kept them all;
- a log-bucket histogram of every sample (:data:`BUCKET_RATIO`: a bucket's geometric middle
  is within :data:`RELATIVE_PRECISION` (1 %) of every value in it), for longer runs: p50 and
  p99 within 1 % of ``numpy.percentile`` of all the samples, the max and the count exact;
- ``sink`` (optional), which gets each folded block in order (the plant process streams the
  cycle latencies to ``cycle_latency_s.npy`` on disk).

Folding takes a copy of the block's first ``n`` samples and deletes them (two C calls on the
array): samples appended meanwhile by the other thread stay at the block's end, so nothing is
lost or counted twice (under the GIL, as every thread of the plant runs).
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Callable

import numpy as np

EXACT_SAMPLES = 1 << 16
"""Samples kept exact (the first cycles): 512 KiB a series."""

RELATIVE_PRECISION = 0.01
"""A histogram figure is within this fraction of the value it stands for."""

BUCKET_RATIO = (1.0 + RELATIVE_PRECISION) ** 2
"""Ratio of a bucket's upper to lower edge: its geometric middle is within
:data:`RELATIVE_PRECISION` of both edges."""

LOWEST_S = 1e-7
"""The lowest edge [s] (0.1 us): shorter durations share the first bucket."""

HIGHEST_S = 1e4
"""The highest edge [s]: longer durations share the last bucket."""

BUCKETS = math.ceil(math.log(HIGHEST_S / LOWEST_S) / math.log(BUCKET_RATIO)) + 2
"""Buckets: one below :data:`LOWEST_S`, the log buckets, one above :data:`HIGHEST_S`."""

FOLD_AT = 4096
"""A caller folds when the block holds at least this many samples (:meth:`CycleTimes.due`)."""

_LOG_RATIO = math.log(BUCKET_RATIO)


class CycleTimes:
    """Durations of the cycles [s], one a cycle, in fixed memory (module doc).

    Parameters
    ----------
    sink : callable(numpy.ndarray), optional
        Gets every folded block of samples, in order.
    exact : int, optional
        How many first samples are kept exact (:data:`EXACT_SAMPLES`).
    """

    def __init__(self, sink: Callable[[np.ndarray], object] | None = None,
                 exact: int = EXACT_SAMPLES) -> None:
        self.block = array("d")  # the samples not folded yet: append here, one a cycle
        self.append = self.block.append
        self._sink = sink
        self._size = int(exact)
        self._exact = np.empty(0)  # made whole (and written) at the first fold
        self._counts = np.zeros(BUCKETS, dtype=np.int64)
        self._folded = 0
        self._min, self._max = math.inf, -math.inf

    def __len__(self) -> int:
        return self._folded + len(self.block)

    def __bool__(self) -> bool:
        return len(self) > 0

    def due(self) -> bool:
        """Whether the block holds :data:`FOLD_AT` samples or more (time to :meth:`fold`)."""
        return len(self.block) >= FOLD_AT

    def fold(self) -> None:
        """Take the block's samples into the exact samples, the histogram and the sink."""
        block = self.block
        n = len(block)
        if n == 0:
            return
        a = np.frombuffer(block[:n], dtype=np.float64)
        del block[:n]
        start = self._folded
        if start == 0:  # every page written now: the memory does not grow as it fills
            self._exact = np.zeros(self._size)
            self._exact[:] = 0.0
        keep = min(n, self._exact.size - start)
        if keep > 0:
            self._exact[start:start + keep] = a[:keep]
        self._counts += np.bincount(bucket_of(a), minlength=BUCKETS)
        self._min = min(self._min, float(a.min()))
        self._max = max(self._max, float(a.max()))
        self._folded = start + n
        if self._sink is not None:
            self._sink(a)

    @property
    def exact(self) -> bool:
        """Whether every sample is kept (the figures are ``numpy.percentile``'s)."""
        return len(self) <= self._size

    def kept(self) -> np.ndarray:
        """The first samples, up to :data:`EXACT_SAMPLES` (a copy), after a fold."""
        self.fold()
        return self._exact[:min(self._folded, self._size)].copy()

    def percentile(self, q: float) -> float:
        """The ``q``-th percentile [s] (``numpy.percentile``'s linear one): exact while every
        sample is kept, else within :data:`RELATIVE_PRECISION` of it."""
        self.fold()
        n = self._folded
        if n == 0:
            raise ValueError("no samples")
        if n <= self._size:
            return float(np.percentile(self._exact[:n], q))
        pos = q / 100.0 * (n - 1)  # the order statistics numpy interpolates between
        lo = math.floor(pos)
        below, above = self._order_statistic(lo), self._order_statistic(min(lo + 1, n - 1))
        return below + (pos - lo) * (above - below)

    def _order_statistic(self, k: int) -> float:
        """The k-th smallest sample (0-based) as its bucket's geometric middle, held within
        the exact min and max (the first bucket's samples, below :data:`LOWEST_S`, are the
        min: within 0.1 us); the first and the last are the exact min and max."""
        if k == 0:
            return self._min
        if k == self._folded - 1:
            return self._max
        b = int(np.searchsorted(np.cumsum(self._counts), k, side="right"))
        mid = LOWEST_S * BUCKET_RATIO ** (b - 0.5) if b > 0 else self._min
        return min(max(mid, self._min), self._max)

    def maximum(self) -> float:
        """The largest sample [s] (exact)."""
        self.fold()
        if self._folded == 0:
            raise ValueError("no samples")
        return self._max

    def summary_us(self) -> dict:
        """p50 / p99 / max [us] and the sample count (``metrics.json``'s form)."""
        if not self:
            return {"p50": None, "p99": None, "max": None, "samples": 0}
        return {"p50": self.percentile(50) * 1e6, "p99": self.percentile(99) * 1e6,
                "max": self.maximum() * 1e6, "samples": len(self)}


def bucket_of(a: np.ndarray) -> np.ndarray:
    """The histogram bucket of each duration [s]: 0 below :data:`LOWEST_S`, ``BUCKETS - 1``
    above :data:`HIGHEST_S`, else ``1 + floor(log(x / LOWEST_S) / log(BUCKET_RATIO))``."""
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.floor(np.log(np.maximum(a, 0.0) / LOWEST_S) / _LOG_RATIO) + 1.0
    k = np.nan_to_num(k, nan=0.0, neginf=0.0, posinf=BUCKETS - 1)
    return np.clip(k, 0, BUCKETS - 1).astype(np.intp)


EVENTS_KEPT = 10_000
"""Records an :class:`EventLog` keeps (the first ones)."""


class EventLog(list):
    """The plant's records of one kind of event (deadline misses, pauses, overruns, absences):
    a list of the first ``keep`` records, with the count of all of them (:attr:`total`) and,
    with ``key``, the largest ``record[key]`` of all (:attr:`worst`). A run that misses every
    cycle for hours keeps the same memory as one that misses ``keep`` times."""

    def __init__(self, keep: int = EVENTS_KEPT, key: str | None = None) -> None:
        super().__init__()
        self.keep, self.key = int(keep), key
        self.total = 0
        self.worst = 0.0

    def append(self, record: object) -> None:
        """Count ``record``; keep it if fewer than ``keep`` are kept."""
        self.total += 1
        if self.key is not None:
            self.worst = max(self.worst, float(record[self.key]))  # type: ignore[index]
        if len(self) < self.keep:
            super().append(record)
