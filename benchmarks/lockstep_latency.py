"""Lockstep cycle latency over Zenoh against the raw Zenoh round trip, in one run.

Measures, on this machine:

1. the raw Zenoh ping-pong round trip between two processes (``benchmarks/zenoh_pingpong.py``);
2. the floor of a lockstep cycle: the same fan-out to 2 and 6 echo processes that do no work
   (``benchmarks/zenoh_fanout.py``), in each layout: as the scheduler places them; pinned
   (``--spread``: the plant on the first CPU, echo k on CPU (k+1) mod ncpu, the layout of
   ``transport.pin_cpus``); both again with the CPUs' wake-up latency bound to 0 us
   (``transport.cpu_dma_latency_us = 0``: idle CPUs poll instead of halting; where
   ``/dev/cpu_dma_latency`` is writable); with ``--low-latency`` also Zenoh's low-latency
   transport;
3. the lockstep cycle latency (plant publishes every joint's state -> every agent's command is
   in) of ``apac run --transport zenoh`` with 2 agents (two-link) and 6 agents (biped), in the
   same layouts (the config with ``pin_cpus``, ``cpu_dma_latency_us`` or ``low_latency`` set);
4. after each run, the zero-work floor again with the plant's own step of that run: the
   fan-out's plant spins, where the plant integrates, the p50 of the run's ``plant_step_us``
   (the step is outside the measured cycle, but it leaves the bus cold for the next one);
   and the same with the protocol's echoes (``zenoh_fanout.py --protocol``: APAC-bus's own
   state and command payloads, decoded, token attached and checked, without the law and the
   dynamics), the floor of a run of our messages;

and prints p50 / p99 of each with its ratio to the round trip, then one table: every lockstep
run against the floor measured just before it (with the targets 1.2x / 1.3x for p50 and 1.5x
for p99), against the floor with the plant's step and against the protocol's
floor with the plant's step (what is left is the law's and the dynamics'), the zero-work
echo's own time per cycle (callback -> put returned) and the agents' own work per cycle (state
in the handler -> command's put returned, measured in each agent process:
``agent-<joint>.json`` in the run folder), median over the agents of their p50, worst p99, and
in brackets the p50 without the put; "after put": what the agent's compiled usual cycle does
after its put (the next cycle's reference and basis row), p50. ``--json PATH`` also writes the
round trips and the table's rows there as JSON.

``--save-host`` records the default layouts' lockstep p50 (median over the repeats; 2 and 6
agents) as this host's bus cycle figure (``apac.runtime.host.save_bus_cycle``: the user's
cache, with the host's identity), which a real-time ``apac run`` over Zenoh quotes in its
start-up warning when the deadline window is shorter.

    python benchmarks/lockstep_latency.py [--duration 2] [--round-trips 5000] [--repeats 1]
                                          [--floor-cycles 3000] [--low-latency] [--json PATH]
                                          [--save-host]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from zenoh_fanout import measure_fanout  # noqa: E402
from zenoh_pingpong import measure_round_trip  # noqa: E402

from apac.runtime.host import CPU_DMA_LATENCY, save_bus_cycle  # noqa: E402


def config_copy(config: Path, tmp: Path, suffix: str, transport: dict[str, str],
                zenoh: dict[str, str] | None = None) -> Path:
    """The same config with keys set in ``[transport]`` (and ``[transport.zenoh]``), URDFs
    copied along."""
    for urdf in config.parent.glob("*.urdf"):
        (tmp / urdf.name).write_text(urdf.read_text())
    text = config.read_text()
    lines = "".join(f"{k} = {v}\n" for k, v in transport.items())
    if "\n[transport]\n" in text:
        text = text.replace("\n[transport]\n", "\n[transport]\n" + lines, 1)
    elif lines:
        text += "\n[transport]\n" + lines
    if zenoh:
        text += "\n[transport.zenoh]\n" + "".join(f"{k} = {v}\n" for k, v in zenoh.items())
    p = tmp / f"{config.stem}_{suffix}.toml"
    p.write_text(text)
    return p


def qos_writable() -> bool:
    """Whether this process may hold a CPU wake-up bound (``/dev/cpu_dma_latency``)."""
    return os.access(CPU_DMA_LATENCY, os.W_OK)


def lockstep(config: Path, duration: float, out: Path) -> dict:
    cmd = [sys.executable, "-m", "apac.cli", "run", str(config), "--transport", "zenoh",
           "--duration", str(duration), "--out", str(out), "--no-plots", "--no-progress"]
    subprocess.run(cmd, check=True, timeout=600, stdout=subprocess.DEVNULL)
    m = json.loads((out / "metrics.json").read_text())
    m["agent_work"] = [json.loads(p.read_text())["work"] for p in sorted(out.glob("agent-*.json"))]
    return m


def work_text(works: list[dict]) -> str:
    """The agents' own work per cycle (measured in each agent): median over the agents of
    their p50, the worst agent's p50 and p99, and the same without the put."""
    w = [x for x in works if x.get("cycles")]
    if not w:
        return "agent own work: not reported"
    p50 = sorted(x["p50_us"] for x in w)
    c50 = sorted(x["compute_p50_us"] for x in w)
    return (f"agent own work p50 {p50[len(p50) // 2]:.1f} (worst {p50[-1]:.1f}) p99 "
            f"{max(x['p99_us'] for x in w):.0f} us; without the put p50 "
            f"{c50[len(c50) // 2]:.1f} us")


