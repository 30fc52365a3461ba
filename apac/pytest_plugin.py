"""The pytest plugin of APAC-bus (entry point ``pytest11``: installing ``apac-bus`` loads it):
the fixture ``apac_runner`` that starts runs in a test and ends every process it started, and
the markers ``apac_system`` and ``apac_realtime``.

::

    def test_my_robot(apac_runner):
        run = apac_runner.run("my_robot.toml", transport="zenoh", duration=2.0)
        assert run.returncode == 0, run.stderr
        assert run.result.metrics.rms("joint1") < 0.5

Each ``apac run`` writes into its own folder under the test's ``tmp_path``; a distributed run
listens on a free loopback port and makes its own credentials (as ``apac run`` always does).
At teardown every process the fixture started, each child a run recorded
(``processes.json``) and every descendant is stopped by its PID (SIGKILL), and the test FAILS
if one was still running: a test waits for what it starts (``run``, ``wait``) or stops it
(``stop``). The same harness (:class:`Processes`) starts the processes of this project's own
whole-system tests.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from .api import RunResult

MARKERS = {
    "apac_system": "starts processes (apac runs, agents, loggers): every test taking the "
                   "apac_runner fixture has it",
    "apac_realtime": "runs on the wall clock (--clock realtime): timing-sensitive on a loaded "
                     "machine",
}


def pytest_configure(config: pytest.Config) -> None:
    for name, text in MARKERS.items():
        config.addinivalue_line("markers", f"{name}: {text}")


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item,
                              call: pytest.CallInfo[None]) -> Iterator[None]:
    """A test that passed but left a process of ``apac_runner`` running fails (the test
    itself, not only its teardown); the teardown then ends the process."""
    report: Any = yield
    runner = getattr(item, "funcargs", {}).get("apac_runner")
    if call.when == "call" and report.passed and isinstance(runner, ApacRunner):
        left = runner.procs.still_running()
        if left:
            report.outcome = "failed"
            report.longrepr = "apac_runner: processes left after the test: " + "; ".join(left)
            runner.procs.strict = False  # said once: the teardown stops them
    return report


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """``apac_system`` on every test that takes ``apac_runner``."""
    for item in items:
        if "apac_runner" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.apac_system)


# -- processes, by PID ------------------------------------------------------------------------


def default_sigint() -> None:
    """``preexec_fn`` of a child a test stops with SIGINT: SIGINT back to its default action
    in the child, whatever the suite inherited. A shell that runs pytest as a background job
    starts it with SIGINT ignored, an ignored signal stays ignored across exec, and Python
    then installs no KeyboardInterrupt handler: ``python -m can.logger`` would never stop.
    (``Popen(restore_signals=True)`` restores SIGPIPE, SIGXFZ and SIGXFSZ only.)"""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def apac_cmd(*args: object) -> list[str]:
    """The command line of ``apac ARGS...`` in this interpreter."""
    return [sys.executable, "-m", "apac.cli", *map(str, args)]


def alive(pid: int) -> bool:
    """True if ``pid`` exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):  # gone (the read can race the exit)
        return False


def wait_for(predicate: Callable[[], Any], timeout: float, what: str) -> Any:
    """Poll ``predicate`` until it is true (returned); AssertionError after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = predicate()
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _stat(pid: int) -> list[str] | None:
    """The fields of ``/proc/<pid>/stat`` after the command (state, ppid, ...), or None."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[-1].split()
    except (FileNotFoundError, ProcessLookupError):
        return None


