"""Real-time deadline misses of the plant against the zero-work paced echo, interleaved.

Runs, alternately, ``--runs`` times each:

- ``apac run CONFIG --clock realtime`` over Zenoh (default ``configs/two_link_1khz.toml``: 2
  agents, 1 kHz, 10 s: 10,000 cycles), whose ``metrics.json`` gives the deadline misses and
  the cycles run;
- ``python benchmarks/zenoh_fanout.py --n N --rate R --cycles C``: the same fan-out to N echo
  processes that do no work, paced by the plant's real-time rule, with N the config's joints
  (one agent process each) and R its control rate, C the cycles of a plant run;

- with ``--worked-echo`` (on by default; ``--no-worked-echo`` leaves it out), after each apac
  run the same paced echo doing that run's work: each echo spinning for what the run's agents'
  own work (state in -> command put, p50, median over the agents) adds to the zero-work
  echo's own time just measured, the plant spinning for its own step and telemetry after each
  close (timed alone in process once, before the runs: ``realtime_factor.parts_of``, CPU
  time). Where the apac run misses about as many deadlines as this echo and more than the
  zero-work one, the work itself (the agents', the plant's) is what the host cannot fit in
  the window, not the way it is run;

and prints every run's miss fraction, cycle p50 / p99 and outcome, then the medians and their
ratio. A diverged or aborted real-time run counts with the misses of the cycles it ran.

    python benchmarks/realtime_misses.py [--runs 5] [--duration 10] [--config ...]
                                         [--cpu-dma-latency 0]
    python benchmarks/realtime_misses.py --config configs/biped6_1khz.toml   # 6 agents

``--cpu-dma-latency US`` holds that CPU wake-up latency bound on both sides (the config's
``transport.cpu_dma_latency_us``, and the echo's measurement): 0 keeps idle CPUs polling.
``--rate HZ`` paces the echo at another rate than the config's. ``--json PATH`` also writes
every run and the medians there as JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from lockstep_latency import config_copy  # noqa: E402
from realtime_factor import parts_of  # noqa: E402
from zenoh_fanout import measure_fanout  # noqa: E402


def plant_run(config: Path, duration: float, out: Path, extra: list[str]) -> dict:
    """One real-time ``apac run``: misses, cycles, latency and outcome from metrics.json."""
    cmd = [sys.executable, "-m", "apac.cli", "run", str(config), "--transport", "zenoh",
           "--clock", "realtime", "--duration", str(duration), "--out", str(out),
           "--no-plots", "--no-progress", *extra]
    proc = subprocess.run(cmd, timeout=600, stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL, check=False)
    m = json.loads((out / "metrics.json").read_text())
    lat = m.get("cycle_latency_us") or {}
    try:  # the cycles actually run (a diverged run stops early)
        cycles = int(np.load(out / "cycle_latency_s.npy").size)
    except OSError:
        cycles = int(m["cycles"])
    work = []
    for p in sorted(out.glob("agent-*.json")):
        w = json.loads(p.read_text()).get("work", {})
        if w.get("cycles"):
            work.append(w["p50_us"])
    misses = int(m.get("deadline_misses") or 0)
    return {"misses": misses, "cycles": cycles, "fraction": misses / max(cycles, 1),
            "p50_us": lat.get("p50"), "p99_us": lat.get("p99"), "outcome": m.get("outcome"),
            "exit": proc.returncode, "pauses": m.get("paused_cycles"),
            "overruns": m.get("overruns"),
            "agent_work_p50_us": work}


def config_agents_and_rate(config: Path) -> tuple[int, float]:
    """The agent processes of a config (one per joint) and its control rate [Hz]."""
    from apac.config import load_config

    cfg = load_config(config)
    return len(cfg.joints), 1.0 / cfg.control_period_s


def echo_run(n: int, cycles: int, rate: float, wake_us: int | None = None,
             spin_us: float = 0.0, plant_us: float = 0.0) -> dict:
    """One paced echo: zero-work, or each echo spinning ``spin_us`` before it answers and the
    plant ``plant_us`` after each close (the echo doing the run's work)."""
    r = measure_fanout(n, cycles, rate_hz=rate, cpu_dma_latency_us=wake_us, work_us=spin_us,
                       plant_us=plant_us)
    return {"misses": r["deadline_misses"], "cycles": cycles,
            "fraction": r["deadline_misses"] / cycles, "p50_us": r["p50_us"],
            "p99_us": r["p99_us"], "overruns": r["overruns"], "spin_us": spin_us,
            "plant_us": plant_us, "echo_own_p50_us": r.get("echo_own_p50_us")}


def plant_work(config: Path, tmp: Path) -> dict:
    """The plant's own work a cycle beyond sending the states, timed alone in process (CPU
    time, best of 3; ``realtime_factor.parts_of``): its step and the loop thread's
    telemetry; and the MCAP writer process's (another process, not spun by the echo)."""
    _, us, _ = parts_of(str(config.resolve()), None, 3, tmp, cycles=2000)
    return {"plant_step_us": us[0] + us[2], "writer_process_us": us[3]}


def worked_spin(run: dict, echo: dict) -> float:
    """What an agent's own work (state in -> command put, its p50, median over the agents) adds
    to a zero-work echo's own time (callback in -> put returned, its p50) in the same
    sitting."""
    own = [w for w in run["agent_work_p50_us"] if w]
    return max(statistics.median(own) - (echo.get("echo_own_p50_us") or 0.0), 0.0) if own \
        else 0.0


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--duration", type=float, default=10.0, help="simulated s per plant run")
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "two_link_1khz.toml")
    ap.add_argument("--rate", type=float, default=None,
                    help="echo rate [Hz] (default: the config's control rate)")
    ap.add_argument("--extra", default="", help="more `apac run` arguments (one string)")
    ap.add_argument("--cpu-dma-latency", type=int, default=None, metavar="US",
                    help="hold this CPU wake-up bound [us] in both (0: idle CPUs poll)")
    ap.add_argument("--json", type=Path, metavar="PATH",
                    help="also write every run and the medians as JSON")
    ap.add_argument("--worked-echo", action=argparse.BooleanOptionalAction, default=True,
                    help="also run the paced echo doing the run's own work (module doc)")
    return ap


