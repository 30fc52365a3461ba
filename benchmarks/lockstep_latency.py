"""Lockstep cycle latency over Zenoh against the raw Zenoh round trip, in one run.

Measures, on this machine:

1. the raw Zenoh ping-pong round trip between two processes (``benchmarks/zenoh_pingpong.py``);
2. the floor of a lockstep cycle: the same fan-out to 2 and 6 echo processes that do no work
   (``benchmarks/zenoh_fanout.py``), in three layouts: as the scheduler places them, with
   Zenoh's low-latency transport, and pinned (``--spread``: the plant on the first CPU, echo
   k on CPU (k+1) mod ncpu, the layout of ``transport.pin_cpus``);
3. the lockstep cycle latency (plant publishes every joint's state -> every agent's command is
   in) of ``apac run --transport zenoh`` with 2 agents (two-link) and 6 agents (biped), in the
   same three layouts (the config with ``low_latency`` or ``pin_cpus`` set);

and prints p50 / p99 of each with its ratio to the round trip, then one table: every lockstep
run against the floor measured just before it (the ratios of issue 14, goals 1.2x / 1.3x for
p50 and 1.5x for p99), the zero-work echo's own time per cycle (callback -> put returned) and
the agents' own work per cycle (state in the handler -> command's put returned, measured in
each agent process: ``agent-<joint>.json`` in the run folder), median over the agents of their
p50, worst p99, and in brackets the p50 without the put; "after put": what the agent's
compiled usual cycle does after its put (the next cycle's reference and basis row), p50.

    python benchmarks/lockstep_latency.py [--duration 2] [--round-trips 5000] [--repeats 1]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from zenoh_fanout import measure_fanout  # noqa: E402
from zenoh_pingpong import measure_round_trip  # noqa: E402


def low_latency_copy(config: Path, tmp: Path) -> Path:
    """The same config with ``[transport.zenoh] low_latency = true`` (URDFs copied along)."""
    for urdf in config.parent.glob("*.urdf"):
        (tmp / urdf.name).write_text(urdf.read_text())
    p = tmp / (config.stem + "_lowlatency.toml")
    p.write_text(config.read_text() + "\n[transport.zenoh]\nlow_latency = true\n")
    return p


def pinned_copy(config: Path, tmp: Path) -> Path:
    """The same config with ``[transport] pin_cpus = true`` (URDFs copied along)."""
    for urdf in config.parent.glob("*.urdf"):
        (tmp / urdf.name).write_text(urdf.read_text())
    text = config.read_text()
    if "\n[transport]\n" in text:
        text = text.replace("\n[transport]\n", "\n[transport]\npin_cpus = true\n", 1)
    else:
        text += "\n[transport]\npin_cpus = true\n"
    p = tmp / (config.stem + "_pinned.toml")
    p.write_text(text)
    return p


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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=2.0, help="simulated seconds per run")
    ap.add_argument("--round-trips", type=int, default=5000)
    ap.add_argument("--repeats", type=int, default=1,
                    help="floor / lockstep pairs per configuration (printed per run)")
    args = ap.parse_args(argv)
    print("raw Zenoh round trip ...", flush=True)
    rt = measure_round_trip(args.round_trips)
    rt_ll = measure_round_trip(args.round_trips, lowlatency=True)
    base = rt["p50_us"]
    print(f"{'what':40} {'p50 us':>8} {'p99 us':>8} {'p50/RTT':>8} {'p99/RTT':>8}")
    for label, r in (("raw round trip (2 processes)", rt),
                     ("raw round trip, low_latency", rt_ll)):
        print(f"{label:40} {r['p50_us']:8.0f} {r['p99_us']:8.0f} {r['p50_us'] / base:8.2f} "
              f"{r['p99_us'] / base:8.2f}", flush=True)
    summary = []
    with tempfile.TemporaryDirectory() as tmp:
        two, biped = ROOT / "configs" / "two_link.toml", ROOT / "configs" / "biped6.toml"
        cases = [(2, "two_link", two, {}, 1.2), (6, "biped6", biped, {}, 1.3),
                 (2, "two_link, low_latency", low_latency_copy(two, Path(tmp)),
                  {"low_latency": True}, 1.2),
                 (6, "biped6, low_latency", low_latency_copy(biped, Path(tmp)),
                  {"low_latency": True}, 1.3),
                 (2, "two_link, pinned", pinned_copy(two, Path(tmp)), {"spread": True}, 1.2),
                 (6, "biped6, pinned", pinned_copy(biped, Path(tmp)), {"spread": True}, 1.3)]
        for rep in range(args.repeats):
            for n, name, cfg, kw, goal in cases:
                f = measure_fanout(n, 3000, **kw)
                own = (f" (echo's own time p50 {f['echo_own_p50_us']:.1f} us)"
                       if "echo_own_p50_us" in f else "")
                flabel = f"floor: fan-out to {n} echoes" + "".join(
                    f", {k.replace('spread', 'pinned')}" for k in kw)
                print(f"{flabel:40} "
                      f"{f['p50_us']:8.0f} {f['p99_us']:8.0f} {f['p50_us'] / base:8.2f} "
                      f"{f['p99_us'] / base:8.2f}{own}", flush=True)
                m = lockstep(cfg, args.duration, Path(tmp) / f"{cfg.stem}-run{rep}")
                lat = m["cycle_latency_us"]
                label = f"lockstep, {n} agents ({name})"
                print(f"{label:40} {lat['p50']:8.0f} {lat['p99']:8.0f} {lat['p50'] / base:8.2f} "
                      f"{lat['p99'] / base:8.2f}   ({m['cycles']} cycles, wall "
                      f"{m['wall_s']:.1f} s; {work_text(m['agent_work'])})", flush=True)
                summary.append((rep + 1, name, f, lat, goal, m["agent_work"]))
    print()
    print(f"{'run':3} {'lockstep / its floor':24} {'floor p50':>9} {'p50':>6} {'ratio':>6} "
          f"{'goal':>5} {'floor p99':>9} {'p99':>6} {'ratio':>6} {'goal':>5} "
          f"{'echo own':>8} {'agent own p50/p99 (no put)':>27} {'after put':>9}")
    for rep, name, f, lat, goal, works in summary:
        w = [x for x in works if x.get("cycles")]
        wp = sorted(x["p50_us"] for x in w)
        cp = sorted(x["compute_p50_us"] for x in w)
        agent = (f"{wp[len(wp) // 2]:7.1f} / {max(x['p99_us'] for x in w):5.0f} "
                 f"({cp[len(cp) // 2]:.1f})") if w else "-"
        ap = sorted(x.get("after_put_p50_us", 0.0) for x in w)
        after = f"{ap[len(ap) // 2]:9.1f}" if w else f"{'-':>9}"
        print(f"{rep:<3} {name:24} {f['p50_us']:9.0f} {lat['p50']:6.0f} "
              f"{lat['p50'] / f['p50_us']:6.2f} {goal:5.1f} {f['p99_us']:9.0f} "
              f"{lat['p99']:6.0f} {lat['p99'] / f['p99_us']:6.2f} {1.5:5.1f} "
              f"{f.get('echo_own_p50_us', float('nan')):8.1f} {agent:>27} {after}", flush=True)


if __name__ == "__main__":
    main()
