"""Run the benchmark set and write the figures: ``benchmarks/RESULTS.md`` and the raw JSON of
each benchmark under ``benchmarks/results/<name>.json``.

Each benchmark is one script of ``benchmarks/``, run as its own process with ``--json PATH``
(the script writes its rows there; nothing is parsed from its printed text). Beside each
table ``RESULTS.md`` gives the exact command, the date, the commit and the load average
before and after; at its top, the host (CPU model, cores, kernel, Python and the versions of
the libraries the figures depend on). ``RESULTS.md`` is rendered from every JSON present, so
``--only`` refreshes one benchmark and keeps the others' last figures.

    python benchmarks/report.py                      # the whole set (about an hour on 2 cores)
    python benchmarks/report.py --only scaling,auth_cost
    python benchmarks/report.py --quick              # short durations: a smoke test
    python benchmarks/report.py --render             # RESULTS.md again from the JSON files
    python benchmarks/report.py --list

``--out DIR`` writes ``DIR/RESULTS.md`` and ``DIR/results/`` instead (default: this folder).
Run it on a quiet host: every figure here is a wall-clock or CPU-time measurement.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

LIBRARIES = ("numpy", "pin", "numba", "eclipse-zenoh", "msgpack", "python-can", "mcap",
             "orjson")
"""The distributions whose versions the figures depend on (recorded with the host)."""


def _f(x: float | None, digits: int = 0) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    return (["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
            + ["| " + " | ".join(r) + " |" for r in rows])


def _run_name(row: dict) -> str:
    return f"{row['config']} --drive {row['drive']}" if row.get("drive") else row["config"]


# -- one renderer per benchmark: its JSON -> Markdown lines -----------------------------------

def realtime_factor_md(r: dict) -> list[str]:
    lines = _table(
        ["apac run --transport inproc", "cycles", "wall_s best [s]", "real-time factor best",
         "median", "target", "rms error 2nd half [deg]"],
        [[_run_name(x), str(x["cycles"]), _f(x["wall_s_best"], 3), f"{x['rtf_best']:.1f}x",
          f"{x['rtf_median']:.1f}x", f"{x['goal_rtf']:.0f}x",
          " ".join(f"{e:.4g}" for e in x["rms_error_deg"])] for x in r["runs"]])
    if r.get("parts"):
        lines += ["", "Where a cycle's time goes, each part alone, CPU time [us per cycle]:", ""]
        lines += _table(
            ["run", "plant", "agents", "telemetry (loop thread)", "MCAP writer process",
             "run (wall_s / cycles)", "glue (run - parts)"],
            [[_run_name(x), _f(x["plant_us"], 1), _f(x["agents_us"], 1),
              _f(x["telemetry_us"], 1), _f(x["writer_cpu_us"], 1), _f(x["run_us"], 1),
              _f(x["glue_us"], 1)] for x in r["parts"]])
    return lines


def telemetry_writer_md(r: dict) -> list[str]:
    return _table(
        ["run", "MCAP writer", "wall_s best [s]", "real-time factor best", "median"],
        [[_run_name(x), x["writer"], _f(x["wall_s_best"], 3), f"{x['rtf_best']:.1f}x",
          f"{x['rtf_median']:.1f}x"] for x in r["rows"]])


def agent_work_md(r: dict) -> list[str]:
    return _table(
        ["config, drive", "joint", "mode", "p50 [us]", "p99 [us]", "p50 before the put [us]"],
        [[f"{x['config']}, {x['drive']}", x["joint"], x["mode"], _f(x["p50_us"], 1),
          _f(x["p99_us"], 1), _f(x["compute_p50_us"], 1)] for x in r["rows"]])


def zenoh_fanout_md(r: dict) -> list[str]:
    return _table(
        ["echo processes", "cycles", "p50 [us]", "p99 [us]", "max [us]",
         "echo's own time p50 [us]"],
        [[str(x["n"]), str(x["cycles"]), _f(x["p50_us"]), _f(x["p99_us"]), _f(x["max_us"]),
          _f(x.get("echo_own_p50_us"), 1)] for x in r["rows"]])


def lockstep_latency_md(r: dict) -> list[str]:
    lines = [f"Raw Zenoh round trip between two processes: p50 {_f(r['round_trip_p50_us'])} us, "
             f"p99 {_f(r['round_trip_p99_us'])} us (low-latency transport: "
             f"{_f(r['round_trip_low_latency_p50_us'])} / "
             f"{_f(r['round_trip_low_latency_p99_us'])} us).", ""]
    lines += _table(
        ["run", "layout", "lockstep p50 / p99 [us]", "zero-work floor p50 / p99 [us]",
         "p50 ratio (target)", "p99 ratio (target)", "p50 ratio to the floor with the step",
         "p50 ratio to the protocol's floor with the step", "agent's own work p50 [us]"],
        [[str(x["run"]), x["layout"],
          f"{_f(x['lockstep_p50_us'])} / {_f(x['lockstep_p99_us'])}",
          f"{_f(x['floor_p50_us'])} / {_f(x['floor_p99_us'])}",
          f"{x['ratio_p50']:.2f} ({x['target_p50']:g})",
          f"{x['ratio_p99']:.2f} ({x['target_p99']:g})", f"{x['ratio_step_p50']:.2f}",
          f"{x['ratio_protocol_step_p50']:.2f}", _f(x.get("agent_own_p50_us"), 1)]
         for x in r["rows"]])
    return lines


def auth_cost_md(r: dict) -> list[str]:
    return _table(
        ["config", "authentication", "p50 [us] (median of runs)", "p99 [us]", "p50 of each run",
         "p50 on / off"],
        [[x["config"], "on" if x["auth"] else "off (--no-auth)", _f(x["p50_us_median"]),
          _f(x["p99_us_median"]), ", ".join(_f(v) for v in x["p50_us_runs"]),
          f"{x['ratio_auth_to_no_auth_p50']:.3f}"] for x in r["rows"]])


def realtime_misses_md(r: dict) -> list[str]:
    worked = r.get("worked_echo") or []
    rows = []
    for i, (p, e) in enumerate(zip(r["plant"], r["echo"]), 1):
        row = [str(i), f"{100 * p['fraction']:.2f} % of {p['cycles']}",
               f"{_f(p['p50_us'])} / {_f(p['p99_us'])}", f"{p['outcome']} (exit {p['exit']})",
               f"{100 * e['fraction']:.2f} % of {e['cycles']}",
               f"{_f(e['p50_us'])} / {_f(e['p99_us'])}"]
        if worked:
            w = worked[i - 1]
            row += [f"{100 * w['fraction']:.2f} %", f"{_f(w['p50_us'])} / {_f(w['p99_us'])}"]
        rows.append(row)
    ratio = r.get("ratio")
    echoes = r.get("echoes", 2)  # the two-link's 2 before the count was recorded
    head = ["run", "apac deadline misses", "apac cycle p50 / p99 [us]", "outcome",
            f"zero-work {echoes}-echo misses", "echo cycle p50 / p99 [us]"]
    lines = [f"`{r['config']}`: {echoes} agents against {echoes} zero-work echoes, "
             f"{_f(r['rate_hz'])} Hz, {r['duration_s']:g} s a run."]
    work = r.get("work")
    if worked and work:
        head += [f"{echoes}-echo doing the run's work: misses", "its cycle p50 / p99 [us]"]
        spins = ", ".join(f"{w['spin_us']:.1f}" for w in worked)
        lines += ["", f"The echo doing the run's work (after each apac run): each echo spinning "
                  f"what that run's agents' own work p50 adds to the zero-work echo's own time "
                  f"({spins} us in the runs), the plant spinning {work['plant_step_us']:.1f} us "
                  f"after each close (its step and the loop thread's telemetry, timed alone in "
                  f"process first, CPU time; the MCAP writer process's "
                  f"{work['writer_process_us']:.1f} us a cycle not included)."]
    tail = (f"Medians: apac run {100 * r['median_miss_fraction_plant']:.2f} %, zero-work echo "
            f"{100 * r['median_miss_fraction_echo']:.2f} % (ratio "
            f"{'-' if ratio is None else f'{ratio:.2f}'}; target <= 1)")
    wm = r.get("median_miss_fraction_worked_echo")
    if wm is not None:
        tail += f", the echo doing the run's work {100 * wm:.2f} %"
    tail += (f"; cycle p50 {_f(r['median_p50_us_plant'])} / {_f(r['median_p50_us_echo'])} us.")
    return lines + [""] + _table(head, rows) + ["", tail]


def scaling_md(r: dict) -> list[str]:
    lines = _table(
        ["joints", "lockstep p50 / p99 [us]", "in-process real-time factor",
         "in-process [us per cycle]", "Zenoh == in process"],
        [[str(x["joints"]), f"{_f(x['lockstep_p50_us'])} / {_f(x['lockstep_p99_us'])}",
          f"{x['inproc_rtf']:.1f}x", _f(x["inproc_us_per_cycle"], 1),
          "bit-exact" if x["zenoh_equals_inproc"] else "DIFFERS"] for x in r["rows"]])
    fit = r.get("fit")
    if fit:
        lines += ["", f"Fit: a lockstep cycle costs {_f(fit['lockstep_intercept_us'])} us "
                  f"{fit['lockstep_per_agent_us']:+.0f} us per agent process; an in-process "
                  f"cycle {_f(fit['inproc_intercept_us'], 1)} us "
                  f"{fit['inproc_per_joint_us']:+.2f} us per joint. Largest chain whose "
                  f"lockstep p50 fits a {r['deadline_ms']:g} ms window on this host: "
                  f"{fit['largest_chain_in_window']} joints."]
    return lines


def memory_growth_md(r: dict) -> list[str]:
    at = [f"{t:g}" for t in r["at_s"]]
    lines = _table(
        ["process", *[f"RSS at {t} s [MiB]" for t in at], "growth [bytes a cycle]"],
        [[x["process"], *[_f(None if x["rss_kib"].get(t) is None else x["rss_kib"][t] / 1024, 1)
                          for t in at], _f(x["bytes_per_cycle"], 1)] for x in r["rows"]])
    return lines + ["", f"The run: {r['cycles']} cycles ({r['cycles_per_s']:.0f} a second), "
                        f"outcome `{r['outcome']}` (stopped after the last reading)."]


def main_job_md(r: dict) -> list[str]:
    return _table(
        ["config", "transport", "start-up [s]", "loop [s]", "finish [s]", "plots [s]",
         "command wall [s]", "command / loop", "outcomes"],
        [[x["config"], x["transport"], _f(x["startup"], 2), _f(x["loop"], 2),
          _f(x["finish"], 2), _f(x["plots"], 2), _f(x["command_wall_s"], 2),
          f"{x['command_over_loop']:.2f}x", " ".join(x["outcomes"])] for x in r["runs"]])


def suite_time_md(r: dict) -> list[str]:
    rows = [[x["kind"], str(x["busy"]), str(x["run"]), _f(x["wall_s"], 1), str(x["passed"]),
             str(x["failed"] + x["errors"]), str(x["skipped"]), str(x["exit"]),
             ", ".join(x["failed_tests"]) or "-"] for x in r["rows"]]
    lines = _table(["run", "busy loops", "repeat", "wall [s]", "passed", "failed", "skipped",
                    "exit", "failed tests"], rows)
    lines.append("")
    for x in r["rows"]:  # what each failure said (rows of older JSON have no messages)
        for name, why in zip(x["failed_tests"], x.get("failure_messages", ())):
            lines.append(f"- {x['kind']} run {x['run']}: `{name}`: {why}")
    for kind, median in r["median_wall_s"].items():
        lines.append(f"- `{kind}`: median {median:.1f} s (goal < {r['goals_s'][kind]:.0f} s), "
                     f"green in {r['green'][kind]} of {r['repeats']} with {r['busy']} busy "
                     "loops beside it.")
    return lines


def campaign_throughput_md(r: dict) -> list[str]:
    def opt(x: dict, key: str, nd: int) -> str:  # "-": not measured (too few runs, older JSON)
        return "-" if x.get(key) is None else _f(x[key], nd)

    lines = _table(
        ["runner", "runs", "wall [s]", "runs / min", "CPU s / run", "steady runs / min",
         "steady CPU s / run", "loop s / run", "overhead share"],
        [[x["runner"], str(x["runs"]), _f(x["wall_s"], 2), _f(x["runs_per_min"], 1),
          opt(x, "cpu_s_per_run", 3), opt(x, "steady_runs_per_min", 1),
          opt(x, "steady_cpu_s_per_run", 3), _f(x["loop_s_per_run"], 3),
          f"{100 * x['overhead_share']:.1f} %"] for x in r["runs"]])
    w = r["warm"]
    steady = r.get("two_over_one_steady")
    cpu = "" if w.get("cpu_s") is None else f"; the run's CPU {w['cpu_s']:.3f} s"
    first_cpu = ("" if w.get("first_extra_cpu_s") is None
                 else f"CPU {w['first_extra_cpu_s']:.2f} s: ")
    return lines + ["", f"Two local workers against one: {r['two_over_one']:.2f}x end to end"
                    + ("" if steady is None else f", {steady:.2f}x steady")
                    + f"; every runner's rows the same: {r['same_rows']}. A warm worker's "
                    f"overhead per run: {w['overhead_s']:.3f} s of {w['run_s']:.3f} s "
                    f"({100 * w['share']:.1f} %{cpu}); a fresh worker's first run pays "
                    f"{w['first_extra_s']:.2f} s more ({first_cpu}imports, kernel loads)."]


@dataclass(frozen=True)
class Benchmark:
    name: str
    title: str
    what: str
    script: str
    args: tuple[str, ...]
    quick: tuple[str, ...]
    render: Callable[[dict], list[str]]

    def command(self, quick: bool) -> list[str]:
        return ["python", f"benchmarks/{self.script}", *(self.quick if quick else self.args)]


SUITE_QUICK = ("--pytest-args", "tests/realtime_room_test.py -n 0")
"""``--quick`` of the suite's timing: one short test file in one process, not the suite."""

