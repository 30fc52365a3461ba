"""What the in-process run, the plant process and the supervisor share: the outcome of a run,
the progress bar, the output folder, fault records, the signal flag, the frozen heap and the
CPU wake-up bound of the loops."""

from __future__ import annotations

import contextlib
import fcntl
import gc
import math
import os
import shutil
import signal
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from contract.errors import InputError

from ..metrics import RESERVE_BYTES, RESERVE_NAME
from ..telemetry import RunRecorder

if TYPE_CHECKING:
    from plant_sim.simulator import PlantSimulator


@dataclass
class RunOutcome:
    """What a run returns to its caller (the CLI writes plots from it)."""

    metrics: dict
    recorder: RunRecorder
    out_dir: Path | None


class Progress:
    """A tqdm bar on stderr that appears only if the run lasts more than two seconds."""

    def __init__(self, total: int, desc: str, enabled: bool = True, every: int = 500) -> None:
        self.every = every
        self._bar: Any = None
        if enabled:
            try:
                from tqdm import tqdm

                self._bar = tqdm(total=total, desc=desc, unit="cyc", delay=2.0,
                                 file=sys.stderr, mininterval=0.5, leave=False)
            except ImportError:  # pragma: no cover
                self._bar = None

    def update(self, n: int) -> None:
        if self._bar is not None:
            self._bar.update(n)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def fault_record(joint: str, plant: PlantSimulator) -> dict:
    """A latched drive fault as ``metrics.json`` lists it."""
    return {"joint": joint, "kind": "watchdog", "t_s": plant.t, "cycle": plant.cycle}


def diverged_text(cycle: int, control_period_s: float, joints: list[str], q: list[float],
                  qdot: list[float], current: list[float]) -> str:
    """One line: which joints' states are not finite at ``cycle``."""
    bad = [j for k, j in enumerate(joints)
           if not all(math.isfinite(x[k]) for x in (q, qdot, current))]
    return (f"{', '.join(bad)}: the plant diverged (non-finite state) at cycle {cycle} "
            f"(t = {cycle * control_period_s:.4f} s)")


@contextlib.contextmanager
def frozen_heap() -> Iterator[None]:
    """Run a control loop with the objects built before it out of the garbage collector's
    sight (``gc.freeze``; ``gc.unfreeze`` after).

    The loop allocates little that lives, but each of Python's full collections scans the
    whole heap: about 120,000 objects (numpy, Pinocchio, Zenoh, numba and the run's own),
    40-70 ms a collection on this host, three or four times in a 4 s two-link run. That was
    15 % of an in-process run's wall time, and in real time one such pause is some 50 missed
    deadlines. Frozen, a collection scans only what the loop made since."""
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


CPU_DMA_LATENCY = "/dev/cpu_dma_latency"
"""Linux's PM QoS interface for the CPUs' wake-up latency: a process that writes a bound [us]
to it (a 32-bit integer) keeps the CPUs out of every idle state slower to leave than that for
as long as it holds the file open (the kernel honours the smallest bound held)."""


@contextlib.contextmanager
def cpu_wake_latency(bound_us: int | None, warn: Callable[[str], object],
                     path: str = CPU_DMA_LATENCY) -> Iterator[bool]:
    """Hold a CPU wake-up latency bound for the duration of a control loop
    (``transport.cpu_dma_latency_us``); yields whether it is held.

    On a virtual machine whose idle CPUs halt, each message that finds its receiver's CPU
    asleep pays the hypervisor's wake-up: on the development host that doubled the zero-work
    fan-out floor of a lockstep cycle (``benchmarks/lockstep_latency.py``). With a bound of
    0 the idle CPUs poll instead (they burn their idle time; nothing else is slowed, a poll
    yields at once to a runnable task). The file needs root or a udev rule: without it,
    ``warn`` gets one line and the loop runs unbounded. ``None``: no request."""
    if bound_us is None:
        yield False
        return
    try:
        fd = os.open(path, os.O_WRONLY)
    except OSError as exc:
        warn(f"warning: transport.cpu_dma_latency_us = {bound_us}: cannot open {path} "
             f"({exc.strerror or exc}; it needs root or a udev rule): the CPUs may sleep "
             "between cycles")
        yield False
        return
    try:
        os.write(fd, int(bound_us).to_bytes(4, sys.byteorder, signed=True))
    except OSError as exc:
        os.close(fd)
        warn(f"warning: transport.cpu_dma_latency_us = {bound_us}: writing {path} failed "
             f"({exc.strerror or exc}): the CPUs may sleep between cycles")
        yield False
        return
    try:
        yield True
    finally:
        os.close(fd)  # the request ends with the file


