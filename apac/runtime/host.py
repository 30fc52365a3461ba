"""The process and the host around a control loop: the signal flag, the frozen heap, the
CPU wake-up bound of the loops, and this host's measured bus cycle (the figure a real-time
run's start-up warning quotes)."""

from __future__ import annotations

import contextlib
import datetime as dt
import gc
import json
import os
import platform
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any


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


class InterruptLatch:
    """Ctrl-C (SIGINT) as Python's default handles it, a ``KeyboardInterrupt``, and also
    remembered: an interrupt raised inside a callback that a library runs and whose exception
    it only prints ("Exception ignored in ...": numba's while it compiles, a finaliser's) is
    lost, and the run would go on; the latch still ends it at the loop's next poll
    (:meth:`check`). Installed only in the main thread, over the default handler (an embedding
    program's own handler is left alone), and put back on leaving the ``with`` block."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: Any = None

    def __call__(self) -> bool:
        return self.signum is not None

    def _handler(self, signum: int, _frame: Any) -> None:
        self.signum = signum
        raise KeyboardInterrupt

    def check(self) -> None:
        """Raise the remembered interrupt (``KeyboardInterrupt``), if any."""
        if self.signum is not None:
            raise KeyboardInterrupt

    def __enter__(self) -> InterruptLatch:
        if (threading.current_thread() is threading.main_thread()
                and signal.getsignal(signal.SIGINT) is signal.default_int_handler):
            self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *_exc: object) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None


# -- this host's bus cycle, measured --------------------------------------------------------

BUS_CYCLE_FILE = "bus_cycle_latency.json"
"""The per-host figure's file name, in ``$XDG_CACHE_HOME/apac/`` (``~/.cache/apac/``)."""
BUS_CYCLE_SOURCE = "benchmarks/lockstep_latency.py --save-host"
"""What writes the figure (and what the warnings tell a user to run)."""


def host_identity() -> dict[str, Any]:
    """What makes a timing figure this host's: the host name, the CPU model, the logical CPUs
    and the kernel release. A figure recorded under another identity is not quoted."""
    model = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    return {"hostname": platform.node(), "cpu_model": model, "cpus": os.cpu_count(),
            "kernel": platform.release()}


def bus_cycle_path() -> Path:
    """Where this user's per-host bus cycle figure is kept."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "apac" / BUS_CYCLE_FILE


@dataclass(frozen=True)
class BusCycleFigure:
    """The lockstep cycle latency p50 over Zenoh on loopback (plant publishes every state ->
    every agent's command is in), measured on this host for some agent counts."""

    p50_s: Mapping[int, float]
    measured_utc: str
    source: str
    path: str
    load_average: float | None = None  # the 1-minute load average when it was recorded

    def estimate_s(self, n_agents: int) -> float | None:
        """The p50 for ``n_agents``: the measured one, else the least-squares line through
        the measured counts (a cycle grows linearly with the agent processes,
        ``benchmarks/scaling.py``); ``None`` from a single other count."""
        if n_agents in self.p50_s:
            return self.p50_s[n_agents]
        if len(self.p50_s) < 2:
            return None
        ns = list(self.p50_s)
        mean_n = sum(ns) / len(ns)
        mean_t = sum(self.p50_s.values()) / len(ns)
        slope = (sum((n - mean_n) * (self.p50_s[n] - mean_t) for n in ns)
                 / sum((n - mean_n) ** 2 for n in ns))
        return max(0.0, mean_t + slope * (n_agents - mean_n))


def bus_cycle_record(p50_us: Mapping[int, float], identity: Mapping[str, Any],
                     measured_utc: str, source: str = BUS_CYCLE_SOURCE,
                     load_average: float | None = None) -> dict[str, Any]:
    """The JSON record of a measurement (agents -> p50 [us]) and the host's 1-minute load
    average then (a figure measured on a busy host is a busy host's)."""
    return {"schema": 1, "what": "lockstep cycle latency p50 over Zenoh on loopback [us], "
            "by agent processes", "host": dict(identity), "measured_utc": measured_utc,
            "load_average": load_average, "source": source,
            "cycle_latency_p50_us": {str(n): float(v) for n, v in sorted(p50_us.items())}}


def parse_bus_cycle(record: Any, identity: Mapping[str, Any], path: str
                    ) -> BusCycleFigure | None:
    """The figure of a record if it is well formed and this host's (``identity``), else
    ``None``: another host's figure, or a damaged file, is no figure."""
    try:
        if record["schema"] != 1 or record["host"] != dict(identity):
            return None
        p50 = {int(n): 1e-6 * float(v) for n, v in record["cycle_latency_p50_us"].items()}
        if not p50 or any(n < 1 or not v > 0.0 for n, v in p50.items()):
            return None
        load = record.get("load_average")
        return BusCycleFigure(p50, str(record["measured_utc"]), str(record["source"]), path,
                              None if load is None else float(load))
    except (KeyError, TypeError, ValueError, AttributeError):
        return None


def read_bus_cycle(path: Path | None = None,
                   identity: Mapping[str, Any] | None = None) -> BusCycleFigure | None:
    """This host's recorded bus cycle figure (:func:`bus_cycle_path`), or ``None`` when none
    is recorded, the file is unreadable or it was recorded on another host."""
    path = path or bus_cycle_path()
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return parse_bus_cycle(record, host_identity() if identity is None else identity,
                           str(path))


def save_bus_cycle(p50_us: Mapping[int, float], path: Path | None = None,
                   source: str = BUS_CYCLE_SOURCE) -> Path:
    """Record this host's measured lockstep cycle p50 by agent count (replacing the counts
    measured again, keeping the others when the file is this host's); the file's path."""
    path = path or bus_cycle_path()
    identity = host_identity()
    old = read_bus_cycle(path, identity)
    merged = {n: 1e6 * v for n, v in old.p50_s.items()} if old else {}
    merged.update(p50_us)
    now = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    load = round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(bus_cycle_record(merged, identity, now, source, load),
                              indent=1) + "\n")
    tmp.replace(path)
    return path
