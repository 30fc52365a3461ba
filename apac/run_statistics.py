"""Running statistics of a run: everything the metrics and the verdict read of its recorded
cycles, kept in a few numbers per joint, so that a process that streams its rows to the
telemetry file need not keep them (``docs/DESIGN.md`` section 5).

:class:`RunStatistics` takes the cycles in blocks, in order, and keeps per joint: the sum of
the squared errors over the second half of the run (``rms_error_rad``), the largest |error|
(``max_error_rad``) and |command| (``max_abs_command``), the first cycle past the tracking
bound and the error there, the largest finite |error| and its first cycle, the first
non-finite cycle of the error or of any state, and whether every error was finite and below
10 (``stable``). Built from whole arrays (:meth:`RunStatistics.of_arrays`) or block by block
(:meth:`RunStatistics.add`), it gives the same figures to the bit: the sum of squares is taken
row after row (``numpy.cumsum``), the order ``numpy.mean`` of a (cycles, joints >= 2) array
takes too; maxima and first cycles do not depend on the blocks.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np

STABLE_BOUND = 10.0
"""``stable``: every error finite and below this (in its unit)."""


class RunStatistics:
    """The fixed-size summary of a run's recorded cycles (module doc).

    Parameters
    ----------
    n_joints : int
    bounds : sequence of float
        Each joint's bound on ``|q - q_d|`` (the verdict's tracking bound).
    half_from : int
        The first cycle of the run's second half (``cycles // 2``) that the sum of squares
        starts at.
    """

    def __init__(self, n_joints: int, bounds: Sequence[float], half_from: int) -> None:
        n = int(n_joints)
        self.n_joints = n
        self.bounds = np.asarray(list(bounds), dtype=float)
        if self.bounds.shape != (n,):
            raise ValueError(f"bounds: {len(self.bounds)} given for {n} joints")
        self.half_from = int(half_from)
        self.count = 0  # cycles taken
        self.half_rows = 0  # of them at or after half_from
        self.sum_sq = np.zeros(n)  # sum of error^2 over those, row after row
        self.max_abs_error = np.full(n, -math.inf)  # NaN once a NaN was seen (numpy.max)
        self.max_abs_command = np.full(n, -math.inf)
        self.first_over = np.full(n, -1, dtype=np.int64)  # first cycle past the bound
        self.error_at_first_over = np.zeros(n)
        self.worst = np.full(n, -1, dtype=np.int64)  # first cycle of the largest finite |e|
        self.worst_error = np.full(n, -math.inf)
        self.first_nonfinite = np.full(n, -1, dtype=np.int64)  # error or any state
        self.stable = True

    @classmethod
    def of_arrays(cls, errors, states: Sequence = (), bounds: Sequence[float] | None = None,
                  commands=None) -> RunStatistics:
        """The statistics of whole arrays: ``errors`` (cycles, joints), ``states`` (other
        arrays that must be finite), ``commands`` (for ``max_abs_command``), the second half
        from ``cycles // 2``."""
        err = np.asarray(errors, dtype=float)
        if err.ndim != 2:
            err = err.reshape(0, len(bounds or ()))
        n = err.shape[1]
        stats = cls(n, bounds if bounds is not None else [math.inf] * n, err.shape[0] // 2)
        stats.add(0, err, states, commands)
        return stats

    def add(self, start: int, errors, states: Sequence = (), commands=None) -> None:
        """Take cycles ``start .. start + len(errors) - 1`` (the next ones, in order):
        ``errors`` = q - q_d, ``states`` the other arrays that must be finite (q', i, the
        commands), ``commands`` the commands in force."""
        err = np.asarray(errors, dtype=float)
        k = err.shape[0]
        if start != self.count:
            raise ValueError(f"start = {start}: the next cycle is {self.count}")
        if not k:
            return
        self.count += k
        i0 = max(0, self.half_from - start)
        if i0 < k:  # the second half's rows, each added in turn (as numpy.mean's axis 0)
            sq = err[i0:] ** 2
            self.sum_sq = np.cumsum(np.vstack([self.sum_sq[None], sq]), axis=0)[-1]
            self.half_rows += k - i0
        e = np.abs(err)
        self.max_abs_error = np.maximum(self.max_abs_error, np.max(e, axis=0))
        if commands is not None and len(commands):
            self.max_abs_command = np.maximum(self.max_abs_command,
                                              np.max(np.abs(np.asarray(commands, float)), axis=0))
        self.stable = self.stable and bool(np.all(np.isfinite(err))) and bool(
            np.all(e < STABLE_BOUND))
        self._firsts(start, err, e, states)

    def _firsts(self, start: int, err: np.ndarray, e: np.ndarray, states: Sequence) -> None:
        """The first non-finite cycle, the first cycle past the bound and the first cycle of
        the largest finite |error| of each joint, over the block (whole columns at once)."""
        n = self.n_joints
        if (self.first_nonfinite < 0).any():
            never = np.iinfo(np.int64).max
            first = np.full(n, never, dtype=np.int64)  # over err and the states, per joint
            for a in (err, *(np.asarray(x, dtype=float) for x in states)):
                if a.ndim != 2 or not a.shape[0]:
                    continue
                bad = ~np.isfinite(a[:, :n])
                if bad.any():
                    m = a.shape[1] if a.shape[1] < n else n
                    rows = np.where(bad.any(axis=0), bad.argmax(axis=0), never)
                    first[:m] = np.minimum(first[:m], rows)
            new = (self.first_nonfinite < 0) & (first != never)
            self.first_nonfinite[new] = start + first[new]
        col = np.where(np.isfinite(e), e, -math.inf)
        if (self.first_over < 0).any():
            over = col > self.bounds
            hit = over.any(axis=0) & (self.first_over < 0)
            if hit.any():
                rows = over.argmax(axis=0)
                cols = np.flatnonzero(hit)
                self.first_over[cols] = start + rows[cols]
                self.error_at_first_over[cols] = e[rows[cols], cols]
        r = np.argmax(col, axis=0)  # the first row of each column's largest
        best = col[r, np.arange(n)]
        up = best > self.worst_error  # strictly: the first cycle of the largest
        self.worst_error[up] = best[up]
        self.worst[up] = start + r[up]

    def with_second_half(self, blocks: Iterable[np.ndarray], half_from: int
                         ) -> RunStatistics:
        """A copy whose sum of squares is over ``blocks``, the errors of cycles
        ``half_from`` on, in order (a run that ended short of its planned cycles: its second
        half starts elsewhere)."""
        out = RunStatistics(self.n_joints, self.bounds.tolist(), half_from)
        for name, value in vars(self).items():
            setattr(out, name, value.copy() if isinstance(value, np.ndarray) else value)
        out.half_from, out.half_rows, out.sum_sq = half_from, 0, np.zeros(self.n_joints)
        for block in blocks:
            sq = np.asarray(block, dtype=float).reshape(-1, self.n_joints) ** 2
            out.sum_sq = np.cumsum(np.vstack([out.sum_sq[None], sq]), axis=0)[-1]
            out.half_rows += sq.shape[0]
        return out

    # -- the figures --------------------------------------------------------------------------
    def tracking_summary(self) -> dict:
        """rms over the second half and max over the run, per joint [rad] (NaN: no cycle)."""
        rms = (np.sqrt(self.sum_sq / self.half_rows) if self.half_rows
               else np.full(self.n_joints, math.nan))
        mx = self.max_abs_error if self.count else np.full(self.n_joints, math.nan)
        return {"rms_error_rad": [float(x) for x in rms],
                "max_error_rad": [float(x) for x in mx]}

    def max_abs_commands(self) -> list[float]:
        """max |command| per joint (0 without a cycle)."""
        if not self.count:
            return [0.0] * self.n_joints
        return [float(x) for x in self.max_abs_command]