def _line(i: int, what: str, r: dict, notes: str) -> None:
    print(f"{i:<4} {what:26} {r['misses']:7d} {r['cycles']:7d} {100 * r['fraction']:7.2f} "
          f"{r['p50_us'] or 0:7.0f} {r['p99_us'] or 0:7.0f}  {notes}", flush=True)


def series(args: argparse.Namespace, n: int, rate: float, cycles: int, tmp: Path) -> dict:
    """The interleaved runs: each time a zero-work echo, an apac run and (``--worked-echo``)
    the echo doing that run's work."""
    wake = args.cpu_dma_latency
    plant, echo, worked = [], [], []
    config = args.config if wake is None else config_copy(
        args.config, tmp, "wake", {"cpu_dma_latency_us": str(wake)})
    run_work = plant_work(config, tmp) if args.worked_echo else None
    if run_work:
        print(f"the plant's own work a cycle, timed alone: its step and telemetry "
              f"{run_work['plant_step_us']:.1f} us (the MCAP writer process "
              f"{run_work['writer_process_us']:.1f} us, not in the echo)", flush=True)
    for i in range(1, args.runs + 1):
        e = echo_run(n, cycles, rate, wake)
        echo.append(e)
        _line(i, f"zero-work paced {n}-echo", e,
              f"overruns {e['overruns']}, own p50 {e['echo_own_p50_us'] or 0:.0f} us")
        p = plant_run(config, args.duration, tmp / f"run{i}", args.extra.split())
        plant.append(p)
        own = " ".join(f"{w:.0f}" for w in p["agent_work_p50_us"])
        _line(i, "apac run --clock realtime", p,
              f"{p['outcome']} (exit {p['exit']}), overruns {p['overruns']}, pauses "
              f"{p['pauses']}, agent own work p50 [{own}] us")
        if run_work:
            w = echo_run(n, cycles, rate, wake, worked_spin(p, e), run_work["plant_step_us"])
            worked.append(w)
            _line(i, "echo doing the run work", w,
                  f"overruns {w['overruns']}, echo spin {w['spin_us']:.1f} us, plant spin "
                  f"{w['plant_us']:.1f} us")
    return {"plant": plant, "echo": echo, "work": run_work, "worked_echo": worked}


def medians(r: dict, n: int) -> dict:
    """The medians of the runs, printed and returned."""
    pm = statistics.median(p["fraction"] for p in r["plant"])
    em = statistics.median(e["fraction"] for e in r["echo"])
    print(f"median miss fraction: apac run {100 * pm:.2f} %, zero-work {n}-echo {100 * em:.2f} %, "
          f"ratio {pm / em if em else float('inf'):.2f}  (goal: <= 1)")
    worked = r["worked_echo"]
    wm = statistics.median(w["fraction"] for w in worked) if worked else None
    if wm is not None:
        print(f"median miss fraction of the echo doing the run's work: {100 * wm:.2f} % "
              f"(apac run / it: {pm / wm if wm else float('inf'):.2f})")
    plant_p50 = statistics.median(p["p50_us"] or 0 for p in r["plant"])
    echo_p50 = statistics.median(e["p50_us"] for e in r["echo"])
    print(f"median cycle p50: apac run {plant_p50:.0f} us, echo {echo_p50:.0f} us")
    return {"median_miss_fraction_worked_echo": wm, "median_miss_fraction_plant": pm,
            "median_miss_fraction_echo": em, "ratio": pm / em if em else None,
            "median_p50_us_plant": plant_p50, "median_p50_us_echo": echo_p50}


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    n, config_rate = config_agents_and_rate(args.config)
    rate = args.rate or config_rate
    cycles = int(round(args.duration * rate))
    print(f"{args.config.name}: {n} agents at {config_rate:g} Hz, {args.duration:g} s a run; "
          f"echo: {n} processes at {rate:g} Hz, {cycles} cycles", flush=True)
    print(f"{'run':4} {'what':26} {'misses':>7} {'cycles':>7} {'miss %':>7} {'p50 us':>7} "
          f"{'p99 us':>7}  notes", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        r = series(args, n, rate, cycles, Path(tmp))
    m = medians(r, n)
    if args.json:
        args.json.write_text(json.dumps({
            "config": args.config.name, "agents": n, "echoes": n, "duration_s": args.duration,
            "rate_hz": rate, "cpu_dma_latency_us": args.cpu_dma_latency, **r, **m}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