def _descendants(roots: set[int]) -> set[int]:
    """Every living process under ``roots`` (by the parent PID of each one in /proc)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and (st := _stat(int(entry))) is not None and st[0] != "Z":
            children.setdefault(int(st[1]), []).append(int(entry))
    found: set[int] = set()
    todo = list(roots)
    while todo:
        for c in children.get(todo.pop(), ()):
            if c not in found:
                found.add(c)
                todo.append(c)
    return found


def _recorded_children(out_dir: Path | None) -> set[int]:
    """The PIDs a supervisor recorded in ``<out>/processes.json`` (plant and agents)."""
    if out_dir is None or not (out_dir / "processes.json").exists():
        return set()
    with contextlib.suppress(Exception):
        return set(json.loads((out_dir / "processes.json").read_text()).values())
    return set()


class Processes:
    """Every process one test starts.

    ``procs("run", cfg, ...)`` starts ``apac run cfg ...`` (stdout and stderr piped, text);
    ``procs.start(cmd, ...)`` any command, with Popen's keywords; ``procs.run(cmd, timeout=)``
    one to its end, as ``subprocess.run`` (killed at the timeout, which fails the test);
    ``out_dir=`` names the folder where an ``apac run`` records its children
    (``processes.json``). At teardown (:meth:`stop_all`) every process started, each child it
    recorded and every descendant is stopped by its PID (SIGKILL); what is reported (the test
    fails): one left alive after SIGKILL, a process that had ended by itself and left a
    recorded child running, and (``strict``) a process still running at teardown.
    """

    def __init__(self, grace_s: float = 10.0, strict: bool = False) -> None:
        self.grace_s = grace_s  # how long the children of an ended process may take to end
        self.strict = strict
        self._started: list[tuple[subprocess.Popen, Path | None]] = []
        self.stderr: dict[int, list[str]] = {}
        # clock ticks since boot, as /proc/<pid>/stat's start time: a PID recorded by a run
        # and reused since by a process older than the test is never taken for one of ours
        self._since = int(time.clock_gettime(time.CLOCK_BOOTTIME) * os.sysconf("SC_CLK_TCK"))

    def _ours(self, pid: int) -> bool:
        """``pid`` is alive (not a zombie) and started during this test."""
        st = _stat(pid)
        return st is not None and st[0] != "Z" and int(st[19]) >= self._since - 1

    def __call__(self, *args: object, out_dir: Path | None = None,
                 **kw: Any) -> subprocess.Popen:
        return self.start(apac_cmd(*args), out_dir=out_dir, **kw)

    def start(self, cmd: Sequence[Any], *, out_dir: Path | None = None,
              collect_stderr: bool = False, **kw: Any) -> subprocess.Popen:
        """Start ``cmd``; ``collect_stderr``: its stderr lines go to ``self.stderr[pid]``
        (a reader thread), as they come."""
        kw.setdefault("stdout", subprocess.PIPE)
        kw.setdefault("stderr", subprocess.PIPE)
        kw.setdefault("text", True)
        kw.setdefault("preexec_fn", default_sigint)  # stoppable by SIGINT however started
        p = subprocess.Popen(list(cmd), **kw)
        self._started.append((p, out_dir))
        if collect_stderr:
            lines = self.stderr.setdefault(p.pid, [])

            def collect() -> None:
                with contextlib.suppress(ValueError, OSError):  # closed at teardown
                    for line in p.stderr or ():
                        lines.append(line)

            threading.Thread(target=collect, daemon=True).start()
        return p

    def run(self, cmd: Sequence[Any], *, timeout: float = 120, input: str | None = None,
            **kw: Any) -> subprocess.CompletedProcess:
        """Run ``cmd`` to its end (stdout and stderr captured, text)."""
        if input is not None:
            kw.setdefault("stdin", subprocess.PIPE)
        p = self.start(cmd, **kw)
        return self.communicate(p, timeout=timeout, input=input)

    @staticmethod
    def communicate(p: subprocess.Popen, timeout: float,
                    input: str | None = None) -> subprocess.CompletedProcess:
        """Wait for ``p`` (its output captured); killed at ``timeout`` (TimeoutExpired)."""
        try:
            out, err = p.communicate(input, timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.communicate()
            raise
        return subprocess.CompletedProcess(p.args, p.returncode, out, err)

    def stop(self, p: subprocess.Popen, timeout: float = 10.0) -> None:
        """End ``p`` now (SIGINT, then SIGKILL after ``timeout``) and the children it
        recorded, as a test that is done with it."""
        out = next((o for q, o in self._started if q is p), None)
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout)
        kids = _descendants({p.pid}) | _recorded_children(out)
        if p.poll() is None:
            p.kill()
            p.wait(10)
        self._kill(kids, roots=False)

    def still_running(self) -> list[str]:
        """The processes started that are still running, one line each."""
        return [f"pid {p.pid} ({_short(p)}) was still running at the end of the test "
                "(stopped by its PID)" for p, _ in self._started if p.poll() is None]

    def stop_all(self) -> list[str]:
        """Stop every process by its PID; what was left (one line each), none if clean."""
        left = self._leaks()
        if self.strict:
            left += self.still_running()
        roots = {p.pid for p, _ in self._started if p.poll() is None}
        pids = _descendants(roots)  # before the kill: then they are still found by parent
        for _, out in self._started:
            pids |= _recorded_children(out)
        self._kill(pids - roots)
        left += self._survivors(pids)
        self._close_pipes()
        return left

    def _leaks(self) -> list[str]:
        """Children recorded by a process that ended by itself (not killed by the test) that
        are still running ``grace_s`` later."""
        left: list[str] = []
        for p, out in self._started:
            if p.poll() is None or p.returncode == -signal.SIGKILL:
                continue
            kids = _recorded_children(out)

            def gone(kids: set[int] = kids) -> bool:
                return not any(map(self._ours, kids))

            with contextlib.suppress(AssertionError):
                wait_for(gone, self.grace_s, "children")
            left += [f"pid {k} (recorded in {out}/processes.json) outlived pid {p.pid}"
                     for k in kids if self._ours(k)]
        return left

    def _kill(self, others: set[int], roots: bool = True) -> None:
        """SIGKILL every process started (``roots``), then every other one of ours in
        ``others``."""
        for p, _ in self._started if roots else ():
            if p.poll() is None:
                p.kill()
        for pid in others:
            if self._ours(pid):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)

    def _survivors(self, pids: set[int]) -> list[str]:
        left: list[str] = []
        for p, _ in self._started:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(10)
            if p.poll() is None:
                left.append(f"pid {p.pid} ({_short(p)}) survived SIGKILL")
        with contextlib.suppress(AssertionError):
            wait_for(lambda: not any(map(self._ours, pids)), 10, "every process to end")
        return left + [f"pid {k} survived SIGKILL" for k in pids if self._ours(k)]

    def _close_pipes(self) -> None:
        for p, _ in self._started:
            for f in (p.stdin, p.stdout, p.stderr):
                if f is not None:
                    with contextlib.suppress(Exception):
                        f.close()


def _short(p: subprocess.Popen) -> str:
    args = p.args if isinstance(p.args, list | tuple) else [p.args]
    return " ".join(map(str, args))[:80]


# -- apac runs in a test ---------------------------------------------------------------------


@dataclass
class ApacRun:
    """An ``apac run`` that ended: its exit code, output and folder; ``result`` reads the
    folder (:class:`apac.RunResult`: outcome, typed metrics, telemetry)."""

    args: list[str]
    returncode: int
    stdout: str
    stderr: str
    out: Path

    @property
    def result(self) -> RunResult:
        from .api import RunResult

        return RunResult.load(self.out)


class ApacRunner:
    """Starts ``apac run`` (and any other command) in one test: the fixture ``apac_runner``.

    ``run(config, *args, timeout=, **overrides)`` runs ``apac run`` to its end; ``start``
    starts it in the background (``wait`` for it, or ``stop`` it); ``spawn(cmd)`` starts any
    other command (an agent of your own, a logger). ``overrides`` are ``apac run``'s flags as
    keywords, as :func:`apac.load_config` takes them (``transport="zenoh"``,
    ``duration=2.0``, ``plots=False``); each run writes into a folder of its own under
    ``tmp_path`` unless ``out=`` says otherwise, and shows no progress bar.
    """

    def __init__(self, tmp_path: Path, procs: Processes) -> None:
        self.tmp_path = tmp_path
        self.procs = procs
        self.outs: dict[int, Path] = {}  # pid of a run started -> its output folder
        self._n = 0

    def out_dir(self) -> Path:
        """A new, empty output folder under the test's ``tmp_path``."""
        self._n += 1
        out = self.tmp_path / f"apac-run-{self._n}"
        out.mkdir(parents=True, exist_ok=True)
        return out

    def command(self, config: str | os.PathLike[str], *args: object,
                **overrides: Any) -> tuple[list[str], Path]:
        """The ``apac run`` command line of ``config`` and its output folder."""
        from .api import _argv

        out = Path(overrides.pop("out")) if overrides.get("out") else self.out_dir()
        overrides.setdefault("progress", False)
        cmd = apac_cmd("run", os.fspath(config), "--out", out, *_argv(overrides), *args)
        return cmd, out

    def start(self, config: str | os.PathLike[str], *args: object,
              **overrides: Any) -> subprocess.Popen:
        """Start ``apac run config`` in the background (its folder: ``outs[p.pid]``)."""
        cmd, out = self.command(config, *args, **overrides)
        p = self.procs.start(cmd, out_dir=out)
        self.outs[p.pid] = out
        return p

    def wait(self, p: subprocess.Popen, timeout: float = 300) -> ApacRun:
        """Wait for a run :meth:`start` started (killed at ``timeout``: TimeoutExpired)."""
        done = self.procs.communicate(p, timeout)
        return ApacRun([str(a) for a in done.args], done.returncode, done.stdout, done.stderr,
                       self.outs[p.pid])

    def run(self, config: str | os.PathLike[str], *args: object, timeout: float = 300,
            **overrides: Any) -> ApacRun:
        """Run ``apac run config`` to its end."""
        return self.wait(self.start(config, *args, **overrides), timeout)

    def spawn(self, cmd: Sequence[Any], **popen: Any) -> subprocess.Popen:
        """Start any command (stdout and stderr piped, text, unless ``popen`` says)."""
        return self.procs.start(cmd, **popen)

    def stop(self, p: subprocess.Popen, timeout: float = 10.0) -> None:
        """End ``p`` (SIGINT, then SIGKILL) and the processes it started."""
        self.procs.stop(p, timeout)

    free_port = staticmethod(free_port)


@pytest.fixture
def apac_runner(tmp_path: Path) -> Iterator[ApacRunner]:
    """Runs of ``apac`` in a test (:class:`ApacRunner`); every process it started is ended
    at teardown, and the test fails if one was left running."""
    procs = Processes(strict=True)
    yield ApacRunner(tmp_path, procs)
    left = procs.stop_all()
    if left:
        pytest.fail("apac_runner: processes left after the test: " + "; ".join(left),
                    pytrace=False)
