"""Real-time factor of the in-process 4 s two-link run, per actuator mode.

Prints, for APAC and PD in each mode: the simulation loop alone (plant + agents, telemetry
kept in memory) and the whole run as ``apac run --transport inproc`` does it (plus streaming
the MCAP telemetry). Real-time factor = simulated seconds / wall seconds; best of N repeats.

    python benchmarks/realtime_factor.py [--repeats 3] [--config configs/two_link.toml]
        [--integrator rk4|semi_implicit_euler] [--substeps N]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from apac.config import load_config  # noqa: E402
from apac.run.inproc import run_inproc  # noqa: E402


def best_wall(cfg, controller, out_dir, repeats):
    best = float("inf")
    metrics = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        o = run_inproc(cfg, controller, out_dir, progress=False, warn=lambda line: None)
        best = min(best, time.perf_counter() - t0)
        metrics = o.metrics
    return best, metrics


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default=str(Path(__file__).resolve().parents[1] / "configs"
                                            / "two_link.toml"))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--integrator", default=None, choices=("rk4", "semi_implicit_euler"))
    ap.add_argument("--substeps", type=int, default=None)
    args = ap.parse_args(argv)
    print(f"{'mode':8} {'ctrl':5} {'cycles':>7} {'loop s':>7} {'loop RTF':>9} "
          f"{'+MCAP s':>8} {'RTF':>6}  rms 2nd half [deg]")
    with tempfile.TemporaryDirectory() as tmp:
        for drive in ("torque", "current", "voltage"):
            cfg = load_config(args.config, drive_kind=drive)
            if args.integrator or args.substeps:
                cfg = dataclasses.replace(cfg, integrator=args.integrator or cfg.integrator,
                                          substeps=args.substeps or cfg.substeps)
            for ctrl in ("apac", "pd"):
                loop, m = best_wall(cfg, ctrl, None, args.repeats)
                full, _ = best_wall(cfg, ctrl, Path(tmp) / f"{drive}-{ctrl}", args.repeats)
                d = cfg.duration_s
                rms = " ".join(f"{x:.4f}" for x in m["rms_error_deg"])
                print(f"{drive:8} {ctrl:5} {m['cycles']:7d} {loop:7.3f} {d / loop:8.2f}x "
                      f"{full:8.3f} {d / full:5.2f}x  {rms}", flush=True)
    print(f"(control period {cfg.control_period_s * 1e3:g} ms, {cfg.integrator}, "
          f"{cfg.substeps} substep(s); best of {args.repeats})")


if __name__ == "__main__":
    main()