def layouts(tmp: Path, low_latency: bool) -> list[tuple[int, str, Path, dict, float]]:
    """(agents, label, config, fan-out keywords, p50 goal) of every measured layout."""
    two, biped = ROOT / "configs" / "two_link.toml", ROOT / "configs" / "biped6.toml"
    cases = [(2, "two_link", two, {}, 1.2), (6, "biped6", biped, {}, 1.3)]
    if low_latency:
        cases += [(n, f"{name}, low_latency",
                   config_copy(cfg, tmp, "lowlatency", {}, {"low_latency": "true"}),
                   {"low_latency": True}, goal) for n, name, cfg, _, goal in cases[:2]]
    cases += [(n, f"{name}, pinned", config_copy(cfg, tmp, "pinned", {"pin_cpus": "true"}),
               {"spread": True}, goal) for n, name, cfg, _, goal in cases[:2]]
    if qos_writable():
        cases += [(n, f"{name}, wake 0 us",
                   config_copy(cfg, tmp, "wake0", {"cpu_dma_latency_us": "0"}),
                   {"cpu_dma_latency_us": 0}, goal) for n, name, cfg, _, goal in cases[:2]]
        cases += [(n, f"{name}, pinned, wake 0 us",
                   config_copy(cfg, tmp, "pinned_wake0",
                               {"pin_cpus": "true", "cpu_dma_latency_us": "0"}),
                   {"spread": True, "cpu_dma_latency_us": 0}, goal)
                  for n, name, cfg, _, goal in cases[:2]]
    else:
        print(f"(no 'wake 0 us' layouts: {CPU_DMA_LATENCY} is not writable by this user)")
    return cases


def floor_label(n: int, kw: dict, plant_us: float = 0.0, protocol: bool = False) -> str:
    words = {"spread": "pinned", "low_latency": "low_latency", "cpu_dma_latency_us": "wake 0 us"}
    text = (f"floor: fan-out to {n} {'protocol ' if protocol else ''}echoes"
            + "".join(f", {words[k]}" for k in kw))
    return text + (f" + plant step {plant_us:.0f} us" if plant_us else "")


