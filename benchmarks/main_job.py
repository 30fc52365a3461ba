"""The main job end to end, as a user waits for it: ``apac run CONFIG`` (Zenoh lockstep with
plots, as the README's first command runs it, and in process), each run's ``phases_s`` from
its ``metrics.json`` (start-up to the first cycle, the loop, the finish up to the verdict, the
plots) and the command's whole wall time measured from outside (interpreter start and exit
included), with the ratio of that total to the loop, and the CPU time of the command and
every process it started (on a loaded host the start-up and the plots wait for CPUs: the CPU
time says what they cost whatever the load).

``--json PATH`` also writes the rows there as JSON.

    python benchmarks/main_job.py [--repeats 3] [--config configs/two_link.toml] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PHASES = ("startup", "loop", "finish", "plots")


def one_run(config: Path, transport: str, out: Path) -> dict:
    """One ``apac run`` as the README runs it: its phases and its wall time from outside."""
    cmd = [sys.executable, "-m", "apac.cli", "run", str(config), "--transport", transport,
           "--out", str(out), "--no-progress"]
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, timeout=900, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL, cwd=ROOT)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)  # its processes, reaped by it
    cpu = r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime
    m = json.loads((out / "metrics.json").read_text())
    p = m["phases_s"]
    return {"outcome": m["outcome"], "command_wall_s": wall, "command_cpu_s": cpu,
            **{k: p.get(k, 0.0) for k in PHASES}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "two_link.toml")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--transports", default="zenoh,inproc")
    ap.add_argument("--json", type=Path, metavar="PATH", help="also write the rows as JSON")
    args = ap.parse_args(argv)
    rows = []
    print(f"{'transport':9} {'startup':>8} {'loop':>7} {'finish':>7} {'plots':>7} "
          f"{'command':>8} {'ratio':>6} {'cpu':>6}  [s, median of {args.repeats}]")
    with tempfile.TemporaryDirectory() as tmp:
        runs: dict[str, list[dict]] = {t: [] for t in args.transports.split(",")}
        for r in range(args.repeats):  # interleaved: a change of load hits both alike
            for t in runs:
                runs[t].append(one_run(args.config, t, Path(tmp) / f"{t}-{r}"))
        for t, got in runs.items():
            med = {k: statistics.median(x[k] for x in got)
                   for k in (*PHASES, "command_wall_s", "command_cpu_s")}
            ratio = med["command_wall_s"] / med["loop"]
            print(f"{t:9} {med['startup']:8.2f} {med['loop']:7.2f} {med['finish']:7.2f} "
                  f"{med['plots']:7.2f} {med['command_wall_s']:8.2f} {ratio:5.2f}x "
                  f"{med['command_cpu_s']:6.1f}", flush=True)
            rows.append({"config": args.config.name, "transport": t, **med,
                         "command_over_loop": ratio, "outcomes": [x["outcome"] for x in got]})
    if args.json:
        args.json.write_text(json.dumps({"runs": rows, "repeats": args.repeats}, indent=2)
                             + "\n")
    return 0 if all(o == "ok" for r in rows for o in r["outcomes"]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