BENCHMARKS = (
    Benchmark("main_job", "The main job end to end",
              "`apac run configs/two_link.toml` as the README's first command runs it (Zenoh "
              "lockstep, plots on) and in process: each run's `phases_s` (start-up to the first "
              "cycle, the loop, the finish up to the verdict, the plots; medians) and the "
              "command's wall time from outside, interleaved.", "main_job.py",
              ("--repeats", "3"), ("--repeats", "1"), main_job_md),
    Benchmark("realtime_factor", "In-process real-time factor of the shipped configs",
              "`apac run --transport inproc` as a user runs it (MCAP and plots on); `wall_s` "
              "covers the simulation loop and the MCAP up to its close. Real-time factor = "
              "simulated s / `wall_s`; then each part of a cycle timed alone.",
              "realtime_factor.py", ("--repeats", "5", "--parts"), ("--repeats", "1"),
              realtime_factor_md),
    Benchmark("telemetry_writer", "Telemetry writer",
              "The in-process run's `wall_s` with the MCAP encoded on the loop's thread "
              "(`inline`), in a forked writer process (`process`) and without MCAP (the floor), "
              "interleaved.", "telemetry_writer.py", ("--repeats", "5"),
              ("--repeats", "1", "two_link.toml", "torque"), telemetry_writer_md),
    Benchmark("agent_work", "An agent's own work per cycle",
              "One joint agent's state handler fed encoded states in a loop, warm, in one "
              "process: decode, checks, law, command encoding (no bus).", "agent_work.py",
              ("--cycles", "20000"), ("--cycles", "2000", "--drives", "torque"), agent_work_md),
    Benchmark("zenoh_fanout", "Zero-work floor of a lockstep cycle",
              "The plant's fan-out over Zenoh to N echo processes that do no work: what a "
              "lockstep cycle with one process per joint cannot beat on this host (N = 1 is the "
              "raw round trip).", "zenoh_fanout.py", ("--n", "1", "--n", "2", "--n", "6"),
              ("--n", "2", "--cycles", "300"), zenoh_fanout_md),
    Benchmark("lockstep_latency", "Lockstep cycle latency against the zero-work floor",
              "`apac run --transport zenoh` (2 agents: two-link; 6: biped), each run set against "
              "the zero-work floor measured just before it, the floor with the plant's own step "
              "spun where the plant integrates, and the protocol's floor (APAC-bus's own "
              "messages, token attached and checked, no law and no dynamics).",
              "lockstep_latency.py", ("--duration", "1", "--repeats", "3"),
              ("--duration", "0.2", "--round-trips", "500", "--floor-cycles", "300"),
              lockstep_latency_md),
    Benchmark("auth_cost", "Cost of authentication",
              "Lockstep cycle latency with the default per-run credentials, ACL and session "
              "tokens, beside `--no-auth`, interleaved.", "auth_cost.py",
              ("--duration", "1", "--repeats", "3"), ("--duration", "0.2", "--repeats", "1"),
              auth_cost_md),
    Benchmark("realtime_misses", "Real-time deadline misses at 1 kHz",
              "`apac run configs/two_link_1khz.toml --clock realtime` against the zero-work echo "
              "paced at 1 kHz by the same rule, interleaved.", "realtime_misses.py",
              ("--runs", "5"), ("--runs", "1", "--duration", "1"), realtime_misses_md),
    Benchmark("realtime_misses_biped", "Real-time deadline misses at 1 kHz: the biped's 6 agents",
              "`apac run configs/biped6_1khz.toml --clock realtime` (the six-link biped, one "
              "agent process per joint) against the zero-work echo to 6 processes paced at "
              "1 kHz by the same rule, interleaved.", "realtime_misses.py",
              ("--runs", "5", "--config", "configs/biped6_1khz.toml"),
              ("--runs", "1", "--duration", "1", "--config", "configs/biped6_1khz.toml"),
              realtime_misses_md),
    Benchmark("memory_growth", "Memory over a 60 s run",
              "The resident set of each process of `apac run configs/two_link.toml` over Zenoh "
              "(lockstep), 10 s and 60 s of wall time after the first cycle.",
              "memory_growth.py", (), ("--at", "2", "10"), memory_growth_md),
    Benchmark("scaling", "Scaling with the number of joints",
              "N-link chains (`apac.chain`, Tc = 1 ms) in process and in lockstep over Zenoh "
              "with one agent process per joint; the two runs must agree to the bit.",
              "scaling.py", (), ("--n", "2", "4", "--duration", "0.1", "--inproc-duration", "0.2"),
              scaling_md),
    Benchmark("campaign_throughput", "Campaign throughput",
              "A grid of two-link runs (APAC and PD over seeds, 3 s simulated each), each "
              "runner one `apac campaign` command: the local runner with 1 and 2 workers and a "
              "2-worker Dask `LocalCluster`. Runs per minute end to end (the command's wall "
              "time, cold: imports, worker starts, first kernel loads) and steady (the rows "
              "after every worker's first, timed as they land), each with the CPU time (user "
              "+ sys) per run of all the runner's processes; the overhead of a run (a "
              "worker's wall time per run minus the run's loop) as a share of it.",
              "campaign_throughput.py", ("--runs", "32"),
              ("--runs", "4", "--duration", "0.3", "--no-dask"), campaign_throughput_md),
    Benchmark("suite_time", "The test suite's wall time",
              "The README's test command (`python -m pytest -q`, `full`) and the unit run "
              "(`-m \"not system\"`, `unit`) from the repository's root, timed from outside; "
              "the counts from pytest's JUnit XML.", "suite_time.py", ("--repeats", "1"),
              ("--kinds", "unit", *SUITE_QUICK), suite_time_md),
    Benchmark("suite_time_loaded", "The test suite beside two busy loops",
              "The whole suite three times, each with two processes spinning `while True: "
              "pass` beside it for the whole run (a shared machine's other jobs).",
              "suite_time.py", ("--kinds", "full", "--busy", "2", "--repeats", "3"),
              ("--kinds", "unit", "--busy", "2", *SUITE_QUICK), suite_time_md),
)
BY_NAME = {b.name: b for b in BENCHMARKS}


