"""Real-time deadline misses of the plant against the zero-work paced echo, interleaved.

Runs, alternately, ``--runs`` times each:

- ``apac run CONFIG --clock realtime`` over Zenoh (default ``configs/two_link_1khz.toml``: 2
  agents, 1 kHz, 10 s: 10,000 cycles), whose ``metrics.json`` gives the deadline misses and
  the cycles run;
- ``python benchmarks/zenoh_fanout.py --n N --rate R --cycles C``: the same fan-out to N echo
  processes that do no work, paced by the plant's real-time rule, with N the config's joints
  (one agent process each) and R its control rate, C the cycles of a plant run;

- with ``--worked-echo`` (on by default; ``--no-worked-echo`` leaves it out), the same paced
  echo doing the run's own work: APAC-bus's state and command messages (``--protocol``), each
  echo spinning for one agent's law step, the plant spinning for its own step and telemetry
  after each close; each part is timed alone in process once, before the runs
  (``realtime_factor.parts_of``, CPU time). Where the apac run misses about as many
  deadlines as this echo and more than the zero-work one, the work itself (the law, the
  plant's step) is what the host cannot fit in the window, not the way it is run;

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
             work: dict | None = None) -> dict:
    """One paced echo: zero-work, or (``work``) the run's own work (``measured_work``)."""
    w = work or {}
    r = measure_fanout(n, cycles, rate_hz=rate, cpu_dma_latency_us=wake_us,
                       protocol=bool(work), work_us=w.get("echo_spin_us", 0.0),
                       plant_us=w.get("plant_step_us", 0.0))
    return {"misses": r["deadline_misses"], "cycles": cycles,
            "fraction": r["deadline_misses"] / cycles, "p50_us": r["p50_us"],
            "p99_us": r["p99_us"], "overruns": r["overruns"]}


def measured_work(config: Path, n: int, tmp: Path) -> dict:
    """The run's own work a cycle, each part timed alone in process (CPU time, best of 3;
    ``realtime_factor.parts_of``): one agent's law step (what an agent does beyond the
    messages a protocol echo decodes and sends), the plant's step and the loop thread's
    telemetry (what the plant does beyond encoding and sending the states)."""
    _, us, _ = parts_of(str(config.resolve()), None, 3, tmp, cycles=2000)
    plant_us, agents_us, telemetry_us = us[0], us[1], us[2]
    return {"echo_spin_us": agents_us / n, "plant_step_us": plant_us + telemetry_us,
            "writer_process_us": us[3]}


def main(argv: list[str] | None = None) -> int:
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
    args = ap.parse_args(argv)
    wake = args.cpu_dma_latency
    n, config_rate = config_agents_and_rate(args.config)
    rate = args.rate or config_rate
    cycles = int(round(args.duration * rate))
    plant, echo, worked = [], [], []
    echo_what = f"zero-work paced {n}-echo"
    print(f"{args.config.name}: {n} agents at {config_rate:g} Hz, {args.duration:g} s a run; "
          f"echo: {n} processes at {rate:g} Hz, {cycles} cycles", flush=True)
    print(f"{'run':4} {'what':26} {'misses':>7} {'cycles':>7} {'miss %':>7} {'p50 us':>7} "
          f"{'p99 us':>7}  notes", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        config = args.config if wake is None else config_copy(
            args.config, Path(tmp), "wake", {"cpu_dma_latency_us": str(wake)})
        work = measured_work(config, n, Path(tmp)) if args.worked_echo else None
        if work:
            print(f"the run's own work a cycle, timed alone: an agent's law "
                  f"{work['echo_spin_us']:.1f} us, the plant's step and telemetry "
                  f"{work['plant_step_us']:.1f} us (the MCAP writer process "
                  f"{work['writer_process_us']:.1f} us, not in the echo)", flush=True)
        for i in range(args.runs):
            e = echo_run(n, cycles, rate, wake)
            echo.append(e)
            print(f"{i + 1:<4} {echo_what:26} {e['misses']:7d} {e['cycles']:7d} "
                  f"{100 * e['fraction']:7.2f} {e['p50_us']:7.0f} {e['p99_us']:7.0f}  "
                  f"overruns {e['overruns']}", flush=True)
            if work:
                w = echo_run(n, cycles, rate, wake, work)
                worked.append(w)
                print(f"{i + 1:<4} {'echo doing the run work':26} {w['misses']:7d} "
                      f"{w['cycles']:7d} {100 * w['fraction']:7.2f} {w['p50_us']:7.0f} "
                      f"{w['p99_us']:7.0f}  overruns {w['overruns']}", flush=True)
            p = plant_run(config, args.duration, Path(tmp) / f"run{i}", args.extra.split())
            plant.append(p)
            work = " ".join(f"{w:.0f}" for w in p["agent_work_p50_us"])
            print(f"{i + 1:<4} {'apac run --clock realtime':26} {p['misses']:7d} "
                  f"{p['cycles']:7d} {100 * p['fraction']:7.2f} {p['p50_us'] or 0:7.0f} "
                  f"{p['p99_us'] or 0:7.0f}  {p['outcome']} (exit {p['exit']}), overruns "
                  f"{p['overruns']}, pauses {p['pauses']}, agent own work p50 [{work}] us",
                  flush=True)
    pm = statistics.median(p["fraction"] for p in plant)
    em = statistics.median(e["fraction"] for e in echo)
    print(f"median miss fraction: apac run {100 * pm:.2f} %, zero-work {n}-echo {100 * em:.2f} %, "
          f"ratio {pm / em if em else float('inf'):.2f}  (goal: <= 1)")
    wm = statistics.median(w["fraction"] for w in worked) if worked else None
    if wm is not None:
        print(f"median miss fraction of the echo doing the run's work: {100 * wm:.2f} % "
              f"(apac run / it: {pm / wm if wm else float('inf'):.2f})")
    plant_p50 = statistics.median(p["p50_us"] or 0 for p in plant)
    echo_p50 = statistics.median(e["p50_us"] for e in echo)
    print(f"median cycle p50: apac run {plant_p50:.0f} us, echo {echo_p50:.0f} us")
    if args.json:
        args.json.write_text(json.dumps({
            "config": args.config.name, "agents": n, "echoes": n, "duration_s": args.duration,
            "rate_hz": rate,
            "cpu_dma_latency_us": wake, "plant": plant, "echo": echo,
            "work": work, "worked_echo": worked, "median_miss_fraction_worked_echo": wm,
            "median_miss_fraction_plant": pm, "median_miss_fraction_echo": em,
            "ratio": pm / em if em else None, "median_p50_us_plant": plant_p50,
            "median_p50_us_echo": echo_p50}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