class OutputFolderError(InputError):
    """The output folder cannot take the run (unwritable, full, in use): exit 2, before any
    process starts."""


LOCK_NAME = ".apac.lock"
"""The lock file of an output folder (``fcntl.flock``, held for the whole run)."""
LOCK_ENV = "APAC_OUT_LOCKED"
"""Set by the supervisor for its plant: the folder whose lock the supervisor holds."""
RUN_FILES = ("metrics.json", "metrics.json.tmp", "telemetry.mcap", "cycle_latency_s.npy",
             "processes.json", "comparison.json")
"""What a run writes into its folder (and plots, ``*.png``, and each agent's
``agent-<joint>.json``): cleared before the next run."""
_held_locks: dict[Path, Any] = {}  # open lock files: each lock lasts as long as the process


def telemetry_bytes(cycles: int, joints: int) -> int:
    """About what a run's ``telemetry.mcap`` takes (JSON messages: ~150 bytes a cycle plus
    ~150 a joint, measured on the shipped configs), plus 1 MB for plots and metrics."""
    return cycles * (150 + 150 * joints) + 1_000_000


def prepare_out_dir(out_dir: str | os.PathLike[str] | None, needed_bytes: int = 0,
                    lock: bool = True) -> Path | None:
    """Make the output folder ready for one run (None: write nothing).

    Creates it, checks that it is writable and has ``needed_bytes`` free, takes its lock (a
    second run into the same folder is refused), and clears the files another run left
    there (``RUN_FILES`` and plots; checkpoints stay).

    Raises
    ------
    OutputFolderError
        One line naming the folder (exit 2).
    """
    if out_dir is None:
        return None
    p = Path(out_dir)
    where = f"--out = {str(p)!r}"
    try:
        p.mkdir(parents=True, exist_ok=True)
        probe = p / f".apac-write-test-{os.getpid()}"
        probe.write_bytes(b"x")
        probe.unlink()
    except OSError as exc:
        raise OutputFolderError(f"{where}: not writable: {exc.strerror or exc}") from None
    free = shutil.disk_usage(p).free
    if free < needed_bytes:
        raise OutputFolderError(f"{where}: {free / 1e6:.1f} MB free; the run needs about "
                                f"{needed_bytes / 1e6:.1f} MB (telemetry of every cycle)")
    held_by_parent = os.environ.get(LOCK_ENV) == str(p.resolve())
    if lock and not held_by_parent and p.resolve() not in _held_locks:
        f = open(p / LOCK_NAME, "a+")  # noqa: SIM115 - held until the process ends
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            other = f.read().strip() or "?"
            f.close()
            raise OutputFolderError(f"{where}: another run (pid {other}) is writing into it; "
                                    f"choose another folder") from None
        f.seek(0)
        f.truncate()
        f.write(f"{os.getpid()}\n")
        f.flush()
        _held_locks[p.resolve()] = f
    if not held_by_parent:
        try:  # room for metrics.json should the disk fill during the run
            (p / RESERVE_NAME).write_bytes(b"\0" * RESERVE_BYTES)
        except OSError as exc:
            raise OutputFolderError(f"{where}: cannot reserve room for metrics.json: "
                                    f"{exc.strerror or exc}") from None
        for name in RUN_FILES:
            (p / name).unlink(missing_ok=True)
        for old in (*p.glob("*.png"), *p.glob("agent-*.json")):
            old.unlink()
    return p


class StopFlag:
    """Set by SIGINT / SIGTERM (the signal number is kept); polled by the loops."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def __call__(self) -> bool:
        return self.signum is not None

    def install(self) -> StopFlag:
        """Catch SIGINT and SIGTERM from now on."""
        def handler(signum: int, _frame: Any) -> None:
            self.signum = signum

        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, handler)
        return self
