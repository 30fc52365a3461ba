"""The campaign's throughput: runs per minute with 1 and 2 local workers and on a 2-worker
Dask cluster (a ``LocalCluster`` on loopback), on a grid of two-link runs of ``--duration``
simulated seconds each. Each runner is one ``apac campaign`` command, timed from outside.

Two rates per runner. *Cold*: the command's runs over its wall time, end to end (the
interpreter's start and imports, every worker's start and first kernel loads, the reports).
*Steady*: once every worker has delivered its first row, the runs that follow over the time
they take (the rows are timed as they land in ``runs.csv``). Beside each, the CPU time (user +
sys) per run of every process of the runner (the command, its workers; for Dask the
cluster's workers and this process, which holds the scheduler): on a loaded host the wall
time is shared with others, the CPU time much less so.

The overhead of a run (everything but its loop) is measured on one fresh worker process:
its first run, then warm runs, each timed against the row's loop ``wall_s``. The rows of
every runner must be the same (``wall_s`` aside): that is checked and printed.

``--json PATH`` also writes the rows there as JSON.

    python benchmarks/campaign_throughput.py [--duration 3] [--runs 32] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil  # the CPU time of the runner's processes while it runs (with dask[distributed])

from apac.campaign import Campaign, load_campaign, read_rows

ROOT = Path(__file__).resolve().parents[1]
POLL_S = 0.005
"""How often ``runs.csv``'s size is looked at (a stat call: no measurable CPU)."""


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


def _tree_cpu(with_self: bool) -> float:
    """User + sys seconds of every live descendant of this process (and of this process)."""
    me = psutil.Process()
    total = 0.0
    for p in [me, *me.children(recursive=True)] if with_self else me.children(recursive=True):
        try:
            t = p.cpu_times()
        except psutil.Error:  # it ended between the listing and the reading
            continue
        total += t.user + t.system
    return total


