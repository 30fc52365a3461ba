"""The run's recorder: every cycle in memory for the metrics and plots, streamed to MCAP in
blocks as the run goes (inline or by a writer process)."""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import tempfile
import time
from collections import deque
from pathlib import Path
from typing import Any, cast

import numpy as np

from ..metrics import RESERVE_NAME
from ..run_statistics import RunStatistics
from .encoder import _InlineSink
from .extras import McapExtras
from .reader import read_cycles_fast
from .reserve import ReserveFile
from .schemas import LOG_TIMES
from .writer_process import WRITERS, _ProcessSink, _shared_arrays, writer_for_host

_PENDING_ROWS = 256
"""Rows :meth:`RunRecorder.record` keeps as tuples of lists before one conversion into its
arrays."""


def _choices(writer: str, log_time: str | None, extras: McapExtras | None, mcap_path,
             bounds) -> tuple[str, str]:
    """The recorder's writer and log time, checked (one line each)."""
    if writer not in WRITERS:
        raise ValueError(f"writer = {writer!r}: must be one of {', '.join(WRITERS)}")
    if log_time is None:
        log_time = extras.log_time if extras is not None else "wall"
    if log_time not in LOG_TIMES:
        raise ValueError(f"log_time = {log_time!r}: must be one of {', '.join(LOG_TIMES)}")
    if bounds is not None:
        if mcap_path is None:
            raise ValueError("bounds: rows are let go only once written: needs mcap_path")
        writer = "inline"  # (a writer process reads rows from arrays of the whole run)
    if writer == "auto" and mcap_path is not None:
        writer = writer_for_host()
    return writer, log_time


def _arrays_for(cycles: int, n: int, forked: bool, streamed: bool) -> tuple[np.ndarray, ...]:
    """q, qdot, current, command, q_d, fault: shared with a writer process, blocks let go
    once written (streamed; indexed by cycle as the arrays are), or arrays of the run."""
    if forked:
        return _shared_arrays(cycles, n)
    if streamed:
        return cast(tuple[np.ndarray, ...],
                    (*(_Rows(n, float) for _ in range(5)), _Rows(n, np.int64)))
    return (*(np.zeros((cycles, n)) for _ in range(5)), np.zeros((cycles, n), dtype=np.int64))


def _errors_file(folder: Path, size: int) -> Any:
    """A file without a name in ``folder`` with ``size`` bytes set aside on the disk (a disk
    that fills later still takes the error rows); None when the disk has not that room."""
    f = tempfile.TemporaryFile(dir=folder)
    try:
        if size > 0 and hasattr(os, "posix_fallocate"):
            os.posix_fallocate(f.fileno(), 0, size)
    except OSError:
        f.close()
        return None
    return f


_CHUNK_ROWS = 4096
"""Rows per block of a streamed recorder's arrays (:class:`_Rows`)."""


