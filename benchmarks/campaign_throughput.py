"""The campaign's throughput: runs per minute with 1 and 2 local workers and on a 2-worker
Dask cluster (a ``LocalCluster`` on loopback), and the overhead of a run (everything but its
loop: the worker's share of the wall time per run minus the run's own ``wall_s``) as a share
of that wall time, on a grid of two-link runs of ``--duration`` simulated seconds each. Each
runner is one ``apac campaign`` command, timed from outside.

The first runs of a fresh worker pay its imports and kernel loads; a campaign pays them once
per worker, so they are in the figures. The rows of every runner must be the same
(``wall_s`` aside): that is checked and printed.

``--json PATH`` also writes the rows there as JSON.

    python benchmarks/campaign_throughput.py [--duration 3] [--runs 8] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from apac.campaign import Campaign, load_campaign, read_rows

ROOT = Path(__file__).resolve().parents[1]


def grid(tmp: Path, duration: float, runs: int) -> Campaign:
    """``runs`` two-link runs (APAC and PD over ``runs // 2`` seeds) of ``duration`` s."""
    seeds = list(range(1, max(1, runs // 2) + 1))
    path = tmp / "throughput.toml"
    path.write_text(
        "[campaign]\nname = \"throughput\"\n"
        f"robots = [\"{(ROOT / 'configs' / 'two_link_geared.toml').as_posix()}\"]\n"
        "controllers = [\"apac\", \"pd\"]\ndrives = [\"torque\"]\nprofiles = [\"ideal\"]\n"
        f"seeds = {seeds}\nperturbations = [\"nominal\"]\nduration_s = {duration}\n")
    return load_campaign(path)


def measure(c: Campaign, out: Path, workers: int, jobs: int | None = None,
            scheduler: str | None = None) -> tuple[dict, list[dict[str, str]]]:
    """``apac campaign`` as a user runs it (a fresh process, box plots off) on one runner."""
    cmd = [sys.executable, "-m", "apac.cli", "campaign", str(c.path), "--out", str(out),
           "--no-plots", "--no-progress"]
    cmd += ["--scheduler", scheduler] if scheduler else ["--jobs", str(jobs)]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, timeout=1800, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    rows = read_rows(out / "runs.csv")
    per_run = wall * workers / len(rows)  # a worker's wall time per run
    loop = statistics.mean(float(r["wall_s"]) for r in rows)
    return ({"workers": workers, "runs": len(rows), "wall_s": wall,
             "runs_per_min": 60.0 * len(rows) / wall, "worker_s_per_run": per_run,
             "loop_s_per_run": loop, "overhead_s_per_run": per_run - loop,
             "overhead_share": (per_run - loop) / per_run}, rows)


def warm_overhead(c: Campaign, repeats: int = 3) -> dict:
    """A fresh worker process's first run and then its warm runs (``run_one`` timed against
    each row's loop ``wall_s``): the fixed start of a worker and the overhead of every run."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")  # a fresh interpreter, as a new worker
    with ctx.Pool(1) as pool:
        got = pool.apply(_timed_runs, (c.specs()[: repeats + 1],))
    first, warm = got[0], got[1:]
    over = statistics.median(w - loop for w, loop in warm)
    run = statistics.median(w for w, _ in warm)
    return {"run_s": run, "overhead_s": over, "share": over / run,
            "first_extra_s": (first[0] - first[1]) - over}


def _timed_runs(specs: list[dict]) -> list[tuple[float, float]]:
    from apac.campaign import run_one

    out = []
    for spec in specs:
        t0 = time.perf_counter()
        row = run_one(spec)
        out.append((time.perf_counter() - t0, float(row["wall_s"])))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=3.0, help="simulated seconds per run")
    ap.add_argument("--runs", type=int, default=8, help="grid points (even)")
    ap.add_argument("--no-dask", action="store_true", help="skip the Dask cluster")
    ap.add_argument("--json", type=Path, metavar="PATH", help="also write the rows as JSON")
    args = ap.parse_args(argv)
    results, same = [], True
    with tempfile.TemporaryDirectory() as tmp:
        c = grid(Path(tmp), args.duration, args.runs)
        runners: list[tuple[str, dict]] = [("local, 1 worker", {"workers": 1, "jobs": 1}),
                                           ("local, 2 workers", {"workers": 2, "jobs": 2})]
        if not args.no_dask:
            runners.append(("Dask, 2 workers", {"workers": 2}))
        reference: list[dict[str, str]] | None = None
        print(f"{'runner':18} {'runs':>4} {'wall s':>7} {'runs/min':>9} {'loop s/run':>10} "
              f"{'overhead s/run':>14} {'share':>6}")
        for i, (name, kw) in enumerate(runners):
            out = Path(tmp) / f"out{i}"
            if name.startswith("Dask"):
                from distributed import LocalCluster

                with LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
                    row, rows = measure(c, out, kw["workers"], scheduler=cluster.scheduler_address)
            else:
                row, rows = measure(c, out, kw["workers"], jobs=kw["jobs"])
            stripped = [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]
            reference = stripped if reference is None else reference
            same = same and stripped == reference
            row["runner"] = name
            results.append(row)
            print(f"{name:18} {row['runs']:4d} {row['wall_s']:7.2f} {row['runs_per_min']:9.1f} "
                  f"{row['loop_s_per_run']:10.3f} {row['overhead_s_per_run']:14.3f} "
                  f"{100 * row['overhead_share']:5.1f}%", flush=True)
        warm = warm_overhead(c)
    speedup = results[1]["runs_per_min"] / results[0]["runs_per_min"]
    print(f"2 local workers / 1: {speedup:.2f}x; every runner's rows the same: {same}")
    print(f"a warm worker's overhead per run: {warm['overhead_s']:.3f} s of "
          f"{warm['run_s']:.3f} s ({100 * warm['share']:.1f} %); its first run pays "
          f"{warm['first_extra_s']:.2f} s more (imports, kernel loads)")
    if args.json:
        args.json.write_text(json.dumps({"runs": results, "duration_s": args.duration,
                                         "two_over_one": speedup, "same_rows": same,
                                         "warm": warm}, indent=2) + "\n")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