def measure(c: Campaign, out: Path, workers: int, jobs: int | None = None,
            scheduler: str | None = None) -> tuple[dict, list[dict[str, str]]]:
    """``apac campaign`` as a user runs it (a fresh process, box plots off) on one runner:
    its wall time and CPU time end to end, and the steady part's (rows ``workers`` + 1 to
    the last, timed by the CPU and wall clocks read as each row lands). On Dask the CPU is the
    command's, the cluster's workers' and this process's (the scheduler's)."""
    cmd = [sys.executable, "-m", "apac.cli", "campaign", str(c.path), "--out", str(out),
           "--no-plots", "--no-progress"]
    cmd += ["--scheduler", scheduler] if scheduler else ["--jobs", str(jobs)]
    csv_path = out / "runs.csv"
    dask = scheduler is not None
    cpu0 = _tree_cpu(dask) if dask else 0.0  # the cluster's processes are older
    landed: list[tuple[float, float]] = []  # (wall, CPU) as each row lands
    size = 0
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
    while True:
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            break
        time.sleep(POLL_S)
        now = csv_path.stat().st_size if csv_path.is_file() else 0
        if now != size:
            size = now
            _landed(landed, csv_path, time.perf_counter() - t0, _tree_cpu(dask) - cpu0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode:
        raise SystemExit(f"{' '.join(cmd)}: exit {proc.returncode}")
    own = usage.ru_utime + usage.ru_stime  # the command and the workers it waited for
    cpu = own + (_tree_cpu(dask) - cpu0 if dask else 0.0)
    rows = read_rows(csv_path)
    n = len(rows)
    _landed(landed, csv_path, wall, cpu)  # a row that landed after the last look
    loop = statistics.mean(float(r["wall_s"]) for r in rows)
    (tw, cw), (tn, cn) = landed[min(workers, n) - 1], landed[n - 1]
    steady_runs = n - workers
    steady = steady_runs > 0 and tn > tw
    per_run = wall * workers / n  # a worker's wall time per run, end to end
    return ({"workers": workers, "runs": n, "wall_s": wall, "runs_per_min": 60.0 * n / wall,
             "cpu_s_per_run": cpu / n, "first_row_s": landed[0][0],
             "steady_runs": steady_runs,
             "steady_runs_per_min": 60.0 * steady_runs / (tn - tw) if steady else None,
             "steady_cpu_s_per_run": (cn - cw) / steady_runs if steady else None,
             "worker_s_per_run": per_run, "loop_s_per_run": loop,
             "overhead_s_per_run": per_run - loop,
             "overhead_share": (per_run - loop) / per_run}, rows)


def _landed(landed: list[tuple[float, float]], csv_path: Path, t: float, cpu: float) -> None:
    """Note ``(t, cpu)`` for every row of ``csv_path`` not yet noted."""
    rows = csv_path.read_bytes().count(b"\n") - 1  # the header line
    landed += [(t, cpu)] * max(0, rows - len(landed))


def warm_overhead(c: Campaign, repeats: int = 3) -> dict:
    """A fresh worker process's first run and then its warm runs (``run_one`` timed against
    each row's loop ``wall_s``): the fixed start of a worker and the overhead of every run."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")  # a fresh interpreter, as a new worker
    with ctx.Pool(1) as pool:
        got = pool.apply(_timed_runs, (c.specs()[: repeats + 1],))
    first, warm = got[0], got[1:]
    over = statistics.median(w - loop for w, loop, _ in warm)
    run = statistics.median(w for w, _, _ in warm)
    return {"run_s": run, "overhead_s": over, "share": over / run,
            "cpu_s": statistics.median(cpu for _, _, cpu in warm),
            "first_extra_s": (first[0] - first[1]) - over,
            "first_extra_cpu_s": first[2] - statistics.median(cpu for _, _, cpu in warm)}


def _timed_runs(specs: list[dict]) -> list[tuple[float, float, float]]:
    from apac.campaign import run_one

    out = []
    for spec in specs:
        t0, c0 = time.perf_counter(), time.process_time()
        row = run_one(spec)
        out.append((time.perf_counter() - t0, float(row["wall_s"]), time.process_time() - c0))
    return out


def _opt(x: float | None, width: int, digits: int) -> str:
    return f"{'-':>{width}}" if x is None else f"{x:{width}.{digits}f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=3.0, help="simulated seconds per run")
    ap.add_argument("--runs", type=int, default=32, help="grid points (even)")
    ap.add_argument("--no-dask", action="store_true", help="skip the Dask cluster")
    ap.add_argument("--json", type=Path, metavar="PATH", help="also write the rows as JSON")
    args = ap.parse_args(argv)
    results, same = [], True
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        c = grid(Path(tmp), args.duration, args.runs)
        runners: list[tuple[str, dict]] = [("local, 1 worker", {"workers": 1, "jobs": 1}),
                                           ("local, 2 workers", {"workers": 2, "jobs": 2})]
        if not args.no_dask:
            runners.append(("Dask, 2 workers", {"workers": 2}))
        reference: list[dict[str, str]] | None = None
        print(f"{'runner':18} {'runs':>4} {'wall s':>7} {'runs/min':>9} {'CPU s/run':>9} "
              f"{'steady runs/min':>15} {'CPU s/run':>9} {'loop s/run':>10} {'overhead':>8}")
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
                  f"{row['cpu_s_per_run']:9.3f} {_opt(row['steady_runs_per_min'], 15, 1)} "
                  f"{_opt(row['steady_cpu_s_per_run'], 9, 3)} {row['loop_s_per_run']:10.3f} "
                  f"{100 * row['overhead_share']:7.1f}%", flush=True)
        warm = warm_overhead(c)
    speedup = results[1]["runs_per_min"] / results[0]["runs_per_min"]
    one, two = results[0]["steady_runs_per_min"], results[1]["steady_runs_per_min"]
    steady = two / one if one and two else None
    print(f"2 local workers / 1: {speedup:.2f}x end to end, {_opt(steady, 0, 2)}x steady; every "
          f"runner's rows the same: {same}; load average {load_before[0]:.2f} before, "
          f"{os.getloadavg()[0]:.2f} after")
    print(f"a warm worker's overhead per run: {warm['overhead_s']:.3f} s of "
          f"{warm['run_s']:.3f} s ({100 * warm['share']:.1f} %; CPU {warm['cpu_s']:.3f} s); "
          f"its first run pays {warm['first_extra_s']:.2f} s more (CPU "
          f"{warm['first_extra_cpu_s']:.2f} s: imports, kernel loads)")
    if args.json:
        args.json.write_text(json.dumps({"runs": results, "duration_s": args.duration,
                                         "two_over_one": speedup, "two_over_one_steady": steady,
                                         "same_rows": same, "warm": warm}, indent=2) + "\n")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
