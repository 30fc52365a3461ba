"""Where a run's wall time goes, as the user who started it waits for it.

``metrics.json`` carries ``phases_s``: ``startup`` (from the start of the process the user
started, ``apac run``, to the loop's first cycle: imports, builds, kernel loads, the other
processes and their links), ``loop`` (the loop, up to the telemetry's close), ``finish``
(from the loop's end to the verdict written in ``metrics.json``: the processes' exit, the
metrics) and ``plots`` (after the verdict is written: a bus run's telemetry read back from its
MCAP and the PNGs drawn, some of them by forked processes that are waited for), with their
``total``: the four one after the other, from the process's start to its PNGs written. Seen
from outside, the command's wall time is that total plus the interpreter's exec before the
process's clock starts and its exit after (``apac.cli.exit_now``: tens of ms).
The loop's wall-clock window comes from whoever ran it (the plant process or the in-process
run) as ``loop_wall_clock_s``: its start on the wall clock and its length on the monotonic
clock that times the loop's ``wall_s`` (the wall clock's own difference can come out shorter
than ``wall_s``: it is slewed, and read a moment apart); the rest is measured by the process
that writes the verdict.
"""

from __future__ import annotations

import os
import time
from typing import Any

_IMPORTED_UNIX = time.time()


def process_start_unix() -> float:
    """The wall-clock time [s since the epoch] this process started (Linux: from
    ``/proc/self/stat``, to about 10 ms; elsewhere: when this module was imported)."""
    try:
        with open("/proc/self/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
        with open("/proc/uptime", "rb") as f:
            uptime_s = float(f.read().split()[0])
        started_after_boot_s = int(fields[19]) / os.sysconf("SC_CLK_TCK")  # field 22
    except (OSError, ValueError, IndexError):
        return _IMPORTED_UNIX
    return min(_IMPORTED_UNIX, time.time() - (uptime_s - started_after_boot_s))


def loop_window(start_unix: float, seconds: float) -> dict[str, float]:
    """The ``loop_wall_clock_s`` entry of the loop's metrics: a loop that began at
    ``start_unix`` (wall clock) and took ``seconds`` (``time.perf_counter``, as its
    ``wall_s``)."""
    return {"start": start_unix, "end": start_unix + seconds, "seconds": seconds}


def phases(metrics: dict[str, Any], started_unix: float,
           verdict_unix: float | None = None) -> dict[str, float] | None:
    """``phases_s`` of a run whose verdict is written at ``verdict_unix`` (default: now) by
    a process that started at ``started_unix``; None when the loop never ran."""
    window = metrics.get("loop_wall_clock_s")
    if not window:
        return None
    end = time.time() if verdict_unix is None else verdict_unix
    startup = max(0.0, window["start"] - started_unix)
    loop = max(0.0, window.get("seconds", window["end"] - window["start"]))
    finish = max(0.0, end - window["end"])
    return {"startup": startup, "loop": loop, "finish": finish,
            "total": startup + loop + finish}


def with_plots(phases_s: dict[str, float] | None, plots_s: float) -> dict[str, float] | None:
    """``phases_s`` once the plots are drawn (they take ``plots_s``)."""
    if phases_s is None:
        return None
    return dict(phases_s, plots=plots_s, total=phases_s["total"] + plots_s)
