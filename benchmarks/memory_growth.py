"""Memory over a long run: the resident set (RSS) of every process of one
``apac run configs/two_link.toml --duration 600`` over Zenoh in lockstep (4 kHz; a lockstep
run never falls behind, whatever the host's load), read from ``/proc/<pid>/status`` at 10 s
and at 60 s of wall time after the run's first cycle, and the growth per cycle between the
two; then the run is stopped (SIGINT: ``interrupted``).

A process whose per-cycle records are capped stays flat (an agent's work times: the first
8192 cycles); the plant streams its telemetry rows to the MCAP and keeps only their running
statistics for the verdict, and its bus figures (latencies and step times) in fixed memory:
the first 65536 samples exact and a log-bucket histogram (``plant_sim/cycle_times.py``).

``--json PATH`` also writes the rows there as JSON.

    python benchmarks/memory_growth.py [--duration 600] [--at 10 60] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def rss_kib(pid: int) -> int | None:
    """VmRSS of ``pid`` in KiB (None: gone)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def _wait(predicate, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise SystemExit("the run did not start")
        time.sleep(0.05)


def measure(duration: float, at: list[float], tmp: Path) -> dict:
    out = tmp / "run"
    cmd = [sys.executable, "-m", "apac.cli", "run", str(ROOT / "configs" / "two_link.toml"),
           "--duration", str(duration), "--out", str(out), "--no-plots", "--no-progress"]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                         text=True)
    try:
        _wait(lambda: (out / "telemetry.mcap").exists(), 120)  # the first cycle
        t0 = time.monotonic()
        pids = dict(json.loads((out / "processes.json").read_text()), supervisor=p.pid)
        samples: dict[str, dict[str, int | None]] = {name: {} for name in pids}
        for t in at:
            time.sleep(max(0.0, t0 + t - time.monotonic()))
            for name, pid in pids.items():
                samples[name][f"{t:g}"] = rss_kib(pid)
        elapsed = time.monotonic() - t0
        p.send_signal(signal.SIGINT)  # the supervisor stops its children and writes metrics
        p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    m = json.loads((out / "metrics.json").read_text())
    cycles_per_s = (m.get("cycles") or 0) / elapsed  # (the cycles of the interrupted run)
    rows = []
    for name, got in samples.items():
        a, b = got.get(f"{at[0]:g}"), got.get(f"{at[-1]:g}")
        per_cycle = (None if a is None or b is None or not cycles_per_s
                     else (b - a) * 1024 / ((at[-1] - at[0]) * cycles_per_s))
        rows.append({"process": name, "rss_kib": got, "bytes_per_cycle": per_cycle})
    return {"rows": rows, "outcome": m.get("outcome"), "cycles": m.get("cycles"),
            "cycles_per_s": cycles_per_s, "at_s": at, "exit": p.returncode}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=600.0,
                    help="simulated seconds (more than the wall time measured)")
    ap.add_argument("--at", type=float, nargs="+", default=[10.0, 60.0],
                    help="seconds after the first cycle at which RSS is read")
    ap.add_argument("--json", type=Path, metavar="PATH", help="also write the rows as JSON")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        r = measure(args.duration, args.at, Path(tmp))
    r["load_average"] = os.getloadavg()
    heads = " ".join(f"{'RSS@' + format(t, 'g') + 's [MiB]':>16}" for t in args.at)
    print(f"{'process':14} {heads} {'bytes/cycle':>12}   (run: {r['outcome']}, "
          f"{r['cycles']} cycles, {r['cycles_per_s']:.0f} a second)")
    for row in r["rows"]:
        vals = " ".join(f"{'-' if v is None else format(v / 1024, '.1f'):>16}"
                        for v in row["rss_kib"].values())
        pc = row["bytes_per_cycle"]
        print(f"{row['process']:14} {vals} {'-' if pc is None else format(pc, '.1f'):>12}")
    if args.json:
        args.json.write_text(json.dumps(r, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
