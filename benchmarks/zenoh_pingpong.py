"""Raw Zenoh ping-pong round trip between two OS processes on loopback.

The calling process (*ping*) listens on ``tcp/127.0.0.1:<free port>`` in peer mode and
spawns a *pong* process that connects to it (multicast scouting off). Ping publishes a
64-byte msgpack payload on ``apac/bench/ping``; pong echoes it on ``apac/bench/pong``;
ping measures the time from its ``put`` to the echo's arrival, ``n`` times after a
warm-up, one message in flight.

Usage::

    python benchmarks/zenoh_pingpong.py              # recommended options, N=5000
    python benchmarks/zenoh_pingpong.py --compare    # one row per latency option
    python benchmarks/zenoh_pingpong.py --n 20000 --handler fifo --no-express

From Python (e.g. a later end-to-end benchmark)::

    from benchmarks.zenoh_pingpong import measure_round_trip
    stats = measure_round_trip(5000)      # {"p50_us": ..., "p99_us": ..., "max_us": ...}
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import msgpack
import zenoh

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(REPO))

from bus.zenoh.session import (  # noqa: E402
    endpoint,
    free_tcp_port,
    wait_for_matching,
    zenoh_config,
)

PING_KEY = "apac/bench/ping"
PONG_KEY = "apac/bench/pong"
PAYLOAD_SIZE = 64
STOP = b"stop"

HANDLERS = ("callback", "callback_direct", "fifo", "ring", "poll")
"""Receive handlers: a Python callback run in a Zenoh-managed Python thread
(``callback``), the same on the Zenoh network thread (``callback_direct``, i.e.
``handlers.Callback(f, indirect=False)``, unstable API), the default FIFO channel with a
blocking ``recv`` (``fifo``), a ``RingChannel`` (``ring``), and the FIFO channel
busy-polled with ``try_recv`` (``poll``, burns a core)."""

DEFAULT_OPTIONS = {
    "declared_publisher": True,  # declare_publisher once vs session.put each time
    "express": True,  # do not wait to batch the message with others
    "congestion_control": "block",  # never drop (lockstep needs every message)
    "priority": "real_time",
    "handler": "callback",
    "lowlatency": False,  # transport/unicast/lowlatency (+ qos off), both sides
    "batching": True,  # transport/link/tx/queue/batching/enabled
}
"""The options :func:`measure_round_trip` uses unless told otherwise."""

COMPARISONS = [
    ("Zenoh defaults: session.put, FIFO recv", {
        "declared_publisher": False, "express": False, "congestion_control": "drop",
        "priority": "data", "handler": "fifo"}),
    ("+ declared publishers", {
        "express": False, "congestion_control": "drop", "priority": "data", "handler": "fifo"}),
    ("+ express=True", {"congestion_control": "drop", "priority": "data", "handler": "fifo"}),
    ("+ congestion BLOCK, priority REAL_TIME", {"handler": "fifo"}),
    ("+ callback handler (recommended)", {}),
    ("  callback on the network thread", {"handler": "callback_direct"}),
    ("  ring channel recv", {"handler": "ring"}),
    ("  busy-poll try_recv (starves Zenoh)", {"handler": "poll"}),
    ("  batching disabled in config", {"batching": False}),
    ("  transport lowlatency (qos off)", {"lowlatency": True}),
    ("  express=False with callback", {"express": False}),
]  # fmt: skip
"""(label, overrides of :data:`DEFAULT_OPTIONS`) rows of ``--compare``."""


def _payloads(count: int) -> list[bytes]:
    out = []
    for seq in range(count):
        base = msgpack.packb({"v": 1, "seq": seq, "pad": b""})
        out.append(msgpack.packb({"v": 1, "seq": seq, "pad": b"\0" * (PAYLOAD_SIZE - len(base))}))
    assert all(len(p) == PAYLOAD_SIZE for p in out)
    return out


def _config(options: dict, **endpoints) -> zenoh.Config:
    config = zenoh_config("peer", **endpoints, low_latency=options["lowlatency"])
    if not options["batching"]:
        config.insert_json5("transport/link/tx/queue/batching/enabled", "false")
    return config


def _put_function(session: zenoh.Session, key: str, options: dict):
    # zenoh's enums are Rust classes, not Python Enums: no CongestionControl["BLOCK"].
    congestion = getattr(zenoh.CongestionControl, options["congestion_control"].upper())
    qos = {
        "express": options["express"],
        "congestion_control": congestion,
        "priority": getattr(zenoh.Priority, options["priority"].upper()),
    }
    if options["declared_publisher"]:
        return session.declare_publisher(key, **qos).put
    return lambda payload: session.put(key, payload, **qos)


def _pong_main(ep: str, options: dict, deadline_s: float, cpu: int | None) -> int:
    """Echo every ping until a ``stop`` payload, the deadline, or the parent's death."""
    if cpu is not None:  # before zenoh.open: Zenoh's runtime threads inherit it
        os.sched_setaffinity(0, {cpu})
    parent = os.getppid()
    done = threading.Event()
    with zenoh.open(_config(options, connect=[ep])) as session:
        # Wait until our pong publisher sees ping's subscriber before declaring our
        # subscriber: once ping sees it (wait_for_matching), the loop is ready.
        probe = session.declare_publisher(PONG_KEY)
        if not wait_for_matching(probe, timeout=deadline_s):
            return 4
        put = _put_function(session, PONG_KEY, options)
        handler = options["handler"]

        def echo(sample: zenoh.Sample) -> None:
            payload = sample.payload
            if len(payload) == len(STOP):
                done.set()
            else:
                put(payload)

        if handler in ("callback", "callback_direct"):
            cb = echo if handler == "callback" else zenoh.handlers.Callback(echo, indirect=False)
            session.declare_subscriber(PING_KEY, cb)
        else:
            channel = zenoh.handlers.RingChannel(16) if handler == "ring" else None
            sub = session.declare_subscriber(PING_KEY, channel)

            def loop() -> None:
                while not done.is_set():
                    if handler == "poll":
                        sample = sub.try_recv()
                        if sample is None:
                            continue
                    else:
                        sample = sub.recv()
                    echo(sample)

            threading.Thread(target=loop, daemon=True).start()
        end = time.monotonic() + deadline_s
        while not done.wait(0.05):
            if time.monotonic() > end or os.getppid() != parent:
                return 3
    return 0


