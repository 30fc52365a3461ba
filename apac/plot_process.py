"""The plots of an in-process run, drawn by a process forked before the run starts.

An in-process run of the two-link arm loops for about 0.7 s; importing matplotlib takes about
0.5 s of CPU, and drawing ``errors.png`` and ``commands.png`` about 0.15 s each. The run uses
one CPU: the plotting process (:class:`PlotProcess`) imports matplotlib on another one while
the run goes, then waits for the run's series on a pipe (the recorder's arrays, pickled: a
few hundred kB), draws ``errors.png`` while a process forked from it draws ``commands.png``,
and exits. The run's process writes its verdict first, sends the series, and waits for the
plotting process's end before it returns: the PNGs exist when ``apac run`` returns. A plot
that fails prints one warning line and changes nothing else (not the verdict, not the exit
code). Used only where ``apac.runtime.forked.can_fork`` says a fork is safe.
"""

from __future__ import annotations

import contextlib
import os
import pickle
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from .runtime.forked import fork_flushed


class _Series:
    """What ``apac.plots.plot_errors`` and ``plot_commands`` read of a recorder."""

    def __init__(self, state: dict[str, Any]) -> None:
        self.count = state["count"]
        self.control_period_s = state["control_period_s"]
        self.joint_names = state["joint_names"]
        self._errors = state["errors"]
        self.command = state["command"]

    def errors(self) -> np.ndarray:
        return self._errors


class PlotProcess:
    """A forked process that imports matplotlib now and draws a run's plots later
    (:meth:`send`, then :meth:`wait`; :meth:`wait` alone ends it with nothing drawn)."""

    def __init__(self) -> None:
        read_end, self._write_end = os.pipe()
        self.pid = fork_flushed()
        if self.pid == 0:  # pragma: no cover - the plotting process (its PNGs are checked)
            os.close(self._write_end)
            _serve(read_end)
        os.close(read_end)

    def send(self, recorder: Any, metrics: dict[str, Any], out: Path) -> None:
        """Send the run's series: ``errors.png`` and ``commands.png`` are drawn into ``out``
        (:meth:`wait` for them)."""
        state = {"count": recorder.count, "control_period_s": recorder.control_period_s,
                 "joint_names": list(recorder.joint_names), "errors": recorder.errors(),
                 "command": np.asarray(recorder.command[: recorder.count]),
                 "metrics": metrics, "out": str(out)}
        fd, self._write_end = self._write_end, -1
        try:
            with open(fd, "wb", closefd=True) as f:
                pickle.dump(state, f, protocol=pickle.HIGHEST_PROTOCOL)
        except OSError:  # it died (its warning, if any, is out): its exit code says so
            pass

    def wait(self) -> int | None:
        """Wait for the process's end (once); its exit code (0: the PNGs are written, else
        it printed why), None when it was waited for already. Without :meth:`send` first,
        it is told there is nothing to draw."""
        if self._write_end >= 0:
            with contextlib.suppress(OSError):
                os.close(self._write_end)
            self._write_end = -1
        if self.pid < 0:
            return None
        _, status = os.waitpid(self.pid, 0)
        self.pid = -1
        return os.waitstatus_to_exitcode(status)


def _serve(read_end: int) -> NoReturn:  # pragma: no cover - runs in the plotting process
    code = 1
    try:
        from . import plots  # matplotlib: imported while the run goes

        with open(read_end, "rb") as f:
            data = f.read()
        if not data:  # nothing sent: nothing to draw
            code = 0
        else:
            state = pickle.loads(data)  # noqa: S301 - from our own parent, over a pipe
            series, metrics, out = _Series(state), state["metrics"], Path(state["out"])
            drawn = True
            with drawn_beside(lambda: plots.plot_commands(series, metrics, out),
                               f"commands.png not written into {out}"):
                try:
                    plots.plot_errors(series, metrics, out)
                except Exception as exc:  # noqa: BLE001 - one line, never a traceback
                    plot_warning(f"errors.png not written into {out}", exc)
                    drawn = False
            code = 0 if drawn else 1
    except BaseException:  # noqa: BLE001,S110 - e.g. Ctrl-C: the run's process says it
        pass
    finally:
        os._exit(code)


@contextlib.contextmanager
def drawn_beside(draw: Callable[[], Any] | None, failed: str) -> Iterator[None]:
    """``draw()`` in a forked process while the body runs (on 2 cores a plot's drawing and
    the telemetry's reading overlap); the process is waited for on the way out, whatever the
    body did. A failed ``draw`` prints one warning line (``failed``, why) and changes nothing
    else: not the verdict, not the exit code. Without ``os.fork`` it is drawn here, first."""
    if draw is None:
        yield
        return
    if not hasattr(os, "fork"):  # pragma: no cover - not POSIX
        draw()
        yield
        return
    pid = fork_flushed()
    if pid == 0:  # pragma: no cover - the drawing process (its files are checked)
        code = 1
        try:
            draw()
            code = 0
        except BaseException as exc:  # noqa: BLE001 - one line, never a traceback
            plot_warning(failed, exc)
        finally:
            os._exit(code)
    try:
        yield
    finally:
        os.waitpid(pid, 0)


def plot_warning(what: str, exc: BaseException) -> None:
    """One line on stderr (fd 2, unbuffered: a forked drawing process exits with
    ``os._exit``): ``apac: warning: <what>: <why>``."""
    text = getattr(exc, "strerror", None) or " ".join(str(exc).split())[:200]
    with contextlib.suppress(OSError):
        os.write(2, f"apac: warning: {what}: {text or type(exc).__name__}\n".encode())