# -- the host --------------------------------------------------------------------------------

def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def host_info() -> dict:
    versions = {}
    for lib in LIBRARIES:
        try:
            versions[lib] = metadata.version(lib)
        except metadata.PackageNotFoundError:
            versions[lib] = None
    commit = _git("rev-parse", "HEAD")
    dirty = bool(_git("status", "--porcelain", "--untracked-files=no"))
    return {"cpu_model": _cpu_model(), "cpus": os.cpu_count(),
            "cpus_usable": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
            else os.cpu_count(),
            "kernel": f"{platform.system()} {platform.release()}",
            "python": platform.python_version(), "libraries": versions,
            "git_commit": commit, "git_dirty": dirty}


# -- running ---------------------------------------------------------------------------------

def run_one(b: Benchmark, quick: bool, results: Path, host: dict) -> dict:
    """Run one benchmark script with ``--json``; its record (also written to results/)."""
    raw = results / f"{b.name}.json.part"
    raw.unlink(missing_ok=True)
    argv = [sys.executable, str(HERE / b.script), *(b.quick if quick else b.args),
            "--json", str(raw)]
    load_before = os.getloadavg()
    started = dt.datetime.now(dt.UTC)
    t0 = time.perf_counter()
    proc = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=4 * 3600,
                          check=False)
    elapsed = time.perf_counter() - t0
    record = {"name": b.name, "title": b.title, "command": " ".join(b.command(quick)),
              "quick": quick, "started_utc": started.isoformat(timespec="seconds"),
              "elapsed_s": round(elapsed, 1), "exit_code": proc.returncode,
              "load_average_before": list(load_before),
              "load_average_after": list(os.getloadavg()), "host": host, "result": None}
    try:
        record["result"] = json.loads(raw.read_text())
        raw.unlink()
    except (OSError, ValueError):
        record["output_tail"] = (proc.stdout + proc.stderr).splitlines()[-20:]
    (results / f"{b.name}.json").write_text(json.dumps(record, indent=1) + "\n")
    return record