class RunRecorder:
    """Records every cycle; flushes blocks of cycles to an MCAP file.

    Parameters
    ----------
    joint_names : list of str
    references : list
        The joints' references (``sample(t)``), to log ``q_d`` and the error.
    control_period_s : float
    cycles : int
        Number of cycles the run will have (array size).
    mcap_path : path-like or None
        Where to stream the telemetry (None: memory only).
    flush_cycles : int
        Cycles per MCAP block.
    extras : McapExtras, optional
        Metadata, units, joint states, frame transforms and the URDF (module doc).
    writer : {"inline", "process", "auto"}
        Where the MCAP is encoded (:data:`WRITERS`); the file is the same bytes. A
        ``process`` writer is forked here: make the recorder before starting threads. The
        choice made is :attr:`writer` (None without a file).
    create_time_ns : int, optional
        The run's start on the wall clock [ns since the epoch] (default: now): the URDF
        attachment's creation time and, with ``log_time = "wall"``, the log time of cycle 0.
    log_time : {"wall", "sim"}, optional
        The messages' log times: ``wall``, ``create_time_ns`` plus the simulated time (a
        viewer shows the run's date); ``sim``, the simulated time alone (default: the
        extras' ``log_time``, else ``wall``).
    bounds : sequence of float, optional
        Given (with ``mcap_path``): the rows are not kept. Each block written to the file is
        taken into the run's :class:`~apac.run_statistics.RunStatistics` (with these
        tracking bounds) and let go, so memory stays flat however long the run (the plant
        process); :meth:`statistics` gives the figures, the row properties (``q``, ...) are
        not available. The writer is then inline.
    """

    def __init__(self, joint_names, references, control_period_s: float, cycles: int,
                 mcap_path=None, flush_cycles: int = 2000, extras: McapExtras | None = None,
                 writer: str = "inline", create_time_ns: int | None = None,
                 log_time: str | None = None, bounds=None):
        writer, log_time = _choices(writer, log_time, extras, mcap_path, bounds)
        n = len(joint_names)
        self.joint_names = list(joint_names)
        self.references = list(references)
        self.control_period_s = float(control_period_s)
        forked = mcap_path is not None and writer == "process"
        self.writer = writer if mcap_path is not None else None
        self._stats = RunStatistics(n, bounds, cycles // 2) if bounds is not None else None
        self._short: RunStatistics | None = None  # a short run's statistics, read back
        self._errors_file: Any = None  # streamed: the error rows (statistics of a short run)
        self._mcap_path = mcap_path
        arrays = _arrays_for(cycles, n, forked, bounds is not None)
        self._q, self._qdot, self._current, self._command, self._q_d, self._fault = arrays
        # rows recorded with autoflush (one thread): (q, qdot, current, command, fault,
        # q_d or None) tuples, moved into the arrays in blocks
        self._pending: list[tuple] = []
        self._synced = 0  # rows in the arrays
        self.count = 0  # rows recorded
        self._q_d_count = 0  # q_d of cycles < _q_d_count are in _q_d, sampled once each
        self._flushed = 0
        self.flush_cycles = int(flush_cycles)
        # a writer process takes the rows as they come (every _PENDING_ROWS): the close
        # waits for little; the file is the same whatever the blocks
        self._block = min(self.flush_cycles, _PENDING_ROWS) if forked else self.flush_cycles
        self._params_out: deque[tuple[dict, int]] = deque()  # logged, not yet written
        self._sink: _InlineSink | _ProcessSink | None = None
        self.extras = extras
        self.param_changes: list[dict] = []
        if mcap_path is not None:
            Path(mcap_path).parent.mkdir(parents=True, exist_ok=True)
            if bounds is not None:  # every error row, 8 bytes a joint a cycle, in a file
                # without a name in the output folder (gone once closed or the process ends)
                self._errors_file = _errors_file(Path(mcap_path).parent, cycles * 8 * n)
            # the output folder's reserve, given up once should the disk fill
            f = ReserveFile(mcap_path, Path(mcap_path).parent / RESERVE_NAME)
            start = time.time_ns() if create_time_ns is None else int(create_time_ns)
            args = (self.joint_names, self.control_period_s, extras, start,
                    start if log_time == "wall" else 0)
            self._sink = None
            if forked:
                try:
                    self._sink = _ProcessSink(f, args, self._arrays())
                except OSError:  # no process to be had (fork: EAGAIN, ENOMEM): write inline
                    self.writer, self._block = "inline", self.flush_cycles
            if self._sink is None:
                self._sink = _InlineSink(f, args)
        self._limit = self._pending_limit()

    def _arrays(self) -> tuple[np.ndarray, ...]:
        return self._q, self._qdot, self._current, self._command, self._fault, self._q_d

    def _pending_limit(self) -> int:
        """Rows to keep pending before the next move into the arrays: at most
        ``_PENDING_ROWS``, and none past the next flush."""
        if self._sink is None:
            return _PENDING_ROWS
        return max(1, min(_PENDING_ROWS, self._flushed + self._block - self._synced))

    def record(self, q, qdot, current, command, fault, autoflush: bool = True,
               desired=None) -> None:
        """Record the next cycle (measurements the controllers saw, commands they sent).

        ``desired``: this cycle's ``q_d`` per joint when the caller has it (the in-process
        run: each core's ``reference_position``, the same ``reference.sample(cycle * Tc)``
        this recorder would compute); otherwise it is sampled here when needed (a ``q_d``
        given after a cycle without is not used: each cycle's is taken once, in order).

        With ``autoflush=False`` the owner calls :meth:`flush` (e.g. from another thread:
        rows below ``count`` are complete, the arrays never move)."""
        if not autoflush:  # straight into the arrays: another thread may flush them
            self._sync()
            c = self._synced
            self._q[c] = q
            self._qdot[c] = qdot
            self._current[c] = current
            self._command[c] = command
            self._fault[c] = fault
            if desired is not None and self._q_d_count == c:
                self._q_d[c] = desired
                self._q_d_count = c + 1
            self._synced = self.count = c + 1
            return
        pending = self._pending
        pending.append((q, qdot, current, command, fault, desired))
        self.count += 1
        if len(pending) >= self._limit:
            self._sync()
            if self._sink is not None and self._synced - self._flushed >= self._block:
                self.flush()

    def _sync(self) -> None:
        """Move the pending rows into the arrays (one conversion per block of rows)."""
        rows = self._pending
        k = len(rows)
        if not k:
            return
        start, stop = self._synced, self._synced + k
        n = len(self.joint_names)
        chain = itertools.chain.from_iterable
        columns = list(zip(*rows))
        for a, col in zip((self._q, self._qdot, self._current, self._command, self._fault),
                          columns):
            a[start:stop] = np.fromiter(chain(col), a.dtype, k * n).reshape(k, n)
        if self._q_d_count == start:  # the q_d given, up to the first cycle without
            q_d = columns[5]
            m = next((r for r, x in enumerate(q_d) if x is None), k)
            if m:
                self._q_d[start:start + m] = np.fromiter(chain(q_d[:m]), float,
                                                         m * n).reshape(m, n)
                self._q_d_count = start + m
        rows.clear()
        self._synced = stop
        self._limit = self._pending_limit()

    @property
    def q(self) -> np.ndarray:
        """Joint positions the controllers saw, one row per cycle (``count`` rows valid)."""
        self._sync()
        return self._q

    @property
    def qdot(self) -> np.ndarray:
        """Joint velocities, one row per cycle."""
        self._sync()
        return self._qdot

    @property
    def current(self) -> np.ndarray:
        """Armature currents, one row per cycle."""
        self._sync()
        return self._current

    @property
    def command(self) -> np.ndarray:
        """The commands in force, one row per cycle."""
        self._sync()
        return self._command

    @property
    def fault(self) -> np.ndarray:
        """The drives' fault bits, one row per cycle."""
        self._sync()
        return self._fault

    def record_param(self, change: dict) -> None:
        """Log a live gain change ``{"cycle", "joint", "name", "value"}`` (``/apac/params``)."""
        self.param_changes.append(dict(change))
        if self._sink is not None:  # written with its cycle's block (the next flush or so)
            self._params_out.append((dict(change), len(self.param_changes) - 1))

    def pending(self) -> int:
        """Cycles recorded but not yet written."""
        return self.count - self._flushed if self._sink is not None else 0

    def desired(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """``q_d`` of cycles ``start .. stop-1`` (rows) for every joint (columns).

        Each cycle's references are sampled once (at ``t = cycle * Tc``, as the agents do), or
        taken from :meth:`record`'s ``desired``, and kept: the MCAP flush, the metrics and the
        plots read the same rows."""
        self._sync()
        stop = self.count if stop is None else stop
        have = self._q_d_count
        if stop > have:
            Tc = self.control_period_s
            samplers = [ref.sample for ref in self.references]
            self._q_d[have:stop] = [[f(c * Tc)[0] for f in samplers]
                                    for c in range(have, stop)]
            self._q_d_count = stop
        return self._q_d[start:stop]

    def flush(self, max_cycles: int | None = None, _last: bool = False) -> None:
        """Write the cycles recorded since the last flush (at most ``max_cycles`` of them: a
        real-time loop writes a few per cycle, in its slack, instead of stalling), and the
        gain changes logged for them (``_last``: all of them)."""
        sink = self._sink
        if sink is None:
            return
        start, stop = self._flushed, self.count
        if max_cycles is not None:
            stop = min(stop, start + max_cycles)
        waiting = self._params_out
        params = []
        while waiting and (_last or waiting[0][0]["cycle"] < stop):
            params.append(waiting.popleft())
        if start >= stop and not params:
            return
        self.desired(start, stop)  # every row of the block in the arrays, q_d too
        self._account(stop)
        try:
            sink.cycles(start, stop, self._arrays(), params)
        except BaseException:  # the file is given up: a later flush or close does nothing
            self._sink = None
            sink.abort()
            raise
        self._flushed = stop
        if self._stats is not None:  # written and counted: let go
            for rows in self._streamed_rows():
                rows.release(stop)
        self._limit = self._pending_limit()

    def _streamed_rows(self) -> tuple[_Rows, ...]:
        return tuple(cast(_Rows, a) for a in self._arrays() if self._stats is not None)

    def _account(self, stop: int) -> None:
        """Take the cycles up to ``stop`` (in the arrays) into the statistics (streamed), and
        their errors into the side file (:meth:`statistics` of a run that ended short)."""
        stats = self._stats
        if stats is None or stop <= stats.count:
            return
        start = stats.count
        q, qdot, current, command, _fault, q_d = (a[start:stop] for a in self._arrays())
        err = q - q_d
        stats.add(start, err, (qdot, current, command), command)
        if self._errors_file is not None:
            try:
                self._errors_file.write(err.tobytes())
            except OSError:  # (a full disk) a short run's rms will be unknown
                self._drop_errors_file()

    def _drop_errors_file(self) -> None:
        f, self._errors_file = self._errors_file, None
        if f is not None:
            with contextlib.suppress(OSError):
                f.close()

    def statistics(self, bounds) -> RunStatistics:
        """The figures of every recorded cycle (``apac.run_statistics``) with the joints'
        tracking ``bounds``: kept as the rows were written (``bounds`` given to the
        recorder), or taken from the arrays. A streamed run that ended short of its cycles
        reads its second half's errors back from the side file."""
        n = self.count
        stats = self._stats
        if stats is None:
            cmd = self.command[:n]
            return RunStatistics.of_arrays(self.errors(), (self.qdot[:n], self.current[:n],
                                                           cmd), bounds, cmd)
        self.desired(stats.count, n)
        self._account(n)
        if list(map(float, bounds)) != [float(b) for b in stats.bounds]:
            raise ValueError("bounds: not those this recorder was made with")
        if stats.half_from == n // 2:
            return stats
        if self._short is None or self._short.count != n:  # (read back once)
            self._short = self._second_half(stats, n)
        return self._short

    def _second_half(self, stats: RunStatistics, n: int) -> RunStatistics:
        """``stats`` with its sum of squares over cycles ``n // 2 .. n - 1``, read back from
        the side file (NaN when it could not be written or read: unknown, never the rms of
        fewer cycles)."""
        try:
            short = stats.with_second_half(self._errors_from(n // 2, n), n // 2)
        except OSError:
            short = stats.with_second_half((), n // 2)
        if short.half_rows != n - n // 2:
            short.sum_sq = np.full(short.n_joints, math.nan)
        return short

    def _errors_from(self, start: int, stop: int):
        """The side file's error rows of cycles ``start .. stop - 1``, in blocks."""
        f = self._errors_file
        if f is None:
            raise OSError("the errors were not kept")
        width = 8 * self._stats.n_joints if self._stats is not None else 8
        f.flush()
        f.seek(start * width)
        for at in range(start, stop, _CHUNK_ROWS):
            data = f.read(min(_CHUNK_ROWS, stop - at) * width)
            if not data:
                return
            yield np.frombuffer(data, dtype=float).reshape(-1, width // 8)

    def close(self) -> None:
        """Flush and finish the MCAP file (idempotent).

        Raises
        ------
        RunError
            The writer process failed (one line: its error, e.g. the disk is full).
        """
        sink = self._sink
        if sink is None:
            return
        self.flush(_last=True)  # (on an error, the sink is given up)
        self._sink = None
        sink.close()

    @classmethod
    def from_mcap(cls, path, references, control_period_s: float) -> RunRecorder:
        """Rebuild a (memory-only) recorder from a telemetry file (plots of a bus run)."""
        return cls.from_cycles(read_cycles_fast(path), references, control_period_s)

    @classmethod
    def from_cycles(cls, msgs: list[dict], references, control_period_s: float
                    ) -> RunRecorder:
        """A (memory-only) recorder of the telemetry's messages ``msgs``, decoded."""
        names = msgs[0]["joints"] if msgs else []
        rec = cls(names, references, control_period_s, len(msgs))
        for m in msgs:
            rec.record(m["q"], m["qdot"], m["current"], m["command"], m["fault"])
        return rec

    # -- summaries ----------------------------------------------------------------------------
    def errors(self) -> np.ndarray:
        """Position errors ``q - q_d`` of every recorded cycle."""
        return self.q[: self.count] - self.desired()


class _Rows:
    """The rows of one recorded quantity of a streamed recorder: blocks of ``_CHUNK_ROWS``
    rows made as cycles come and dropped once written (:meth:`release`); indexed by cycle
    like the arrays of a kept run. One thread records (one row, or a slice of rows), another
    may read and release the rows below those being recorded (no dict is iterated)."""

    def __init__(self, n: int, dtype) -> None:
        self.n, self.dtype = n, np.dtype(dtype)
        self._chunks: dict[int, np.ndarray] = {}
        self.held_from = 0  # rows below are let go

    def _chunk(self, i: int) -> np.ndarray:
        k = i // _CHUNK_ROWS
        a = self._chunks.get(k)
        if a is None:
            a = self._chunks[k] = np.zeros((_CHUNK_ROWS, self.n), self.dtype)
        return a

    def __setitem__(self, key, value) -> None:
        if not isinstance(key, slice):
            self._chunk(key)[key % _CHUNK_ROWS] = value
            return
        start, stop = key.start, key.stop
        rows = np.asarray(value, dtype=self.dtype).reshape(stop - start, self.n)
        i = start
        while i < stop:
            j = i % _CHUNK_ROWS
            m = min(_CHUNK_ROWS - j, stop - i)
            self._chunk(i)[j:j + m] = rows[i - start:i - start + m]
            i += m

    def __getitem__(self, key: slice) -> np.ndarray:
        start, stop = key.start or 0, key.stop
        if start < self.held_from:
            raise IndexError(f"rows from {start}: those below {self.held_from} were let go")
        parts = []
        i = start
        while i < stop:
            j = i % _CHUNK_ROWS
            m = min(_CHUNK_ROWS - j, stop - i)
            parts.append(self._chunk(i)[j:j + m])
            i += m
        return np.concatenate(parts) if parts else np.zeros((0, self.n), self.dtype)

    def release(self, below: int) -> None:
        """Let go the blocks whose rows are all below ``below``."""
        for k in range(self.held_from // _CHUNK_ROWS, below // _CHUNK_ROWS):
            self._chunks.pop(k, None)
        self.held_from = max(self.held_from, below // _CHUNK_ROWS * _CHUNK_ROWS)
