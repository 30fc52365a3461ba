"""Does a config survive the held commands of a real-time bus? (in process, seeded, fast)

A real-time run holds a joint's previous command when its new one misses the deadline, and
on a shared machine the misses come in bursts (a pause of the machine makes every joint miss
a few cycles in a row). This script replays that in process: every cycle each agent computes
its command from the cycle's state as usual, but the drive applies it only if it is "on
time"; a miss leaves the drive's previous command in force (and the next state tells the
agent so, as on the bus: its adaptation skips that step). Misses are drawn per joint
(independent, probability ``--misses``) plus machine-wide bursts (a burst starts with
probability ``--bursts`` per cycle and lasts 1 + Exp(``--burst-mean``) cycles for every
joint). Prints, per seed, the rms tracking error of the second half (deg) or the cycle the
plant diverged at, and the run without misses for reference.

    python benchmarks/held_commands.py configs/two_link_1khz.toml [--seeds 3] [--duration 10]

The default miss model (1 % independent + 0.4 %/cycle bursts of mean 4) gives about 2.4 %
missed commands, in bursts like those seen in ``apac run configs/two_link_1khz.toml --clock
realtime`` on a 2-vCPU VM.
"""

from __future__ import annotations

import argparse
import math
import random
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from apac.build import build_agent_core, build_plant, resolve_modes  # noqa: E402
from apac.config import load_config  # noqa: E402


def run_with_holds(config, seed: int, misses: float, bursts: float, burst_mean: float,
                   duration_s: float | None = None, controller: str = "apac") -> dict:
    """One in-process run in which commands are held as on a real-time bus.

    Returns
    -------
    dict
        ``rms_deg`` (list, second half; None if the plant diverged), ``diverged_at`` (cycle
        or None), ``missed`` (commands held) and ``commands`` (commands computed).
    """
    cfg = load_config(config, duration_s=duration_s)
    plant = build_plant(cfg)
    caps = [d.capabilities for d in plant.drives]
    modes = resolve_modes(cfg, caps)
    agents = [build_agent_core(cfg, j, controller, caps[k]) for k, j in enumerate(cfg.joints)]
    rng = random.Random(seed)
    n = len(agents)
    burst = [0] * n
    errors = np.zeros((cfg.cycles, n))
    missed = 0
    for c in range(cfg.cycles):
        q, qdot, cur = plant.q.tolist(), plant.qdot.tolist(), plant.current.tolist()
        if not math.isfinite(sum(q) + sum(qdot)) or max(map(abs, q)) > 100.0:
            return {"rms_deg": None, "diverged_at": c, "missed": missed, "commands": c * n}
        if bursts and rng.random() < bursts:  # a machine pause: every joint misses a while
            length = 1 + int(rng.expovariate(1.0 / burst_mean))
            burst = [max(b, length) for b in burst]
        t = c * cfg.control_period_s
        for k, agent in enumerate(agents):
            # the drive reports which cycle's command it applied (a held one: no adaptation)
            value = agent.step(c, q[k], qdot[k], cur[k], 0, plant.drives[k].command_cycle)
            late = burst[k] > 0 or (misses and rng.random() < misses)
            burst[k] = max(burst[k] - 1, 0)
            if late:
                missed += 1  # the drive keeps its previous command
            else:
                plant.apply_command(k, modes[k], value)
            errors[c, k] = q[k] - agent.reference.sample(t)[0]
        plant.advance()
    half = np.degrees(errors[cfg.cycles // 2:])
    return {"rms_deg": np.sqrt((half ** 2).mean(axis=0)).tolist(), "diverged_at": None,
            "missed": missed, "commands": cfg.cycles * n}


def _text(r: dict) -> str:
    if r["rms_deg"] is None:
        return f"DIVERGED at cycle {r['diverged_at']}"
    held = 100 * r["missed"] / r["commands"]
    return "/".join(f"{x:.4f}" for x in r["rms_deg"]) + f" deg ({held:.1f} % held)"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("configs", nargs="+")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=None, help="simulated s (config's)")
    ap.add_argument("--misses", type=float, default=0.01)
    ap.add_argument("--bursts", type=float, default=0.004)
    ap.add_argument("--burst-mean", type=float, default=4.0)
    ap.add_argument("--controller", choices=("apac", "pd"), default="apac")
    args = ap.parse_args(argv)
    failed = 0
    for config in args.configs:
        clean = run_with_holds(config, 0, 0.0, 0.0, 1.0, args.duration, args.controller)
        print(f"{config}: no misses: {_text(clean)}", flush=True)
        for seed in range(args.seeds):
            r = run_with_holds(config, seed, args.misses, args.bursts, args.burst_mean,
                               args.duration, args.controller)
            failed += r["rms_deg"] is None
            print(f"  seed {seed}: {_text(r)}", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
