"""The children of ``apac run``, forked from the supervisor instead of started afresh.

A fresh ``python -m apac.cli plant`` / ``agent`` spends about 1 s of CPU on its imports
(numpy, Pinocchio, Zenoh, apac) and 0.5-0.8 s on numba's import and its kernels' load from
the cache: on 2 cores, three children doing it at once were most of a run's start-up. The
supervisor has imported most of that already (the configuration needs numpy and Pinocchio),
so it imports the rest once (:func:`preload`: the children's modules, numba, the compiled
law and the plant's kernels, but no Zenoh session: Zenoh's runtime threads do not survive a
fork) and then forks each child (:func:`fork_command`), which runs the very command a user
would type, ``apac.cli.main([...])``, and ends with ``apac.cli.exit_now``. Each child opens
its own Zenoh session after the fork.

A forked child is a process of its own (its PID in ``processes.json``, its own signals and
exit code, ``PR_SET_PDEATHSIG``, its CPU affinity) and behaves as the started one: the
signal handlers are Python's defaults until its command installs its own, the environment
is the one it would have been given, stdout and stderr are unbuffered
(``PYTHONUNBUFFERED``), the plant's stdout is a pipe to the supervisor. What it inherited
and does not own is let go: the output folder's lock (the supervisor's), the other
children's pipes, the supervisor's exit handlers and finalizers.

Forking is used only by the ``apac`` command itself (:data:`enabled`, set by
``apac.cli.entry``), while the supervisor runs no other thread (a thread's locks would be
copied held), and not with ``APAC_SPAWN=exec``; otherwise each child is a fresh interpreter
as before (``subprocess.Popen``), e.g. under ``apac.run`` in a user's program that may hold a
Zenoh session or threads of its own.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import gc
import io
import logging
import os
import signal
import subprocess
import sys
import threading
import time
import traceback
import weakref
from collections.abc import Iterable, Iterator
from typing import IO, Any, NoReturn

SPAWN_ENV = "APAC_SPAWN"
"""``exec``: every child of ``apac run`` is a fresh interpreter (no fork)."""

enabled = False
"""Set by the ``apac`` command (``apac.cli.entry``): its supervisor may fork its children."""


def can_fork() -> bool:
    """True when this process may fork the children of a run: the ``apac`` command, on a
    POSIX system, with no thread but the main one (and not ``APAC_SPAWN=exec``)."""
    return (enabled and hasattr(os, "fork") and os.environ.get(SPAWN_ENV) != "exec"
            and threading.current_thread() is threading.main_thread()
            and threading.active_count() == 1)


def preload(controller: str, cfg: Any = None) -> None:
    """Import what the plant and the agents need before their first cycle, and load their
    compiled kernels from numba's cache (the law's for ``controller == "apac"``, and with
    ``cfg`` the agents' compiled cycles: :func:`_warm_agents`), so that the forked children
    find them loaded. Opens no session and starts no thread."""
    from plant_sim import kernels

    from . import agent_process, plant_process  # noqa: F401 - their imports, loaded here

    kernels.entry_points()
    if controller == "apac":
        import joint_agent.kernel  # noqa: F401 - the compiled law, loaded at import

        if cfg is not None:
            _warm_agents(cfg)


def _warm_agents(cfg: Any) -> None:
    """APAC's compiled cycle (``joint_agent.hot``: its entry point, the reference's and the
    basis' kernels), loaded as an agent's first ready loads it (40-60 ms of CPU each, before
    its ready message), once for each kind of joint (mode, drive, reference) of ``cfg``. A
    core that cannot be built is left to its agent, which says why."""
    from ..build import build_agent_core, build_drives

    seen = set()
    for joint, drive in zip(cfg.joints, build_drives(cfg)):
        kind = (joint.mode, joint.drive.kind, type(joint.make_reference()))
        if kind in seen:
            continue
        seen.add(kind)
        with contextlib.suppress(Exception):  # the agent itself reports it
            hot = build_agent_core(cfg, joint, "apac", drive.capabilities).compiled_step()
            if hot is not None:
                hot.prepare(0)


@contextlib.contextmanager
def collector_paused() -> Iterator[None]:
    """The garbage collector off for a burst of short-lived objects, then on again as it was:
    while the supervisor loads and forks (its full collections scan every module's objects:
    0.1-0.15 s of CPU over the preload; the forks freeze what exists, :func:`fork_flushed`,
    so a child's collections never scan the objects it inherited), and while a figure is
    made (some 100,000 objects, whose collections scanned the whole heap of numpy,
    Pinocchio, numba and matplotlib: a third of a figure's time in a run's supervisor)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


class Forked:
    """A forked child as ``apac.runtime.supervisor`` uses a ``subprocess.Popen``: ``pid``,
    ``returncode`` (negative: the signal that ended it), ``stdout`` (the plant's pipe),
    :meth:`poll`, :meth:`wait`, :meth:`send_signal`, :meth:`kill`."""

    def __init__(self, pid: int, stdout: IO[bytes] | None) -> None:
        self.pid = pid
        self.stdout = stdout
        self.returncode: int | None = None

    def poll(self) -> int | None:
        """The exit code once the child has ended (it is reaped then), else None."""
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # reaped elsewhere: its code is lost
                self.returncode = 255
            else:
                if pid == self.pid:
                    self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the child's end (``subprocess.TimeoutExpired`` after ``timeout`` s)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        delay = 0.0005
        while self.poll() is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout or 0.0)
            time.sleep(delay)
            delay = min(2 * delay, 0.05)
        assert self.returncode is not None
        return self.returncode

    def send_signal(self, signum: int) -> None:
        """Send ``signum`` to the child, unless it has been reaped (its PID may be reused)."""
        if self.returncode is None:
            os.kill(self.pid, signum)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def collector_off_to_exit() -> None:
    """In the ``apac`` command (:data:`enabled`), the garbage collector off for the rest of
    the process: after its loop a run's supervisor reads the telemetry back and draws (some
    200,000 objects that live until it exits, :func:`apac.cli.exit_now`), and a full
    collection there scanned them all for nothing (20-70 ms before the first drawing)."""
    if enabled:
        gc.disable()