def _measure_layouts(args: argparse.Namespace, line: Any) -> list[tuple]:
    """Each layout's zero-work floor, lockstep run, floor with the run's plant step and
    protocol floor with it, printed as they come; the summary rows."""
    summary = []
    with tempfile.TemporaryDirectory() as tmp:
        cases = layouts(Path(tmp), args.low_latency)
        for rep in range(args.repeats):
            for n, name, cfg, kw, goal in cases:
                f = measure_fanout(n, args.floor_cycles, **kw)
                own = (f" (echo's own time p50 {f['echo_own_p50_us']:.1f} us)"
                       if "echo_own_p50_us" in f else "")
                line(floor_label(n, kw), f, own)
                m = lockstep(cfg, args.duration, Path(tmp) / f"{cfg.stem}-run{rep}")
                lat = m["cycle_latency_us"]
                step = (m.get("plant_step_us") or {}).get("p50") or 0.0
                held = ("" if "cpu_dma_latency_us" not in kw or
                        m.get("cpu_dma_latency_us") == 0 else "; wake bound NOT held")
                line(f"lockstep, {n} agents ({name})",
                     {"p50_us": lat["p50"], "p99_us": lat["p99"]},
                     f"   ({m['cycles']} cycles, wall {m['wall_s']:.1f} s; plant step p50 "
                     f"{step:.0f} us; {work_text(m['agent_work'])}{held})")
                fs = measure_fanout(n, args.floor_cycles, plant_us=step, **kw)
                line(floor_label(n, kw, step), fs)
                fp = measure_fanout(n, args.floor_cycles, plant_us=step, protocol=True, **kw)
                line(floor_label(n, kw, step, protocol=True), fp,
                     f" (echo's own time p50 {fp['echo_own_p50_us']:.1f} us)"
                     if "echo_own_p50_us" in fp else "")
                summary.append((rep + 1, name, f, fs, fp, lat, goal, m["agent_work"], n))
    return summary


