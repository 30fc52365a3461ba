"""The distributed plant's own work a lockstep cycle, without the bus: its command
handler fed one command payload per joint (``CommandCollector``: decode, checks, the drive's
``accept``), and, on the last one, the step between two cycles (``_Cycles.finish``: the
bookkeeping, the MCAP row, the integration; ``_Cycles.begin``: the sample, the states encoded
and handed to the port). The port is a stub that keeps the payloads. Warm, and cold (a sleep
between cycles, as the plant waits for its agents); per cycle, p50 in us; ``--profile``
prints where a warm cycle's time goes.

    python benchmarks/plant_step.py [--config configs/biped6.toml] [--cycles 4000] [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from apac.build import build_model, build_plant, select_mode  # noqa: E402
from apac.config import load_config  # noqa: E402
from apac.telemetry import RunRecorder  # noqa: E402
from contract.messages import command_payload  # noqa: E402
from contract.ports import PlantPortBase  # noqa: E402
from plant_sim.server import BusStats, LoopOptions, _Cycles  # noqa: E402


class _Port(PlantPortBase):
    """Keeps the last payload of each joint (what the Zenoh port would put)."""

    def __init__(self, n: int) -> None:
        self.sent: list[bytes] = [b""] * n
        self.dropped: Counter = Counter()

    def publish_state_payload(self, k: int, payload: bytes) -> None:
        self.sent[k] = payload

    def publish_state(self, k: int, msg: Any) -> None:
        self.sent[k] = msg.encode()

    def recv(self, timeout: float) -> None:
        return None


def measure(config: Path, cycles: int, sleep_s: float, profile: bool = False) -> list[float]:
    cfg = load_config(config)
    plant = build_plant(cfg, build_model(cfg))
    n = len(cfg.joints)
    modes = [select_mode(j.mode, d.capabilities) for j, d in zip(cfg.joints, plant.drives)]
    refs = [j.make_reference() for j in cfg.joints]
    recorder = RunRecorder(cfg.joint_names, refs, cfg.control_period_s, cycles + 1,
                           None, cfg.telemetry.flush_cycles)
    port = _Port(n)
    run = _Cycles(plant, port, recorder, cfg.joint_names, cycles, LoopOptions(),
                  stats=BusStats(), modes=modes)
    times: list[float] = []
    clock = time.perf_counter_ns
    payloads = [[command_payload(c, modes[k], 0.0) for k in range(n)] for c in range(cycles)]

    def on_complete(cycle: int) -> None:
        run.finish(True, deadline_miss=False)
        if not run.finished:
            run.begin(cycle + 1)

    run.collector.on_complete = on_complete
    collector = run.collector
    run.begin(0)
    prof = cProfile.Profile() if profile else None
    if prof is not None:
        prof.enable()
    for c in range(cycles - 1):
        if sleep_s:
            time.sleep(sleep_s)
        t0 = clock()
        for k in range(n):
            collector(k, payloads[c][k])
        times.append((clock() - t0) / 1e3)
    if prof is not None:
        prof.disable()
        pstats.Stats(prof).sort_stats("tottime").print_stats(18)
    return times[len(times) // 10:]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "biped6.toml")
    ap.add_argument("--cycles", type=int, default=4000)
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args(argv)
    if args.profile:
        measure(args.config, args.cycles, 0.0, profile=True)
        return 0
    for label, sleep in (("warm", 0.0), ("cold (0.5 ms sleeps)", 0.0005)):
        t = sorted(measure(args.config, args.cycles, sleep))
        print(f"{args.config.stem:10s} {label:22s} p50 {statistics.median(t):7.1f} us  "
              f"p90 {t[len(t) * 9 // 10]:7.1f} us  (N commands in, the step, N states out)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