_kept: list[Any] = []


def keep_to_exit(obj: Any) -> None:
    """In the ``apac`` command (:data:`enabled`), ``obj`` is never freed: the process ends
    with ``os._exit`` (:func:`apac.cli.exit_now`), and freeing, e.g., a run's 16,000 decoded
    telemetry messages took 30 ms just before its plots were drawn."""
    if enabled:
        _kept.append(obj)


def fork_flushed() -> int:
    """``os.fork()`` once this process's buffered output is written (not twice, by both),
    with this process's objects frozen (``gc.freeze``): the child's collections never scan
    them, nor touch their pages (copied on write). The ``apac`` command (:data:`enabled`)
    keeps them frozen: they live until its exit; elsewhere (``apac.run`` in a user's
    program) they are unfrozen after the fork, as they were."""
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    thaw = not enabled and gc.get_freeze_count() == 0
    gc.freeze()
    pid = os.fork()
    if pid != 0 and thaw:
        gc.unfreeze()
    return pid


def fork_command(argv: list[str], env: dict[str, str], cpus: set[int] | None = None,
                 pipe_stdout: bool = False, close: Iterable[int] = ()) -> Forked:
    """Fork a child that runs ``apac <argv>`` with the environment ``env`` (pinned to
    ``cpus`` if given; its stdout a pipe to this process with ``pipe_stdout``; the file
    descriptors ``close`` closed in it)."""
    read_end, write_end = os.pipe() if pipe_stdout else (-1, -1)
    parent = os.getpid()
    pid = fork_flushed()
    if pid == 0:  # pragma: no cover - the child (its behaviour is checked by the run tests)
        _run_child(argv, env, cpus, parent, write_end, [read_end, *close])
    if pipe_stdout:
        os.close(write_end)
        return Forked(pid, os.fdopen(read_end, "rb"))
    return Forked(pid, None)


def _run_child(argv: list[str], env: dict[str, str], cpus: set[int] | None, parent: int,
               stdout_fd: int, close: list[int]) -> NoReturn:  # pragma: no cover - a child
    code = 1
    try:
        _become_child(env, cpus, parent, stdout_fd, close)
        sys.argv = [sys.argv[0], *argv]
        from .. import cli

        code = cli.main(argv)
    except SystemExit as exc:  # argparse's own exit (its message is printed)
        code = exc.code if isinstance(exc.code, int) else 0 if exc.code is None else 1
        if isinstance(exc.code, str):
            print(exc.code, file=sys.stderr)
    except BaseException:  # noqa: BLE001 - as a fresh interpreter: the traceback, exit 1
        traceback.print_exc()
        code = 1
    finally:
        from ..cli import exit_now

        exit_now(code)


def _become_child(env: dict[str, str], cpus: set[int] | None, parent: int, stdout_fd: int,
                  close: list[int]) -> None:  # pragma: no cover - runs in a forked child
    """What a fresh ``apac`` process of the run would be: see the module's doc."""
    with contextlib.suppress(Exception):
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the supervisor died before the line above
        os._exit(1)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    gc.enable()  # as a fresh interpreter (what it inherited is frozen: fork_flushed)
    if cpus:
        os.sched_setaffinity(0, cpus)
    os.environ.clear()
    os.environ.update(env)
    if stdout_fd >= 0:
        os.dup2(stdout_fd, 1)
        os.close(stdout_fd)
    for fd in close:
        if fd >= 0:
            with contextlib.suppress(OSError):
                os.close(fd)
    sys.stdout = _unbuffered(1, sys.stdout)
    sys.stderr = _unbuffered(2, sys.stderr)
    _forget_parents_exit_work()


def _unbuffered(fd: int, like: Any) -> io.TextIOWrapper:
    """A text stream on ``fd`` that writes through at once (as ``PYTHONUNBUFFERED``)."""
    return io.TextIOWrapper(io.FileIO(fd, "w", closefd=False),
                            encoding=getattr(like, "encoding", None) or "utf-8",
                            errors=getattr(like, "errors", None) or "strict",
                            write_through=True)


def _forget_parents_exit_work() -> None:  # pragma: no cover - runs in a forked child
    """The supervisor's exit handlers, finalizers and output-folder lock are not this
    child's: dropped (the lock stays the supervisor's: closing this copy of its file does
    not release it). The handlers a child's own work needs at exit are registered again."""
    from .output import forget_inherited_locks

    for f in list(weakref.finalize._registry):  # type: ignore[attr-defined]
        f.atexit = False
    atexit._clear()
    atexit.register(logging.shutdown)
    atexit.register(weakref.finalize._exitfunc)  # type: ignore[attr-defined]
    forget_inherited_locks()  # registers the folders' release at exit again, last