def _report(summary: list[tuple]) -> list[dict]:
    """The summary table, printed, and its rows for the JSON."""
    print()
    print(f"{'run':3} {'lockstep / its floor':30} {'floor p50':>9} {'p50':>6} {'ratio':>6} "
          f"{'goal':>5} {'floor p99':>9} {'p99':>6} {'ratio':>6} {'goal':>5} "
          f"{'+step p50/p99':>13} {'ratios':>10} {'protocol+step':>13} {'ratios':>10} "
          f"{'echo own':>8} {'agent own p50/p99 (no put)':>27} {'after put':>9}")
    rows = []
    for rep, name, f, fs, fp, lat, goal, works, n_agents in summary:

        def against(floor: dict, lat: dict = lat) -> str:
            """A floor's p50/p99 and the lockstep run's ratios to them."""
            return (f"{floor['p50_us']:6.0f}/{floor['p99_us']:<6.0f} "
                    f"{lat['p50'] / floor['p50_us']:4.2f}/{lat['p99'] / floor['p99_us']:<4.2f}")

        w = [x for x in works if x.get("cycles")]
        wp = sorted(x["p50_us"] for x in w)
        cp = sorted(x["compute_p50_us"] for x in w)
        agent = (f"{wp[len(wp) // 2]:7.1f} / {max(x['p99_us'] for x in w):5.0f} "
                 f"({cp[len(cp) // 2]:.1f})") if w else "-"
        ap_ = sorted(x.get("after_put_p50_us", 0.0) for x in w)
        after = f"{ap_[len(ap_) // 2]:9.1f}" if w else f"{'-':>9}"
        print(f"{rep:<3} {name:30} {f['p50_us']:9.0f} {lat['p50']:6.0f} "
              f"{lat['p50'] / f['p50_us']:6.2f} {goal:5.1f} {f['p99_us']:9.0f} "
              f"{lat['p99']:6.0f} {lat['p99'] / f['p99_us']:6.2f} {1.5:5.1f} "
              f"{against(fs)} {against(fp)} "
              f"{f.get('echo_own_p50_us', float('nan')):8.1f} {agent:>27} {after}", flush=True)
        rows.append({
            "run": rep, "layout": name, "agents": n_agents,
            "lockstep_p50_us": lat["p50"], "lockstep_p99_us": lat["p99"],
            "floor_p50_us": f["p50_us"], "floor_p99_us": f["p99_us"],
            "ratio_p50": lat["p50"] / f["p50_us"], "ratio_p99": lat["p99"] / f["p99_us"],
            "target_p50": goal, "target_p99": 1.5,
            "floor_step_p50_us": fs["p50_us"], "ratio_step_p50": lat["p50"] / fs["p50_us"],
            "protocol_step_p50_us": fp["p50_us"],
            "ratio_protocol_step_p50": lat["p50"] / fp["p50_us"],
            "echo_own_p50_us": f.get("echo_own_p50_us"),
            "agent_own_p50_us": wp[len(wp) // 2] if w else None,
            "agent_own_p99_us": max(x["p99_us"] for x in w) if w else None,
            "agent_compute_p50_us": cp[len(cp) // 2] if w else None,
            "agent_after_put_p50_us": ap_[len(ap_) // 2] if w else None})
    return rows


def host_figure(rows: list[dict]) -> dict[int, float]:
    """Agents -> the median lockstep p50 [us] of the default layouts (as the scheduler places
    the processes, no wake-up bound): the figure ``--save-host`` records."""
    by_n: dict[int, list[float]] = {}
    for r in rows:
        if r["layout"] in ("two_link", "biped6"):
            by_n.setdefault(r["agents"], []).append(r["lockstep_p50_us"])
    return {n: sorted(v)[len(v) // 2] for n, v in by_n.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=2.0, help="simulated seconds per run")
    ap.add_argument("--round-trips", type=int, default=5000)
    ap.add_argument("--floor-cycles", type=int, default=3000,
                    help="cycles of each zero-work and protocol floor measurement")
    ap.add_argument("--repeats", type=int, default=1,
                    help="floor / lockstep pairs per configuration (printed per run)")
    ap.add_argument("--low-latency", action="store_true",
                    help="also the layouts with Zenoh's low-latency transport")
    ap.add_argument("--json", type=Path, metavar="PATH",
                    help="also write the round trips and the rows as JSON")
    ap.add_argument("--save-host", action="store_true",
                    help="record the default layouts' p50 as this host's bus cycle figure")
    args = ap.parse_args(argv)
    print("raw Zenoh round trip ...", flush=True)
    rt = measure_round_trip(args.round_trips)
    rt_ll = measure_round_trip(args.round_trips, lowlatency=True)
    base = rt["p50_us"]
    print(f"{'what':52} {'p50 us':>8} {'p99 us':>8} {'p50/RTT':>8} {'p99/RTT':>8}")

    def line(label: str, r: dict, tail: str = "") -> None:
        print(f"{label:52} {r['p50_us']:8.0f} {r['p99_us']:8.0f} {r['p50_us'] / base:8.2f} "
              f"{r['p99_us'] / base:8.2f}{tail}", flush=True)

    line("raw round trip (2 processes)", rt)
    line("raw round trip, low_latency", rt_ll)
    summary = _measure_layouts(args, line)
    rows = _report(summary)
    if args.json:
        args.json.write_text(json.dumps({
            "duration_s": args.duration, "repeats": args.repeats,
            "round_trip_p50_us": rt["p50_us"], "round_trip_p99_us": rt["p99_us"],
            "round_trip_low_latency_p50_us": rt_ll["p50_us"],
            "round_trip_low_latency_p99_us": rt_ll["p99_us"], "rows": rows}, indent=1))
    if args.save_host:
        figure = host_figure(rows)
        path = save_bus_cycle(figure)
        print("recorded this host's bus cycle (lockstep p50): "
              + ", ".join(f"{n} agents {v:.0f} us" for n, v in sorted(figure.items()))
              + f" in {path}")


if __name__ == "__main__":
    main()
