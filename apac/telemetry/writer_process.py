"""The MCAP encoded by a forked writer process, fed blocks of rows through shared memory,
and the choice between it and the recording thread (``[telemetry] writer``)."""

from __future__ import annotations

import contextlib
import gc
import mmap
import os
import signal
import threading
import time
from typing import Any

import numpy as np

from contract.errors import RunError

from .encoder import _Encoder
from .reserve import DiskFull, disk_full

WRITERS = ("auto", "process", "inline")
"""Where a recorder's MCAP encoding runs: ``process``, a writer process of its own (forked,
fed blocks of rows through shared memory: the recording thread only stores the rows), or
``inline``, the recording thread itself; ``auto``: :func:`writer_for_host`. The same file
whichever."""


def writer_for_host() -> str:
    """``process`` when this process may run on at least 2 CPUs, else ``inline``.

    Measured on 2 cores: with the other core free, a writer process takes the
    encoding (8 us a two-link cycle, 20 us a biped cycle) off the loop: the biped's 4 s run
    in 0.67 s instead of 0.84-0.90 s; with the other core taken, the two processes share it
    and the process writer is a few % slower than inline. A choice by the load average
    (tried first) flipped from run to run: the 1-minute average still counts the last run."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cpus = os.cpu_count() or 1
    return "process" if cpus >= 2 else "inline"


WRITER_TIMEOUT_S = 30.0
"""The longest a recorder waits for its writer process to report (a block written, the file
closed) before it kills it: a writer that hangs fails the run instead of hanging it."""


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if isinstance(exc, OSError) else f"{type(exc).__name__}: {text}"


def _writer_main(commands: Any, status: Any, stream: Any, encoder_args: tuple,
                 arrays: tuple[np.ndarray, ...]) -> int:
    """The writer process: encode what the recorder says, report each block; returns the
    exit code (0: file finished, 3: the recorder's end of the pipe closed without a word,
    the chunk being filled written and no summary, as a killed inline writer would leave)."""
    encoder = _Encoder(stream, *encoder_args)
    while True:
        try:
            msg = commands.recv()
        except EOFError:
            encoder.cut()
            stream.close()
            return 3
        if msg[0] == "cycles":
            start, stop, params = msg[1:]
            stop = encoder.cycles(start, tuple(a[start:stop] for a in arrays), params)
            full = disk_full(stream, stop)
            if full is not None:  # the reserve's room: the summary, then no more cycles
                encoder.finish()
                stream.close()
                status.send(("full", full))
                return 1
            status.send(("written", stop))
        else:  # "finish"
            encoder.finish()
            stream.close()
            status.send(("closed", 0))
            return 0


class _ProcessSink:
    """The MCAP written by a forked writer process (``writer = "process"``).

    The recorder's arrays are in an anonymous shared mapping made before the fork; the pipe
    carries only ``("cycles", start, stop, gain changes)`` (rows below ``stop`` are complete
    and never change again) and ``("finish",)``. The writer reports
    every block and its close on a second pipe; an error there, a writer gone, or no word for
    ``WRITER_TIMEOUT_S`` raises a one-line :class:`contract.errors.RunError` (the writer
    killed and reaped by its PID). When the recorder's process dies, its end of the pipe
    closes: the writer writes what it was given and exits (it never outlives the run).
    """

    def __init__(self, stream: Any, encoder_args: tuple, arrays: tuple[np.ndarray, ...]
                 ) -> None:
        from multiprocessing import Pipe

        self.path = str(stream.name)
        commands_r, commands_w = Pipe(duplex=False)
        status_r, status_w = Pipe(duplex=False)
        pid = os.fork()
        if pid == 0:  # pragma: no cover - the writer process (covered by its file)
            code = 1
            try:
                commands_w.close()
                status_r.close()
                signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C: the run's to handle
                # the recorder's heap, inherited, out of the collector's sight: a full
                # collection does not walk it (nor copy its pages, shared with the run)
                gc.freeze()
                code = _writer_main(commands_r, status_w, stream, encoder_args, arrays)
            except BaseException as exc:  # noqa: BLE001 - reported, one line
                with contextlib.suppress(BaseException):
                    status_w.send(("error", _one_line(exc)))
            finally:
                os._exit(code)
        commands_r.close()
        status_w.close()
        stream.close()  # the writer's now (nothing was written here)
        self.pid: int | None = pid
        self._commands = commands_w
        self._status = status_r
        self._closed = False
        self.written = 0
        """Cycles the writer reported written."""

    def cycles(self, start: int, stop: int, arrays: tuple[np.ndarray, ...],
               params: list[tuple[dict, int]]) -> None:
        self._send(("cycles", start, stop, params))
        self._read(0.0)

    def close(self) -> None:
        """Finish the file: returns once the writer reports it closed (every record written);
        the writer's exit (its copy of this process's memory let go, 5-10 ms) is reaped by
        a thread of its own."""
        closed = False
        try:
            self._send(("finish",))
            while not self._closed:
                if not self._read(WRITER_TIMEOUT_S):
                    raise self._failure(f"no word in {WRITER_TIMEOUT_S:g} s (killed)")
            closed = True
        finally:
            self._reap(wait=not closed)

    def abort(self) -> None:
        self._reap(kill=True)

    def _send(self, msg: tuple) -> None:
        try:
            self._commands.send(msg)
        except OSError:  # the writer is gone: its last word says why
            self._read(1.0)
            raise self._failure("exited") from None

    def _read(self, timeout: float) -> bool:
        """Take in what the writer reported (waiting up to ``timeout`` s for a first word);
        True if anything came."""
        got = False
        while True:
            try:
                if not self._status.poll(0.0 if got else timeout):
                    return got
                kind, value = self._status.recv()
            except (EOFError, OSError):
                kind, value = "error", "exited"
            got = True
            if kind == "error":
                raise self._failure(value)
            if kind == "full":  # the file finished in the reserve's room
                self._reap()
                raise DiskFull(value)
            if kind == "closed":
                self._closed = True
                return got
            self.written = value

    def _failure(self, text: str) -> RunError:
        pid = self.pid
        self._reap(kill=True)
        return RunError(f"telemetry writer (pid {pid}) of {self.path}: {text}")

    def _reap(self, kill: bool = False, wait: bool = True) -> None:
        """Wait for the writer's exit (SIGKILL first with ``kill``, or past 5 s); without
        ``wait`` (the writer closed the file and is exiting), a thread waits for it."""
        pid, self.pid = self.pid, None
        if pid is None:
            return
        self._commands.close()
        self._status.close()
        if not wait:
            reaper = threading.Thread(target=_reaped, args=(pid,), name=f"reap-{pid}",
                                      daemon=True)
            _REAPERS[:] = [t for t in _REAPERS if t.is_alive()]  # (a campaign's many runs)
            _REAPERS.append(reaper)
            reaper.start()
            return
        if kill:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        _wait_exit(pid)


_REAPERS: list[threading.Thread] = []  # the threads reaping closed writers (_reap)


def wait_for_writers(timeout_s: float = 10.0) -> None:
    """Wait until every writer whose file was closed has exited and been reaped (its CPU
    then counts in this process's children's times: ``os.times``)."""
    while _REAPERS:
        _REAPERS.pop().join(timeout_s)


def _reaped(pid: int) -> None:
    """Wait for the writer ``pid``, which has closed its file, to exit."""
    with contextlib.suppress(ChildProcessError):  # reaped already
        os.waitpid(pid, 0)


def _wait_exit(pid: int, timeout_s: float = 5.0) -> None:
    """Reap the writer ``pid`` (SIGKILL past ``timeout_s``)."""
    deadline = time.monotonic() + timeout_s
    with contextlib.suppress(ChildProcessError):  # reaped already
        while os.waitpid(pid, os.WNOHANG)[0] == 0:
            if time.monotonic() > deadline:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                break
            time.sleep(0.001)


def _shared_arrays(cycles: int, n: int) -> tuple[np.ndarray, ...]:
    """q, qdot, current, command, q_d (float64) and fault (int64) arrays of ``cycles`` rows
    in one anonymous shared mapping (seen by a process forked after)."""
    size = cycles * n * 8
    buf = mmap.mmap(-1, max(1, 6 * size))  # MAP_SHARED | MAP_ANONYMOUS, zero-filled
    return tuple(np.frombuffer(buf, dtype=np.int64 if k == 5 else np.float64, count=cycles * n,
                               offset=k * size).reshape(cycles, n) for k in range(6))
