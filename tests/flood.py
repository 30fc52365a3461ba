"""A bounded flood of raw TCP connections to a Zenoh listener, as an attacker without
credentials would send::

    python -m tests.flood PORT CONNECTIONS SECONDS [--period S] [--bytes N] [--rate R] [--idle]

It keeps ``CONNECTIONS`` connections open to ``127.0.0.1:PORT`` and every ``--period`` (default
0.02 s) writes ``--bytes`` (default 64) of junk on every other one; the others stay silent (a
handshake that never comes). A connection that the listener closes is opened again, at most
``--rate`` new connections a second after the first ``CONNECTIONS`` (0, the default: as fast
as the listener closes them). ``--idle`` runs the flooder at Linux's ``SCHED_IDLE`` (it gets
the CPU no other task wants): on the test host it then stands in for a remote attacker, whose
own CPU and the sending half of whose network stack are not the plant's host's. It prints how
many connections it opened and how many junk writes went out, one line of JSON, at the end
of ``SECONDS`` or at a SIGTERM, whichever comes first (a caller stops it once its run ended)."""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import time


def flood(port: int, connections: int, seconds: float, period_s: float = 0.02,
          size: int = 64, rate: float = 0.0, stop: list[bool] | None = None) -> dict[str, int]:
    """Run the flood (until ``seconds`` have passed or ``stop[0]`` is true); returns
    ``{"opened": ..., "writes": ..., "refused": ...}``."""
    socks: list[socket.socket | None] = [None] * connections
    opened = writes = refused = 0
    t0 = time.monotonic()
    end = t0 + seconds
    junk = os.urandom(size)
    stop = stop if stop is not None else [False]
    while time.monotonic() < end and not stop[0]:
        for i in range(connections):
            s = socks[i]
            if s is None:
                if rate > 0 and opened - connections >= rate * (time.monotonic() - t0):
                    continue  # the reconnect budget of a rate-bounded attacker is spent
                s = socket.socket()
                s.setblocking(False)
                try:
                    s.connect_ex(("127.0.0.1", port))
                except OSError:
                    refused += 1
                    s.close()
                    continue
                socks[i] = s
                opened += 1
            elif i % 2 == 0:
                try:
                    s.send(junk)
                    writes += 1
                except BlockingIOError:
                    pass
                except OSError:  # closed by the listener: open it again next time
                    s.close()
                    socks[i] = None
        time.sleep(period_s)
    for s in socks:
        if s is not None:
            s.close()
    return {"opened": opened, "writes": writes, "refused": refused}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("port", type=int)
    ap.add_argument("connections", type=int)
    ap.add_argument("seconds", type=float)
    ap.add_argument("--period", type=float, default=0.02, help="between junk writes [s]")
    ap.add_argument("--bytes", type=int, default=64, help="junk per write")
    ap.add_argument("--rate", type=float, default=0.0,
                    help="new connections a second after the first ones (0: unbounded)")
    ap.add_argument("--idle", action="store_true", help="run at SCHED_IDLE (Linux)")
    args = ap.parse_args(argv)
    if args.idle and hasattr(os, "SCHED_IDLE"):
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    stop = [False]
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__(0, True))
    print(json.dumps(flood(args.port, args.connections, args.seconds, args.period, args.bytes,
                           args.rate, stop)), flush=True)


if __name__ == "__main__":
    main()
