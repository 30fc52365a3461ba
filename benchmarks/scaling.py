"""How the cost grows with the number of joints: N-link chains, in process and over Zenoh.

For each N (default 2, 6, 12, 24) it generates the chain of ``apac.chain`` (URDF + config),
runs it in process (real-time factor by ``wall_s``) and in lockstep over Zenoh with one agent
process per joint (cycle latency p50 / p99), checks that the two runs agree to the last bit,
and fits a line to each: the cost per added agent of a lockstep cycle (us) and per added joint
of an in-process cycle (us). From the fit it states the largest chain whose lockstep cycle
fits a 1 kHz real-time deadline window (0.8 ms) on this host.

    python benchmarks/scaling.py [--n 2 6 12 24] [--duration 0.3] [--inproc-duration 1]
                                 [--cpu-dma-latency 0]

``--cpu-dma-latency US`` runs the chains with ``transport.cpu_dma_latency_us = US`` (0: idle
CPUs poll instead of halting; it needs write access to ``/dev/cpu_dma_latency``). ``--json
PATH`` also writes the rows and the fit there as JSON.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from lockstep_latency import config_copy  # noqa: E402

from apac.chain import write_chain  # noqa: E402


def run(config: Path, transport: str, duration: float, out: Path) -> dict:
    """``apac run`` of ``config``; returns its metrics."""
    cmd = [sys.executable, "-m", "apac.cli", "run", str(config), "--transport", transport,
           "--duration", str(duration), "--out", str(out), "--no-plots", "--no-progress"]
    subprocess.run(cmd, check=True, timeout=1800, stdout=subprocess.DEVNULL)
    return json.loads((out / "metrics.json").read_text())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, nargs="+", default=[2, 6, 12, 24], help="chain sizes")
    ap.add_argument("--duration", type=float, default=0.3,
                    help="simulated seconds of each Zenoh run (1 kHz: 300 cycles)")
    ap.add_argument("--inproc-duration", type=float, default=1.0,
                    help="simulated seconds of each in-process run")
    ap.add_argument("--deadline-ms", type=float, default=0.8,
                    help="the real-time window the fit is compared with (0.8 of 1 ms)")
    ap.add_argument("--cpu-dma-latency", type=int, default=None, metavar="US",
                    help="hold this CPU wake-up bound [us] in the runs (0: idle CPUs poll)")
    ap.add_argument("--json", type=Path, metavar="PATH", help="also write the rows as JSON")
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        for n in args.n:
            cfg = write_chain(n, t / f"c{n}")
            if args.cpu_dma_latency is not None:
                cfg = config_copy(cfg, cfg.parent, "wake",
                                  {"cpu_dma_latency_us": str(args.cpu_dma_latency)})
            print(f"chain of {n} joints ...", flush=True)
            inproc = run(cfg, "inproc", args.inproc_duration, t / f"i{n}")
            zen = run(cfg, "zenoh", args.duration, t / f"z{n}")
            ref = run(cfg, "inproc", args.duration, t / f"r{n}")
            equal = (zen["rms_error_rad"] == ref["rms_error_rad"]
                     and zen["max_error_rad"] == ref["max_error_rad"])
            lat = zen["cycle_latency_us"]
            per_cycle_us = 1e6 * inproc["wall_s"] / inproc["cycles"]
            rows.append((n, lat["p50"], lat["p99"], inproc["real_time_factor"], per_cycle_us,
                         equal))
    print()
    print(f"{'joints':>6} {'lockstep p50 us':>16} {'p99 us':>8} {'inproc RTF':>11} "
          f"{'inproc us/cycle':>16} {'zenoh == inproc':>16}")
    for n, p50, p99, rtf, us, eq in rows:
        print(f"{n:>6} {p50:>16.0f} {p99:>8.0f} {rtf:>10.2f}x {us:>16.1f} {str(eq):>16}")
    ns = np.array([r[0] for r in rows], dtype=float)
    result: dict = {"duration_s": args.duration, "inproc_duration_s": args.inproc_duration,
                    "cpu_dma_latency_us": args.cpu_dma_latency, "deadline_ms": args.deadline_ms,
                    "rows": [{"joints": n, "lockstep_p50_us": p50, "lockstep_p99_us": p99,
                              "inproc_rtf": rtf, "inproc_us_per_cycle": us,
                              "zenoh_equals_inproc": eq} for n, p50, p99, rtf, us, eq in rows]}
    if len(ns) >= 2:
        a_lat, b_lat = np.polyfit(ns, [r[1] for r in rows], 1)
        a_cyc, b_cyc = np.polyfit(ns, [r[4] for r in rows], 1)
        print(f"\nfit: lockstep cycle p50 = {b_lat:.0f} us + {a_lat:.1f} us per agent; "
              f"in-process cycle = {b_cyc:.1f} us + {a_cyc:.2f} us per joint")
        n_max = int((1e3 * args.deadline_ms - b_lat) // a_lat) if a_lat > 0 else None
        print(f"largest chain whose lockstep p50 fits a {args.deadline_ms:g} ms window on this "
              f"host (one host, Zenoh peers): {n_max} joints")
        result["fit"] = {"lockstep_intercept_us": b_lat, "lockstep_per_agent_us": a_lat,
                         "inproc_intercept_us": b_cyc, "inproc_per_joint_us": a_cyc,
                         "largest_chain_in_window": n_max}
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    return 0 if all(r[5] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