def percentile(sorted_values: list[float], q: float) -> float:
    """Nearest-rank percentile ``q`` (0-100) of an ascending list."""
    rank = max(1, math.ceil(q / 100.0 * len(sorted_values)))
    return sorted_values[rank - 1]


def measure_round_trip(
    n: int = 5000,
    warmup: int = 500,
    timeout_s: float = 60.0,
    pin: tuple[int | None, int | None] | None = None,
    **options,
) -> dict:
    """Measure the Zenoh round trip ping -> pong -> ping between two processes.

    Parameters
    ----------
    n : int, optional
        Number of measured round trips.
    warmup : int, optional
        Round trips done first and discarded (connection, allocations, caches).
    timeout_s : float, optional
        Bound on the whole measurement; the pong process is killed by PID after it.
    pin : (int or None, int or None), optional
        CPUs for (ping, pong). The pong process pins itself before opening Zenoh. The
        ping CPU is applied to the calling thread for the duration of the call (and
        restored); Zenoh's runtime threads are created at the process' first session
        and keep the affinity they had then, so pin ping at the start of the program
        (as ``main`` does) for it to cover them.
    **options
        Overrides of :data:`DEFAULT_OPTIONS`: ``declared_publisher`` (bool),
        ``express`` (bool), ``congestion_control`` ("drop" | "block"), ``priority``
        (a ``zenoh.Priority`` name, e.g. "real_time" | "data"), ``handler`` (one of
        :data:`HANDLERS`), ``lowlatency`` (bool), ``batching`` (bool).

    Returns
    -------
    dict
        ``n``, ``p50_us``, ``p99_us``, ``max_us``, ``mean_us``, ``min_us`` (floats, in
        microseconds), ``options`` (the options used) and ``pin``.

    Raises
    ------
    TimeoutError
        If the round trips do not complete within ``timeout_s``.
    RuntimeError
        If the pong process fails.
    """
    unknown = set(options) - set(DEFAULT_OPTIONS)
    if unknown:
        raise TypeError(f"unknown option(s) {sorted(unknown)}; allowed {sorted(DEFAULT_OPTIONS)}")
    opts = {**DEFAULT_OPTIONS, **options}
    if opts["handler"] not in HANDLERS:
        raise ValueError(f"handler: got {opts['handler']!r}, allowed {' | '.join(HANDLERS)}")
    ping_cpu, pong_cpu = pin if pin is not None else (None, None)
    saved_affinity = os.sched_getaffinity(0)
    if ping_cpu is not None:
        os.sched_setaffinity(0, {ping_cpu})
    try:
        result = _measure(n, warmup, timeout_s, pong_cpu, opts)
    finally:
        os.sched_setaffinity(0, saved_affinity)
    result["pin"] = (ping_cpu, pong_cpu)
    return result