# -- RESULTS.md ------------------------------------------------------------------------------

def render(records: list[dict]) -> str:
    out = ["# Benchmark results", "",
           "Generated by `python benchmarks/report.py` (do not edit by hand; "
           "`python benchmarks/report.py --only NAME` refreshes one benchmark). The raw figures "
           "are in `benchmarks/results/<name>.json`. Every figure is a wall-clock or CPU-time "
           "measurement of this host and moves with its load: read them as orders of size, "
           "and compare only figures measured side by side.", ""]
    if records:
        host = max(records, key=lambda r: r["started_utc"])["host"]
        libs = ", ".join(f"{k} {v}" for k, v in host["libraries"].items() if v)
        out += ["## Host", "", f"- CPU: {host['cpu_model']}, {host['cpus']} logical CPUs "
                f"({host['cpus_usable']} usable)", f"- {host['kernel']}, Python {host['python']}",
                f"- {libs}",
                f"- commit {host['git_commit'][:12] or 'unknown'}"
                + (" (with uncommitted changes)" if host["git_dirty"] else ""), ""]
    out += ["## Contents", ""]
    present = {r["name"]: r for r in records}
    for b in BENCHMARKS:
        out.append(f"- [{b.title}](#{b.name.replace('_', '-')})"
                   + ("" if b.name in present else " (not measured yet)"))
    for b in BENCHMARKS:
        r = present.get(b.name)
        out += ["", f'<a id="{b.name.replace("_", "-")}"></a>', f"## {b.title}", "", b.what, ""]
        if r is None:
            out += [f"Not measured yet: `python benchmarks/report.py --only {b.name}`."]
            continue
        before = " ".join(f"{x:.2f}" for x in r["load_average_before"])
        after = " ".join(f"{x:.2f}" for x in r["load_average_after"])
        out += ["```bash", r["command"], "```", "",
                f"Measured {r['started_utc']} (UTC), commit {r['host']['git_commit'][:12]}, "
                f"{r['elapsed_s']:.0f} s; load average (1, 5, 15 min) {before} before, "
                f"{after} after."]
        if r["quick"]:
            out += ["", "**`--quick`**: short durations, a smoke test of the harness, not "
                    "figures to quote."]
        out.append("")
        if r["result"] is None:
            out += [f"Failed (exit {r['exit_code']}); the last lines of its output:", "", "```"]
            out += r.get("output_tail", []) + ["```"]
            continue
        if r["exit_code"]:
            out += [f"The script exited {r['exit_code']} (see the table).", ""]
        out += b.render(r["result"])
    return "\n".join(out) + "\n"


