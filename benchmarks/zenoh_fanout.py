"""The floor of a lockstep cycle over Zenoh: fan-out to N echo processes that do no work.

A *plant* process (this one) listens on ``tcp/127.0.0.1:<free port>`` (peer mode, multicast
scouting off) and spawns N *echo* processes that connect to it. Each cycle the plant publishes
one 40-byte payload on every ``apac/bench/fan/<k>/state`` and waits until every echo has sent
it back on ``apac/bench/fan/<k>/cmd``; the echo's callback does nothing else. The next cycle
starts from the callback that delivers the last echo (as the plant's lockstep loop does). The
time from the first ``put`` to the last echo is what a lockstep cycle can never beat with one
Zenoh process per joint on this machine, whatever the control law costs; N = 1 is the raw
round trip measured by the same harness.

Usage::

    python benchmarks/zenoh_fanout.py                 # N = 1, 2, 6; default settings
    python benchmarks/zenoh_fanout.py --n 6 --spread --low-latency --work-us 10
    python benchmarks/zenoh_fanout.py --n 2 --spread --rate 1000 --cycles 10000   # real time

``--spread`` pins the plant to the first CPU and echo k to CPU (k+1) mod ncpu (the layout
of ``transport.pin_cpus``: ``apac.runtime.supervisor.cpu_split``); ``--work-us``
makes each echo spin that long before answering (a stand-in for the control law);
``--plant-us`` makes the plant spin that long between the last echo of a cycle and the next
cycle's first put, where the plant integrates (outside the measured cycle, as in
``apac run``: its ``metrics.json`` ``plant_step_us``); ``--cpu-dma-latency US`` holds that CPU
wake-up bound for the measurement (``transport.cpu_dma_latency_us``; 0: idle CPUs poll);
``--json PATH`` also writes every measurement there as JSON.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import secrets
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import zenoh

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from apac.runtime.host import cpu_wake_latency  # noqa: E402
from apac.runtime.supervisor import cpu_split  # noqa: E402
from benchmarks.zenoh_pingpong import percentile  # noqa: E402
from bus.zenoh.session import (  # noqa: E402
    endpoint,
    free_tcp_port,
    wait_for_matching,
    zenoh_config,
)
from contract.messages import (  # noqa: E402
    command_head,
    command_payload,
    decode_state_fields,
    expected_command_value,
    state_payload,
)

PAYLOAD = b"\x00" * 40
STOP_KEY = "apac/bench/fan/stop"
PROTOCOL_MODE = "torque"  # --protocol: the mode of the echoes' commands


def _key(k: int, kind: str) -> str:
    return f"apac/bench/fan/{k}/{kind}"


def _publisher(session, key: str):
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                     express=True)


def _echo_main(ep: str, k: int, low_latency: bool, work_us: float, timeout_s: float,
               own_file: str = "", token_hex: str = "") -> int:
    parent = os.getppid()
    done = threading.Event()
    own: list[int] = []  # the echo's own time per cycle: callback entry -> put returned [ns]
    clock = time.perf_counter_ns
    with zenoh.open(zenoh_config("peer", connect=[ep], low_latency=low_latency)) as s:
        pub = _publisher(s, _key(k, "cmd"))
        if not wait_for_matching(pub, timeout=timeout_s):  # the plant hears us first
            return 4
        put, work = pub.put, work_us * 1e-6
        # --protocol: a joint agent's messages without its law (its token attached)
        attachment = zenoh.ZBytes(bytes.fromhex(token_hex)) if token_hex else None

        def spin() -> None:
            end = time.perf_counter() + work
            while time.perf_counter() < end:
                pass

        def echo(sample) -> None:
            t0 = clock()
            if work:
                spin()
            try:
                put(sample.payload)
            except zenoh.ZError:  # a state still in flight as the session closes: the end
                return
            own.append(clock() - t0)

        def protocol_echo(sample) -> None:
            t0 = clock()
            c = decode_state_fields(sample.payload.to_bytes())[0]
            if work:
                spin()
            try:
                put(command_payload(c, PROTOCOL_MODE, 0.0), attachment=attachment)
            except zenoh.ZError:  # as in echo
                return
            own.append(clock() - t0)

        s.declare_subscriber(_key(k, "state"), protocol_echo if token_hex else echo)
        s.declare_subscriber(STOP_KEY, lambda _s: done.set())
        end = time.monotonic() + timeout_s
        while not done.wait(0.05):
            if time.monotonic() > end or os.getppid() != parent:
                return 3
    if own_file:
        Path(own_file).write_text(json.dumps(own))
    return 0


def measure_fanout(n: int, cycles: int = 3000, warmup: int = 300, spread: bool = False,
                   low_latency: bool = False, work_us: float = 0.0,
                   timeout_s: float = 90.0, rate_hz: float | None = None,
                   plant_us: float = 0.0, cpu_dma_latency_us: int | None = None,
                   protocol: bool = False) -> dict:
    """Lockstep fan-out to ``n`` echo processes: p50 / p99 of the cycle in microseconds.

    Parameters
    ----------
    n : int
        Echo processes (joints).
    cycles, warmup : int
        Measured cycles, and cycles done first and discarded.
    spread : bool
        Pin this process to the first CPU and echo k to CPU ``(k + 1) mod ncpu``, the layout
        of ``transport.pin_cpus`` (``apac.runtime.supervisor.cpu_split``; the pinning is applied
        to the calling process for the duration of the call, then restored).
    low_latency : bool
        Zenoh's ``transport/unicast/lowlatency`` on every session.
    work_us : float
        Busy time of each echo before it answers.
    timeout_s : float
        Bound on the whole measurement; the echoes are killed by PID after it.
    rate_hz : float, optional
        Pace the cycles on the wall clock at this rate instead (the plant's real-time rule:
        a cycle whose echoes are not all in 0.8 of a period after its scheduled start is a
        deadline miss; a start more than half that window late re-bases the schedule).
    plant_us : float
        Busy time of the plant once a cycle has closed, before the next cycle's first put
        (the plant's step; not in the measured cycle): lockstep, in the callback of the
        cycle's last echo; paced, in the pacing thread.
    protocol : bool
        APAC-bus's own messages instead of 40 zero bytes, without the law and the dynamics:
        the plant sends each echo a ``StateMsg`` payload (all encoded before the first put),
        the echo decodes it and answers the ``CommandMsg`` of its cycle with its session token
        attached, and the plant checks the token and the command as ``apac run``'s plant
        does (``contract.messages.expected_command_value``).
    cpu_dma_latency_us : int, optional
        Hold this CPU wake-up latency bound during the measurement
        (``apac.runtime.host.cpu_wake_latency``); ``held_cpu_dma_latency`` in the result says
        whether it was held.

    Returns
    -------
    dict
        ``n``, ``p50_us``, ``p99_us``, ``max_us``, ``cycles`` and the settings; paced:
        ``deadline_misses`` and ``overruns`` too.
    """
    warnings: list[str] = []
    with cpu_wake_latency(cpu_dma_latency_us, warnings.append) as held:
        r = _measure(n, cycles, warmup, spread, low_latency, work_us, timeout_s, rate_hz,
                     plant_us, protocol)
    for line in warnings:
        print(line, file=sys.stderr)
    r["cpu_dma_latency_us"] = cpu_dma_latency_us
    r["held_cpu_dma_latency"] = held
    return r


def _measure(n: int, cycles: int, warmup: int, spread: bool, low_latency: bool,
             work_us: float, timeout_s: float, rate_hz: float | None, plant_us: float,
             protocol: bool) -> dict:
    saved = os.sched_getaffinity(0)
    plant_cpus, echo_cpus = cpu_split(spread, n)
    if plant_cpus:
        os.sched_setaffinity(0, plant_cpus)
    ep = endpoint(free_tcp_port())
    session = zenoh.open(zenoh_config("peer", listen=[ep], low_latency=low_latency))
    procs: list[subprocess.Popen] = []
    try:
        pubs = [_publisher(session, _key(k, "state")) for k in range(n)]
        total = warmup + cycles
        lat_ns = [0] * total
        lock = threading.Lock()
        done = threading.Event()
        st = {"c": 0, "pending": n, "t0": 0}
        clock = time.perf_counter_ns
        plant_s = plant_us * 1e-6

        tokens = [secrets.token_bytes(16) for _ in range(n)] if protocol else []
        heads = [b""]  # --protocol: the open cycle's command head

        def start_cycle() -> None:
            st["pending"] = n
            c = st["c"]
            if protocol:  # the plant's own state payloads, all encoded before the first put
                heads[0] = command_head(c, PROTOCOL_MODE)
                payloads = [state_payload(c, c * 1e-3, 0.0, 0.0, None, 0, c - 1 if c else None)
                            for _ in pubs]
                st["t0"] = clock()
                for p, payload in zip(pubs, payloads):
                    p.put(payload)
                return
            st["t0"] = clock()
            payload = c.to_bytes(8, "little") + PAYLOAD[8:]
            for p in pubs:
                p.put(payload)

        def on_echo(sample, k: int = 0) -> None:
            with lock:
                if protocol:  # the plant's sender check and command check (plant_sim.server)
                    att = sample.attachment
                    if att is None or att.to_bytes() != tokens[k] or expected_command_value(
                            sample.payload.to_bytes(), heads[0]) is None:
                        return  # a late echo of an earlier (paced) cycle
                elif int.from_bytes(sample.payload.to_bytes()[:8], "little") != st["c"]:
                    return  # a late echo of an earlier (paced) cycle
                st["pending"] -= 1
                if st["pending"]:
                    return
                c = st["c"]
                lat_ns[c] = clock() - st["t0"]
                if rate_hz:
                    done.set()  # the pacing thread starts the next cycle
                    return
                st["c"] = c + 1
                if c + 1 >= total:
                    done.set()
                    return
                if plant_s:  # the plant's step, where the plant does it
                    end = time.perf_counter() + plant_s
                    while time.perf_counter() < end:
                        pass
                start_cycle()

        for k in range(n):
            session.declare_subscriber(_key(k, "cmd"), lambda smp, k=k: on_echo(smp, k))
        own_dir = tempfile.mkdtemp(prefix="fanout-own-")
        own_files = [str(Path(own_dir) / f"echo{k}.json") for k in range(n)]
        _start_echoes(procs, ep, echo_cpus, low_latency, work_us, timeout_s, own_files, tokens)
        deadline = time.monotonic() + timeout_s
        for p in pubs:
            if not wait_for_matching(p, timeout=max(0.1, deadline - time.monotonic())):
                raise TimeoutError("an echo process did not subscribe in time")
        time.sleep(0.3)  # every echo's own publisher matched before it subscribed
        paced = {}
        if rate_hz:
            paced = _paced(total, warmup, 1.0 / rate_hz, lock, st, done, start_cycle, lat_ns,
                           plant_s)
        else:
            with lock:
                start_cycle()
            if not done.wait(max(0.0, deadline - time.monotonic())):
                raise TimeoutError(f"fan-out: {st['c']}/{total} cycles in {timeout_s:g} s")
        session.put(STOP_KEY, b"stop")
        for p in procs:
            p.wait(timeout=10)
    finally:
        for p in procs:
            if p.poll() is None:
                os.kill(p.pid, signal.SIGKILL)
                p.wait(timeout=5)
        session.close()
        os.sched_setaffinity(0, saved)
    us = sorted(x / 1000.0 for x in lat_ns[warmup:])
    own = _echo_own_times(own_dir, own_files, warmup)
    return {"n": n, "p50_us": percentile(us, 50), "p99_us": percentile(us, 99),
            "max_us": us[-1], "cycles": cycles, "spread": spread,
            "low_latency": low_latency, "work_us": work_us, "rate_hz": rate_hz,
            "plant_us": plant_us, "protocol": protocol, **paced, **own}


def _start_echoes(procs: list[subprocess.Popen], ep: str, echo_cpus: list, low_latency: bool,
                  work_us: float, timeout_s: float, own_files: list[str],
                  tokens: list[bytes]) -> None:
    """One echo process per joint (``--echo``) into ``procs`` (each as it starts), pinned to
    its CPUs if any; with ``tokens`` (``--protocol``) each signs its commands with its own."""
    for k, own_file in enumerate(own_files):
        cpu = echo_cpus[k]
        procs.append(subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--echo", ep, str(k),
             "1" if low_latency else "0", str(work_us), str(timeout_s), own_file,
             tokens[k].hex() if tokens else ""],
            cwd=REPO,
            preexec_fn=(lambda cpu=cpu: os.sched_setaffinity(0, cpu)) if cpu else None))


def _echo_own_times(own_dir: str, own_files: list[str], warmup: int) -> dict:
    """The echoes' own times (state in -> command put, read from their files, which are
    removed): p50 and p99 [us], or nothing if none was written."""
    own_us: list[float] = []
    for f in own_files:
        with contextlib.suppress(OSError, ValueError):
            own_us += [x / 1000.0 for x in json.loads(Path(f).read_text())[warmup:]]
            os.unlink(f)
    with contextlib.suppress(OSError):
        os.rmdir(own_dir)
    own_us.sort()
    return ({"echo_own_p50_us": percentile(own_us, 50), "echo_own_p99_us": percentile(own_us, 99)}
            if own_us else {})


def _paced(total, warmup, Tc, lock, st, done, start_cycle, lat_ns, plant_s=0.0) -> dict:
    """The wall-clock loop of ``rate_hz`` (the plant's real-time rule, module doc); with
    ``plant_s``, this thread spins that long once a cycle has closed (where the plant records
    and integrates it)."""
    window = 0.8 * Tc
    misses = overruns = 0
    t_start = time.perf_counter()
    for c in range(total):
        with lock:
            st["c"] = c
            done.clear()
            start_cycle()
        end = t_start + c * Tc + window
        if not done.wait(max(end - time.perf_counter(), 0.0)):
            with lock:
                st["c"] = -1  # close the cycle: its late echoes are ignored
            lat_ns[c] = int(window * 1e9)
            misses += c >= warmup
        if plant_s:  # the plant's step, after the close
            end = time.perf_counter() + plant_s
            while time.perf_counter() < end:
                pass
        late = time.perf_counter() - (t_start + (c + 1) * Tc)
        if late > 0.5 * window:
            overruns += c >= warmup
            t_start = time.perf_counter() - (c + 1) * Tc
        elif late < 0:
            time.sleep(-late)
    return {"deadline_misses": misses, "overruns": overruns}


def row(label: str, r: dict, base_us: float | None = None) -> str:
    """One printed line: p50, p99 and (given a base) the ratio of p50 to it."""
    ratio = f"  p50/RTT {r['p50_us'] / base_us:5.2f}" if base_us else ""
    return f"{label:46} p50 {r['p50_us']:7.0f}  p99 {r['p99_us']:7.0f} us{ratio}"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--echo"]:
        ep, k, ll, work, timeout = argv[1:6]
        return _echo_main(ep, int(k), ll == "1", float(work), float(timeout),
                          argv[6] if len(argv) > 6 else "", argv[7] if len(argv) > 7 else "")
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, action="append", help="echo processes (repeatable)")
    ap.add_argument("--cycles", type=int, default=3000)
    ap.add_argument("--spread", action="store_true")
    ap.add_argument("--low-latency", action="store_true")
    ap.add_argument("--work-us", type=float, default=0.0)
    ap.add_argument("--plant-us", type=float, default=0.0,
                    help="the plant's busy step between cycles [us] (lockstep)")
    ap.add_argument("--cpu-dma-latency", type=int, default=None, metavar="US",
                    help="hold this CPU wake-up latency bound [us] (0: idle CPUs poll)")
    ap.add_argument("--protocol", action="store_true",
                    help="APAC-bus's own state and command messages, token attached, checked")
    ap.add_argument("--rate", type=float, default=None,
                    help="pace at this rate [Hz] (real-time rule) and count deadline misses")
    ap.add_argument("--json", type=Path, metavar="PATH", help="also write the rows as JSON")
    args = ap.parse_args(argv)
    base = None
    rows = []
    for n in args.n or [1, 2, 6]:
        r = measure_fanout(n, args.cycles, spread=args.spread, low_latency=args.low_latency,
                           work_us=args.work_us, rate_hz=args.rate, plant_us=args.plant_us,
                           cpu_dma_latency_us=args.cpu_dma_latency, protocol=args.protocol)
        if n == 1:
            base = r["p50_us"]
        text = row(f"fan-out to {n} echo process(es)", r, base)
        if "echo_own_p50_us" in r:
            text += (f"  echo's own time (callback -> put returned) p50 "
                     f"{r['echo_own_p50_us']:.1f} p99 {r['echo_own_p99_us']:.1f} us")
        if args.rate:
            text += (f"  at {args.rate:g} Hz: {r['deadline_misses']} deadline misses of "
                     f"{args.cycles} ({100 * r['deadline_misses'] / args.cycles:.2f} %), "
                     f"{r['overruns']} overruns")
        print(text, flush=True)
        rows.append(r)
    if args.json:
        args.json.write_text(json.dumps({"rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
