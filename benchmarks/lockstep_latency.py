"""Lockstep cycle latency over Zenoh against the raw Zenoh round trip, in one run.

Measures, on this machine:

1. the raw Zenoh ping-pong round trip between two processes (``benchmarks/zenoh_pingpong.py``);
2. the floor of a lockstep cycle: the same fan-out to 2 and 6 echo processes that do no work
   (``benchmarks/zenoh_fanout.py``), unpinned and pinned over the CPUs with Zenoh's low-latency
   transport (the best layout found);
3. the lockstep cycle latency (plant publishes every joint's state -> every agent's command is
   in) of ``apac run --transport zenoh`` with 2 agents (two-link) and 6 agents (biped);

and prints p50 / p99 of each with its ratio to the round trip.

    python benchmarks/lockstep_latency.py [--duration 2] [--round-trips 5000]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from zenoh_fanout import measure_fanout  # noqa: E402
from zenoh_pingpong import measure_round_trip  # noqa: E402


def low_latency_copy(config: Path, tmp: Path) -> Path:
    """The same config with ``[transport.zenoh] low_latency = true`` (URDFs copied along)."""
    for urdf in config.parent.glob("*.urdf"):
        (tmp / urdf.name).write_text(urdf.read_text())
    p = tmp / (config.stem + "_lowlatency.toml")
    p.write_text(config.read_text() + "\n[transport.zenoh]\nlow_latency = true\n")
    return p


def lockstep(config: Path, duration: float, out: Path) -> dict:
    cmd = [sys.executable, "-m", "apac.cli", "run", str(config), "--transport", "zenoh",
           "--duration", str(duration), "--out", str(out), "--no-plots", "--no-progress"]
    subprocess.run(cmd, check=True, timeout=600, stdout=subprocess.DEVNULL)
    return json.loads((out / "metrics.json").read_text())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=2.0, help="simulated seconds per run")
    ap.add_argument("--round-trips", type=int, default=5000)
    args = ap.parse_args(argv)
    print("raw Zenoh round trip ...", flush=True)
    rt = measure_round_trip(args.round_trips)
    rt_ll = measure_round_trip(args.round_trips, lowlatency=True)
    base = rt["p50_us"]
    print(f"{'what':40} {'p50 us':>8} {'p99 us':>8} {'p50/RTT':>8} {'p99/RTT':>8}")
    for label, r in (("raw round trip (2 processes)", rt),
                     ("raw round trip, low_latency", rt_ll)):
        print(f"{label:40} {r['p50_us']:8.0f} {r['p99_us']:8.0f} {r['p50_us'] / base:8.2f} "
              f"{r['p99_us'] / base:8.2f}", flush=True)
    for n in (2, 6):
        for label, kw in ((f"floor: fan-out to {n} echoes, no work", {}),
                          (f"floor: {n} echoes, pinned + low_latency",
                           {"spread": True, "low_latency": True})):
            r = measure_fanout(n, 3000, **kw)
            print(f"{label:40} {r['p50_us']:8.0f} {r['p99_us']:8.0f} "
                  f"{r['p50_us'] / base:8.2f} {r['p99_us'] / base:8.2f}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        two, biped = ROOT / "configs" / "two_link.toml", ROOT / "configs" / "biped6.toml"
        runs = [("lockstep, 2 agents (two_link)", two),
                ("lockstep, 2 agents, low_latency", low_latency_copy(two, Path(tmp))),
                ("lockstep, 6 agents (biped6)", biped)]
        if biped.exists():
            runs.append(("lockstep, 6 agents, low_latency", low_latency_copy(biped, Path(tmp))))
        for label, cfg in runs:
            if not cfg.exists():
                print(f"{label:40} (missing {cfg.name})")
                continue
            m = lockstep(cfg, args.duration, Path(tmp) / (cfg.stem + "-run"))
            lat = m["cycle_latency_us"]
            print(f"{label:40} {lat['p50']:8.0f} {lat['p99']:8.0f} {lat['p50'] / base:8.2f} "
                  f"{lat['p99'] / base:8.2f}   ({m['cycles']} cycles, wall {m['wall_s']:.1f} s)",
                  flush=True)


if __name__ == "__main__":
    main()
