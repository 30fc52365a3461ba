"""The process and the host around a control loop: the signal flag, the frozen heap and the
CPU wake-up bound of the loops."""

from __future__ import annotations

import contextlib
import gc
import os
import signal
import sys
from collections.abc import Callable, Iterator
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
