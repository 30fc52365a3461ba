"""The in-process run's ``wall_s`` with each MCAP writer: ``[telemetry] writer =
"inline"`` (the loop's thread encodes), ``"process"`` (a forked writer process encodes) and no
MCAP at all (the floor: what the loop costs without telemetry), interleaved run by run in this
process so that a host whose load changes weighs on all three alike. Best and median of
``--repeats``, with the load average before each config; ``--json PATH`` also writes the rows
there as JSON.

    python benchmarks/telemetry_writer.py [--repeats 5] [--json PATH] [CONFIG [DRIVE]]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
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


def compare(config: str, drive: str | None, repeats: int) -> list[dict]:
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
    rows = []
    for w, v in walls.items():
        best, med = min(v), statistics.median(v)
        print(f"{name:30} {w:8} wall_s best {best:6.3f} ({cfg.duration_s / best:5.2f}x)  "
              f"median {med:6.3f} ({cfg.duration_s / med:5.2f}x)   load {load:.2f}",
              flush=True)
        rows.append({"config": config, "drive": drive, "writer": w, "wall_s_best": best,
                     "wall_s_median": med, "rtf_best": cfg.duration_s / best,
                     "rtf_median": cfg.duration_s / med, "load_average": load,
                     "repeats": repeats})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("config", nargs="?")
    ap.add_argument("drive", nargs="?")
    ap.add_argument("--json", type=Path, metavar="PATH", help="also write the rows as JSON")
    args = ap.parse_args(argv)
    rows = []
    for config, drive in [(args.config, args.drive)] if args.config else RUNS:
        rows += compare(config, drive, args.repeats)
    if args.json:
        args.json.write_text(json.dumps({"rows": rows}, indent=1))


if __name__ == "__main__":
    main()