def _measure(n: int, warmup: int, timeout_s: float, pong_cpu: int | None, opts: dict) -> dict:
    total = warmup + n
    deadline = time.monotonic() + timeout_s
    session, ep = _open_ping(opts)  # ping listens (with opts' transport settings), pong connects
    proc = subprocess.Popen(
        [sys.executable, str(Path(__file__).resolve()), "--pong", ep, json.dumps(opts),
         str(timeout_s), "" if pong_cpu is None else str(pong_cpu)],
        cwd=REPO,
        stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        trips = _RoundTrips(session, opts, _payloads(total), deadline, timeout_s)
        trips.run()
        if trips.bad:
            raise RuntimeError(f"{trips.bad} echoes differ from their ping")
        rc = proc.wait(timeout=max(1.0, deadline - time.monotonic()))
        if rc != 0:
            raise RuntimeError(f"pong exited with {rc}: {proc.stderr.read().decode()[-500:]}")
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=5)
        proc.stderr.close()
        session.close()

    us = sorted(x / 1000.0 for x in trips.rtt_ns[warmup:])
    return {
        "n": n,
        "p50_us": percentile(us, 50),
        "p99_us": percentile(us, 99),
        "max_us": us[-1],
        "mean_us": sum(us) / len(us),
        "min_us": us[0],
        "options": opts,
    }


def _open_ping(opts: dict) -> tuple[zenoh.Session, str]:
    """The ping session listening on a free loopback port, and its endpoint (retried if
    another process takes the port first)."""
    for attempt in range(5):
        ep = endpoint(free_tcp_port())
        try:
            return zenoh.open(_config(opts, listen=[ep])), ep
        except zenoh.ZError:
            if attempt == 4:
                raise
    raise AssertionError("unreachable")


