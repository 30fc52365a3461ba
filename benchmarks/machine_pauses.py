"""How often does this machine stop running us? The floor under any real-time figure.

One process per CPU, pinned, reads the monotonic clock in a tight loop for ``--duration``
seconds and records every gap between two consecutive reads longer than 50 us: a time in which
that CPU did not run the loop (the kernel ran something else, or the hypervisor did not run
the virtual CPU). No bus, no Zenoh, no control law: whatever this prints, a 1 kHz loop on this
machine suffers at least as much.

Prints per CPU the number of gaps longer than 0.1 / 0.5 / 0.8 / 5 ms, the longest, and the
share of the time lost in gaps; then how many 1 ms periods (of a 1 kHz loop) had any CPU stop
for more than 0.2 / 0.4 / 0.8 ms, and how many had every CPU stop at once (the whole machine
paused).

    python benchmarks/machine_pauses.py [--duration 10] [--cpus 0,1]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

GAP_S = 50e-6


def probe(cpu: int, duration_s: float) -> list[tuple[float, float]]:
    """Spin on ``cpu`` for ``duration_s``; return ``(end_time, length)`` of every gap."""
    os.sched_setaffinity(0, {cpu})
    clock = time.perf_counter
    gaps = []
    start = prev = clock()
    end = start + duration_s
    while prev < end:
        now = clock()
        if now - prev > GAP_S:
            gaps.append((now, now - prev))
        prev = now
    return gaps


def periods_hit(gaps: list[tuple[float, float]], t0: float, t1: float, period_s: float,
                longer_than_s: float) -> set[int]:
    """Indices of the ``period_s`` periods of [t0, t1) that a gap longer than the threshold
    overlaps."""
    hit = set()
    for end, length in gaps:
        if length <= longer_than_s:
            continue
        first = int((end - length - t0) / period_s)
        last = int((end - t0) / period_s)
        hit.update(i for i in range(max(first, 0), last + 1) if i * period_s < t1 - t0)
    return hit


def intervals(gaps) -> list[tuple[float, float]]:
    """``(start, end)`` of each gap, sorted."""
    return sorted((end - length, end) for end, length in gaps)


def union(a, b):
    """Merged intervals covered by ``a`` or ``b``."""
    out: list[list[float]] = []
    for s, e in sorted(a + b):
        if out and s <= out[-1][1]:
            out[-1][1] = max(out[-1][1], e)
        else:
            out.append([s, e])
    return [tuple(x) for x in out]


def intersection(a, b):
    """Intervals covered by both ``a`` and ``b``."""
    out, i, j = [], 0, 0
    while i < len(a) and j < len(b):
        s, e = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        if s < e:
            out.append((s, e))
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--probe"]:
        print(json.dumps(probe(int(argv[1]), float(argv[2]))))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--cpus", default=None, help="comma-separated CPUs (default: all ours)")
    args = ap.parse_args(argv)
    cpus = ([int(c) for c in args.cpus.split(",")] if args.cpus
            else sorted(os.sched_getaffinity(0)))
    print(f"spinning on CPU(s) {cpus} for {args.duration:g} s ...", flush=True)
    t0 = time.perf_counter()
    gaps = _probe_all(cpus, args.duration)
    t1 = time.perf_counter()
    _print_per_cpu(gaps, args.duration)
    periods = int(args.duration / 1e-3)
    _print_periods_hit(gaps, t0, t1, periods)
    _print_stop_events(gaps, periods)
    return 0


def _probe_all(cpus: list[int], duration: float) -> dict[int, list[tuple]]:
    """Spin one ``--probe`` process on each CPU for ``duration`` s: each CPU's gaps."""
    procs = [subprocess.Popen([sys.executable, __file__, "--probe", str(c), str(duration)],
                              stdout=subprocess.PIPE, text=True) for c in cpus]
    try:
        outs = [p.communicate(timeout=duration + 60)[0] for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    return {c: [tuple(g) for g in json.loads(o)] for c, o in zip(cpus, outs)}


def _print_per_cpu(gaps: dict[int, list[tuple]], duration: float) -> None:
    """Per CPU: the count of stops longer than 0.1, 0.5, 0.8 and 5 ms, the longest, and the
    share of the time lost to stops over 0.1 ms."""
    print(f"{'cpu':>4} {'>0.1ms':>7} {'>0.5ms':>7} {'>0.8ms':>7} {'>5ms':>6} {'longest':>9} "
          f"{'time lost':>10}")
    for c, g in gaps.items():
        lengths = [x for _, x in g]
        count = [sum(x > th for x in lengths) for th in (1e-4, 5e-4, 8e-4, 5e-3)]
        lost = sum(x for x in lengths if x > 1e-4) / duration
        print(f"{c:>4} {count[0]:>7} {count[1]:>7} {count[2]:>7} {count[3]:>6} "
              f"{1e3 * max(lengths, default=0):>7.1f}ms {100 * lost:>9.2f}%")


def _print_periods_hit(gaps: dict[int, list[tuple]], t0: float, t1: float,
                       periods: int) -> None:
    """The 1 ms periods with a stop over 0.2, 0.4 and 0.8 ms, on some CPU and on all."""
    for th in (2e-4, 4e-4, 8e-4):
        per_cpu = [periods_hit(g, t0, t1, 1e-3, th) for g in gaps.values()]
        anyone = set().union(*per_cpu)
        every = set.intersection(*per_cpu) if per_cpu else set()
        print(f"1 ms periods with a stop > {1e3 * th:.1f} ms: on some CPU {len(anyone)} "
              f"({100 * len(anyone) / periods:.2f} %), on every CPU at once {len(every)} "
              f"({100 * len(every) / periods:.2f} %)")


def _print_stop_events(gaps: dict[int, list[tuple]], periods: int) -> None:
    """The stop events (a stop on some CPU, and on every CPU at once) over 0.2, 0.4 and
    0.8 ms."""
    spans = [intervals(g) for g in gaps.values()]
    some, every = spans[0], spans[0]
    for sp in spans[1:]:
        some, every = union(some, sp), intersection(every, sp)
    print("stop events (a loop that re-bases after a stop loses at least one cycle to each):")
    for th in (2e-4, 4e-4, 8e-4):
        n_some = sum(e - s > th for s, e in some)
        n_every = sum(e - s > th for s, e in every)
        print(f"  longer than {1e3 * th:.1f} ms: {n_some} on some CPU "
              f"({100 * n_some / periods:.2f} % of {periods} 1 kHz cycles), {n_every} on every "
              f"CPU at once ({100 * n_every / periods:.2f} %)")


if __name__ == "__main__":
    sys.exit(main())