def load_records(results: Path) -> list[dict]:
    records = []
    for b in BENCHMARKS:
        p = results / f"{b.name}.json"
        if p.exists():
            records.append(json.loads(p.read_text()))
    return records


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", metavar="NAME[,NAME]", help="run only these benchmarks")
    ap.add_argument("--quick", action="store_true", help="short durations (a smoke test)")
    ap.add_argument("--out", type=Path, default=HERE,
                    help="write OUT/RESULTS.md and OUT/results/ (default: benchmarks/)")
    ap.add_argument("--render", action="store_true",
                    help="only write RESULTS.md again from the JSON files")
    ap.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    args = ap.parse_args(argv)
    if args.list:
        for b in BENCHMARKS:
            print(f"{b.name:18} {' '.join(b.command(False))}")
        return 0
    names = [b.name for b in BENCHMARKS]
    if args.only:
        names = [n.strip() for n in args.only.split(",") if n.strip()]
        unknown = [n for n in names if n not in BY_NAME]
        if unknown:
            print(f"report.py: --only: unknown benchmark {', '.join(unknown)} (known: "
                  f"{', '.join(BY_NAME)})", file=sys.stderr)
            return 2
    results = args.out / "results"
    results.mkdir(parents=True, exist_ok=True)
    failed = []
    if not args.render:
        host = host_info()
        for i, name in enumerate(names, 1):
            b = BY_NAME[name]
            print(f"[{i}/{len(names)}] {name}: {' '.join(b.command(args.quick))} ...",
                  end="", flush=True)
            r = run_one(b, args.quick, results, host)
            status = "ok" if r["result"] is not None and not r["exit_code"] else (
                f"exit {r['exit_code']}")
            if status != "ok":
                failed.append(name)
            print(f" {status} in {r['elapsed_s']:.0f} s (load {r['load_average_before'][0]:.2f}"
                  f" -> {r['load_average_after'][0]:.2f})", flush=True)
    (args.out / "RESULTS.md").write_text(render(load_records(results)))
    print(f"wrote {args.out / 'RESULTS.md'} and {results}/")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
