"""``apac.start(...)``: a distributed run with outside joints, as a context manager.

::

    with apac.start("configs/two_link.toml", external=["joint2"], clock="lockstep",
                    out=tmp_path / "run") as run:
        conn = run.connections["joint2"]        # the parsed connection file
        agent = subprocess.Popen([..., run.connection_files["joint2"]])
        result = run.wait(timeout=120)          # outcome, exit code, metrics, paths
    assert result.outcome == "ok"

It starts ``apac run CONFIG --transport zenoh --external JOINT`` (the supervisor, which
starts the plant and the other joints' agents), waits for the connection file it prints,
and on the way out of the ``with`` block stops the run (SIGINT, as Ctrl-C) and kills, by
PID, every process it started that is still alive: the supervisor and the children it
recorded in ``<out>/processes.json``. The outside agent is the caller's: started and ended
by the caller.

The result type here is :class:`StartResult` (its own small type).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from contract.errors import InputError, RunError

from .runtime.supervisor import CONNECTION_LINE, OBSERVER_ENV

__all__ = ["start", "DistributedRun", "StartResult", "StartError"]

_CONNECTION = re.compile(r"outside agent on joint (\S+) over Zenoh: "
                         + re.escape(CONNECTION_LINE) + r"(\S+)")


class StartError(RunError):  # noqa: N818 - reads as what failed
    """The run did not come up (one line; the exit code follows the run's: 2 bad input)."""


@dataclass(frozen=True)
class StartResult:
    """How a run started by :func:`start` ended.

    Attributes
    ----------
    outcome : str
        ``ok``, ``tracking_lost``, ``diverged``, ``faulted``, ``aborted``, ``interrupted``
        (``metrics.json``), or ``aborted`` when the run left no metrics.
    exit_code : int
        The ``apac run`` exit code (0 only for ``ok``).
    metrics : dict
        ``metrics.json`` (empty when the run left none).
    out : Path
        The run's folder; ``metrics_path`` and ``telemetry_path`` in it.
    """

    outcome: str
    exit_code: int
    metrics: dict[str, Any]
    out: Path
    metrics_path: Path
    telemetry_path: Path

    @property
    def reasons(self) -> list[str]:
        """The verdict's reasons (``metrics.json``)."""
        return list(self.metrics.get("reasons") or [])


def _starttime(pid: int) -> int | None:
    """The start time of ``pid`` (clock ticks since boot), None if gone or a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[-1].split()
    except OSError:
        return None
    return None if fields[0] == "Z" else int(fields[19])


@dataclass
class DistributedRun:
    """The run :func:`start` yields: its outside joints' connection details, its output, and
    :meth:`wait` / :meth:`stop`."""

    process: subprocess.Popen
    out: Path
    connection_files: dict[str, Path] = field(default_factory=dict)
    connections: dict[str, dict[str, Any]] = field(default_factory=dict)
    lines: list[str] = field(default_factory=list)  # what the run printed (stdout, stderr)
    _since: int = 0
    _result: StartResult | None = None

    @property
    def pid(self) -> int:
        """The supervisor's PID."""
        return self.process.pid

    @property
    def observer_file(self) -> Path | None:
        """``observer.json`` beside the connection file (``observer=True``), else None."""
        for p in self.connection_files.values():
            if (p.parent / "observer.json").exists():
                return p.parent / "observer.json"
        return None

    def running(self) -> bool:
        """The supervisor has not ended."""
        return self.process.poll() is None

    def wait(self, timeout: float | None = None) -> StartResult:
        """Wait for the run's end (``timeout`` s; :class:`subprocess.TimeoutExpired` after
        it, the run left running) and return how it ended."""
        self.process.wait(timeout)
        return self._finish()

    def stop(self, grace_s: float = 15.0) -> StartResult:
        """End the run now (SIGINT, as Ctrl-C: the plant writes its files and the verdict
        says ``interrupted``), SIGKILL after ``grace_s``; returns how it ended."""
        if self.process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(grace_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        return self._finish()

    def _finish(self) -> StartResult:
        if self._result is None:
            path = self.out / "metrics.json"
            try:
                metrics = json.loads(path.read_text())
            except (OSError, ValueError):
                metrics = {}
            self._result = StartResult(str(metrics.get("outcome", "aborted")),
                                       self.process.returncode, metrics, self.out, path,
                                       self.out / "telemetry.mcap")
        return self._result

    def kill_all(self) -> None:
        """SIGKILL the supervisor and every child it recorded that is still alive (by PID,
        only processes started since this run began)."""
        pids = [self.process.pid]
        with contextlib.suppress(OSError, ValueError):
            pids += list(json.loads((self.out / "processes.json").read_text()).values())
        for pid in pids:
            st = _starttime(pid)
            if st is not None and st >= self._since - 1:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(10)


def _pump(stream: IO[str], lines: list[str], echo: IO[str] | None) -> None:
    with contextlib.suppress(ValueError, OSError):
        for line in stream:
            lines.append(line.rstrip("\n"))
            if echo is not None:
                echo.write(line)


def _argv(cfg_or_path: Any, external: Sequence[str], transport: str, clock: str, out: Path,
          controller: str, duration: float | None, args: Sequence[str]) -> list[str]:
    """``apac run``'s command line, its flags built as the API builds them
    (``apac.api._argv``)."""
    from .api import _argv as run_flags

    flags: dict[str, Any] = {}
    if hasattr(cfg_or_path, "path") and hasattr(cfg_or_path, "duration_s"):  # a RunConfig
        path = Path(cfg_or_path.path)
        flags = {"duration": cfg_or_path.duration_s,
                 "control_period": cfg_or_path.control_period_s}
    else:
        path = Path(cfg_or_path)
    flags.update(transport=transport, clock=clock, controller=controller, out=out,
                 plots=False, progress=False, external=list(external))
    if duration is not None:
        flags["duration"] = float(duration)
    return [sys.executable, "-m", "apac.cli", "run", str(path), *run_flags(flags), *args]


@contextlib.contextmanager
def start(cfg_or_path: Any, external: Sequence[str] = (), transport: str = "zenoh",
          clock: str = "lockstep", out: str | Path | None = None, *, controller: str = "apac",
          duration: float | None = None, args: Sequence[str] = (), observer: bool = False,
          timeout: float = 60.0, echo: bool = False) -> Iterator[DistributedRun]:
    """Start a distributed run whose ``external`` joints are left to outside agents.

    Parameters
    ----------
    cfg_or_path : RunConfig or path
        The run's config (a loaded ``RunConfig`` passes its path, duration and period).
    external : sequence of str
        The outside joints (``apac run --external JOINT`` for each).
    transport, clock : str
        ``zenoh`` (the outside agents' bus); ``lockstep`` | ``realtime``.
    out : path, optional
        The run's folder (default: a new temporary folder).
    controller, duration, args
        The other joints' law, ``--duration`` and further ``apac run`` arguments.
    observer : bool
        Also write the observer's file (``apac check-agent``).
    timeout : float
        How long to wait for the connection files [s].
    echo : bool
        Copy the run's output to this process's stderr as it comes.

    Yields
    ------
    DistributedRun
        ``connections`` / ``connection_files`` by joint, ``wait(timeout)``, ``stop()``.

    Raises
    ------
    StartError
        The run ended, or printed no connection file, before ``timeout``.
    """
    external = list(external)
    if transport != "zenoh" or not external:
        raise InputError(f"apac.start: external = {external!r}, transport = {transport!r}: "
                         "outside joints over zenoh (one or more)")
    folder = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="apac-start-"))
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    if observer:
        env[OBSERVER_ENV] = "1"
    since = int(time.clock_gettime(time.CLOCK_BOOTTIME) * os.sysconf("SC_CLK_TCK"))
    proc = subprocess.Popen(_argv(cfg_or_path, external, transport, clock, folder, controller,
                                  duration, args),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    run = DistributedRun(proc, folder, _since=since)
    for stream in (proc.stdout, proc.stderr):
        threading.Thread(target=_pump, args=(stream, run.lines, sys.stderr if echo else None),
                         daemon=True).start()
    try:
        _await_connections(run, external, timeout)
        yield run
    finally:
        run.stop()
        run.kill_all()
        for f in (proc.stdout, proc.stderr):
            with contextlib.suppress(Exception):
                f.close()  # type: ignore[union-attr]


def _await_connections(run: DistributedRun, external: list[str], timeout: float) -> None:
    """Until every outside joint's connection file is printed (and read)."""
    from bus.zenoh.connection import read_connection_file

    deadline = time.monotonic() + timeout
    while len(run.connections) < len(external):
        for line in list(run.lines):
            m = _CONNECTION.search(line)
            if m and m.group(1) in external and m.group(1) not in run.connections:
                path = Path(m.group(2))
                run.connection_files[m.group(1)] = path
                run.connections[m.group(1)] = read_connection_file(path)
        if len(run.connections) == len(external):
            return
        if run.process.poll() is not None or time.monotonic() > deadline:
            time.sleep(0.2)  # the readers drain the last lines
            said = "; ".join(line for line in run.lines if "error" in line)[-400:]
            code = run.process.poll()
            raise StartError(f"apac.start: the run printed no connection file for "
                             f"{', '.join(external)} "
                             + (f"(exit code {code})" if code is not None
                                else f"within {timeout:g} s") + (f": {said}" if said else ""),
                             2 if code == 2 else 1)
        time.sleep(0.05)
