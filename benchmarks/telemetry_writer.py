"""The in-process run's ``wall_s`` with each MCAP writer (issue 14): ``[telemetry] writer =
"inline"`` (the loop's thread encodes), ``"process"`` (a forked writer process encodes) and no
MCAP at all (the floor: what the loop costs without telemetry), interleaved run by run in this
process so that a host whose load changes weighs on all three alike. Best and median of
``--repeats``, with the load average before each config.

    python benchmarks/telemetry_writer.py [--repeats 5] [CONFIG [DRIVE]]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from apac.config import load_config  # noqa: E402
from apac.runtime.inproc import run_inproc  # noqa: E402

RUNS = [("two_link.toml", "torque"), ("two_link.toml", "current"),
        ("two_link.toml", "voltage"), ("biped6.toml", None)]


def compare(config: str, drive: str | None, repeats: int) -> None:
    cfg = load_config(ROOT / "configs" / config, drive_kind=drive)
    cfgs = {w: dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry, writer=w))
            for w in ("inline", "process")}
    walls: dict[str, list[float]] = {"inline": [], "process": [], "no MCAP": []}
    load = os.getloadavg()[0]
    for _ in range(repeats):
        for w in walls:
            with tempfile.TemporaryDirectory() as tmp:
                o = run_inproc(cfgs.get(w, cfg), "apac", None if w == "no MCAP" else tmp,
                               progress=False, warn=lambda line: None)
            walls[w].append(o.metrics["wall_s"])
    name = f"{config} --drive {drive}" if drive else config
    for w, v in walls.items():
        best, med = min(v), statistics.median(v)
        print(f"{name:30} {w:8} wall_s best {best:6.3f} ({cfg.duration_s / best:5.2f}x)  "
              f"median {med:6.3f} ({cfg.duration_s / med:5.2f}x)   load {load:.2f}",
              flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("config", nargs="?")
    ap.add_argument("drive", nargs="?")
    args = ap.parse_args(argv)
    for config, drive in [(args.config, args.drive)] if args.config else RUNS:
        compare(config, drive, args.repeats)


if __name__ == "__main__":
    main()
