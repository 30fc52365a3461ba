"""The in-process run's ``wall_s`` with each MCAP writer: ``[telemetry] writer =
"inline"`` (the loop's thread encodes), ``"process"`` (a forked writer process encodes) and no
MCAP at all (the floor: what the loop costs without telemetry), interleaved run by run in this
process so that a host whose load changes weighs on all three alike. Best and median of
``--repeats``, with the load average before each config; ``--json PATH`` also writes the rows
there as JSON.

Beside the wall times, each MCAP row has the file's size (``mcap_bytes``), the writer's cost
per cycle on the loop (``writer_us_per_cycle``: its median ``wall_s`` less the no-MCAP
median, per cycle), and the encoding alone of the run's rows (``encode_us_per_cycle``, best of
``--repeats``, in this process) with each chunk compression (``encode_us_per_cycle_by`` and
``mcap_bytes_by``: zstd, the default; lz4; none, the files of earlier versions).

    python benchmarks/telemetry_writer.py [--repeats 5] [--json PATH] [CONFIG [DRIVE]]
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from apac.config import load_config  # noqa: E402
from apac.runtime.inproc import run_inproc  # noqa: E402
from apac.telemetry.encoder import _Encoder  # noqa: E402

RUNS = [("two_link.toml", "torque"), ("two_link.toml", "current"),
        ("two_link.toml", "voltage"), ("biped6.toml", None)]


def compare(config: str, drive: str | None, repeats: int) -> list[dict]:
    cfg = load_config(ROOT / "configs" / config, drive_kind=drive)
    cfgs = {w: dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry, writer=w))
            for w in ("inline", "process")}
    walls: dict[str, list[float]] = {"inline": [], "process": [], "no MCAP": []}
    sizes: dict[str, int] = {}
    load = os.getloadavg()[0]
    last = None
    for _ in range(repeats):
        for w in walls:
            with tempfile.TemporaryDirectory() as tmp:
                o = run_inproc(cfgs.get(w, cfg), "apac", None if w == "no MCAP" else tmp,
                               progress=False, warn=lambda line: None)
                if w != "no MCAP":
                    sizes[w] = (Path(tmp) / "telemetry.mcap").stat().st_size
                    last = o.recorder
            walls[w].append(o.metrics["wall_s"])
    encode = encode_costs(last, cfg.telemetry.flush_cycles, repeats)
    name = f"{config} --drive {drive}" if drive else config
    floor = statistics.median(walls["no MCAP"])
    rows = []
    for w, v in walls.items():
        best, med = min(v), statistics.median(v)
        row = {"config": config, "drive": drive, "writer": w, "wall_s_best": best,
               "wall_s_median": med, "rtf_best": cfg.duration_s / best,
               "rtf_median": cfg.duration_s / med, "load_average": load,
               "repeats": repeats}
        extra = ""
        if w != "no MCAP":
            row.update(mcap_bytes=sizes[w],
                       writer_us_per_cycle=(med - floor) / cfg.cycles * 1e6,
                       encode_us_per_cycle=encode["zstd"][0],
                       encode_us_per_cycle_by={k: e[0] for k, e in encode.items()},
                       mcap_bytes_by={k: e[1] for k, e in encode.items()})
            extra = (f"  {sizes[w] / 1e6:5.2f} MB  writer {row['writer_us_per_cycle']:5.2f} "
                     f"us/cycle")
        print(f"{name:30} {w:8} wall_s best {best:6.3f} ({cfg.duration_s / best:5.2f}x)  "
              f"median {med:6.3f} ({cfg.duration_s / med:5.2f}x)   load {load:.2f}{extra}",
              flush=True)
        rows.append(row)
    print(f"{name:30} encoding alone: " + ", ".join(
        f"{k or 'none'} {e[0]:.2f} us/cycle {e[1] / 1e6:.2f} MB" for k, e in encode.items()),
        flush=True)
    return rows


def encode_costs(recorder, block: int, repeats: int) -> dict[str, tuple[float, int]]:
    """The encoding of a run's rows alone (into memory, blocks of ``block`` cycles): best
    us per cycle and the file's size, for each chunk compression."""
    n = recorder.count
    recorder.desired()
    arrays = tuple(a[:n] for a in recorder._arrays())
    out = {}
    for compression in ("zstd", "lz4", ""):
        best, size = float("inf"), 0
        for _ in range(max(1, repeats)):
            f = io.BytesIO()
            t = time.perf_counter()
            enc = _Encoder(f, recorder.joint_names, recorder.control_period_s, recorder.extras,
                           0, 0, compression)
            for start in range(0, n, block):
                enc.cycles(start, tuple(a[start:start + block] for a in arrays))
            enc.finish()
            best = min(best, time.perf_counter() - t)
            size = len(f.getvalue())
        out["none" if compression == "" else compression] = (best / n * 1e6, size)
    return out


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
