"""A bounded flood of raw TCP connections to a Zenoh listener, as an attacker without
credentials would send: ``python -m tests.flood PORT CONNECTIONS SECONDS [PERIOD_S BYTES]``.

It keeps ``CONNECTIONS`` connections open to ``127.0.0.1:PORT`` (one that the listener closes
is opened again), and every ``PERIOD_S`` (default 0.02 s) writes ``BYTES`` (default 64) of
junk on every other one; the others stay silent (a handshake that never comes). It prints
how many connections it opened and how many junk writes went out, one line of JSON."""

from __future__ import annotations

import json
import os
import socket
import sys
import time


def flood(port: int, connections: int, seconds: float, period_s: float = 0.02,
          size: int = 64) -> dict[str, int]:
    """Run the flood; returns ``{"opened": ..., "writes": ..., "refused": ...}``."""
    socks: list[socket.socket | None] = [None] * connections
    opened = writes = refused = 0
    end = time.monotonic() + seconds
    junk = os.urandom(size)
    while time.monotonic() < end:
        for i in range(connections):
            s = socks[i]
            if s is None:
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


if __name__ == "__main__":
    port, n, secs = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
    extra = [float(sys.argv[4]), int(sys.argv[5])] if len(sys.argv) > 5 else []
    print(json.dumps(flood(port, n, secs, *extra)), flush=True)