class _RoundTrips:
    """The ping side's round trips with one of :data:`HANDLERS`: each time into
    :attr:`rtt_ns`, the echoes that differ from their ping counted in :attr:`bad`."""

    def __init__(self, session: zenoh.Session, opts: dict, payloads: list[bytes],
                 deadline: float, timeout_s: float) -> None:
        self.session, self.opts, self.payloads = session, opts, payloads
        self.deadline, self.timeout_s = deadline, timeout_s
        self.total = len(payloads)
        self.rtt_ns = [0] * self.total
        self.i = self.t0 = self.bad = 0
        self.done = threading.Event()
        self.clock = time.perf_counter_ns
        self.put: Any = None

    def run(self) -> None:
        """Subscribe to the pongs, wait for the pong process, do the round trips, then send
        STOP."""
        handler = self.opts["handler"]
        callback = handler in ("callback", "callback_direct")
        sub = None
        if callback:
            on_pong: Any = self.on_pong
            if handler == "callback_direct":
                on_pong = zenoh.handlers.Callback(on_pong, indirect=False)
            self.session.declare_subscriber(PONG_KEY, on_pong)
        else:
            channel = zenoh.handlers.RingChannel(16) if handler == "ring" else None
            sub = self.session.declare_subscriber(PONG_KEY, channel)
        self.put = _put_function(self.session, PING_KEY, self.opts)
        probe = self.session.declare_publisher(PING_KEY)
        if not wait_for_matching(probe, timeout=max(0.1, self.deadline - time.monotonic())):
            raise TimeoutError("pong process did not subscribe in time")
        if sub is None:
            self.t0 = self.clock()
            self.put(self.payloads[0])
            if not self.done.wait(max(0.0, self.deadline - time.monotonic())):
                raise TimeoutError(f"ping-pong: {self.i}/{self.total} round trips in "
                                   f"{self.timeout_s} s")
        else:
            self.run_receiving(sub)
        self.put(STOP)

    def on_pong(self, sample: zenoh.Sample) -> None:
        """A callback handler's pong: its time, then the next ping."""
        t1 = self.clock()
        i = self.i
        self.rtt_ns[i] = t1 - self.t0
        if sample.payload.to_bytes() != self.payloads[i]:
            self.bad += 1
        i += 1
        self.i = i
        if i >= self.total:
            self.done.set()
            return
        self.t0 = self.clock()
        self.put(self.payloads[i])

    def run_receiving(self, sub: Any) -> None:
        """The round trips of a receiving handler (``poll``, ``fifo``, ``ring``), bounded by
        a watchdog that undeclares the subscriber at the deadline."""
        watchdog = threading.Timer(max(0.0, self.deadline - time.monotonic()), sub.undeclare)
        watchdog.daemon = True
        watchdog.start()
        clock, put, payloads, rtt_ns = self.clock, self.put, self.payloads, self.rtt_ns
        polling = self.opts["handler"] == "poll"
        try:
            for i in range(self.total):
                t0 = clock()
                put(payloads[i])
                sample = self.poll(sub, i) if polling else sub.recv()
                rtt_ns[i] = clock() - t0
                if sample.payload.to_bytes() != payloads[i]:
                    self.bad += 1
                self.i = i + 1
        except zenoh.ZError as e:
            raise TimeoutError(f"ping-pong: {self.i}/{self.total} round trips ({e})") from None
        finally:
            watchdog.cancel()

    def poll(self, sub: Any, i: int) -> zenoh.Sample:
        """Busy-poll ``sub`` for the pong of round trip ``i``."""
        sample = None
        while sample is None:
            sample = sub.try_recv()
            if time.monotonic() > self.deadline:
                raise TimeoutError(f"ping-pong: {i}/{self.total} round trips")
        return sample


def _row(label: str, r: dict) -> str:
    return (
        f"{label:<42} p50 {r['p50_us']:7.1f}  p99 {r['p99_us']:7.1f}  "
        f"max {r['max_us']:8.1f}  mean {r['mean_us']:7.1f} us"
    )


def _cpu(text: str) -> int | None:
    return int(text) if text.strip() else None


def main(argv: list[str] | None = None) -> int:
    """Command line: print p50/p99/max of the round trip in microseconds."""
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--pong"]:
        return _pong_main(argv[1], json.loads(argv[2]), float(argv[3]), _cpu(argv[4]))
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=5000, help="measured round trips (default 5000)")
    p.add_argument("--warmup", type=int, default=500)
    p.add_argument("--compare", action="store_true", help="one row per latency option")
    p.add_argument("--handler", choices=HANDLERS, default=DEFAULT_OPTIONS["handler"])
    p.add_argument("--no-express", action="store_true")
    p.add_argument("--json", action="store_true", help="print the result dict(s) as JSON")
    p.add_argument(
        "--pin",
        metavar="PING,PONG",
        help="CPUs of the ping and pong processes, e.g. 0,0 (same core) or 0,1",
    )
    args = p.parse_args(argv)
    pin = None
    if args.pin:
        ping_cpu, pong_cpu = (_cpu(x) for x in args.pin.split(","))
        pin = (None, pong_cpu)
        if ping_cpu is not None:  # now, before the first session creates Zenoh's threads
            os.sched_setaffinity(0, {ping_cpu})
            pin = (ping_cpu, pong_cpu)
    if args.compare:
        results = []
        for label, overrides in COMPARISONS:
            r = measure_round_trip(args.n, args.warmup, pin=pin, **overrides)
            results.append({"label": label, **r})
            if not args.json:
                print(_row(label, r), flush=True)
        if args.json:
            print(json.dumps(results, indent=1))
        return 0
    r = measure_round_trip(
        args.n, args.warmup, pin=pin, handler=args.handler, express=not args.no_express
    )
    print(json.dumps(r, indent=1) if args.json else _row(f"round trip, N={args.n}", r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
