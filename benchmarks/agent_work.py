"""An agent's own work per cycle in process, warm: ``joint_agent.agent.StateHandler`` fed
encoded states in a loop (decode, checks, law, CommandMsg, encode), with a port whose send
only encodes the command (no Zenoh put), for every joint of a config and every drive mode.

The distributed figure (state in the handler -> put returned, in each agent process of a real
run) is printed by ``benchmarks/lockstep_latency.py``; this one is the same code without the bus
and without the cold caches of a process that sleeps between cycles. ``--cold`` sleeps 0.5 ms
between cycles (as an agent between states does) to show what that costs alone.

    python benchmarks/agent_work.py [--config configs/two_link.toml] [--cycles 20000] [--cold]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from apac.build import build_agent_core, build_drives  # noqa: E402
from apac.config import load_config  # noqa: E402
from contract.messages import CommandMsg, StateMsg  # noqa: E402
from joint_agent.agent import AgentStats, StateHandler  # noqa: E402


class _EncodingPort:
    """send_command encodes the command, as the Zenoh port does before its put."""

    def __init__(self) -> None:
        self.last = b""

    def send_command(self, msg: CommandMsg) -> None:
        self.last = msg.encode()


def measure(config: Path, drive: str | None, cycles: int, cold: bool) -> list[tuple]:
    cfg = load_config(config, drive_kind=drive) if drive else load_config(config)
    drives = build_drives(cfg)
    rows = []
    Tc = cfg.control_period_s
    for j, d in zip(cfg.joints, drives):
        core = build_agent_core(cfg, j, "apac", d.capabilities)
        stats = AgentStats()
        port = _EncodingPort()
        handler = StateHandler(core, port, core.mode, stats)  # type: ignore[arg-type]
        payloads = [StateMsg(c, c * Tc, 0.1 + 1e-5 * c, 0.01, 0.2, 0, c - 1 if c else None)
                    .encode() for c in range(cycles)]
        for p in payloads:
            if cold:
                time.sleep(0.0005)
            handler(p)
        w = stats.work_summary(warmup=min(1000, cycles // 10))
        rows.append((j.name, core.mode, w["p50_us"], w["p99_us"], stats.commands))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "two_link.toml")
    ap.add_argument("--drives", default="torque,current,voltage",
                    help="comma-separated drive modes (the config's own with 'config')")
    ap.add_argument("--cycles", type=int, default=20000)
    ap.add_argument("--cold", action="store_true", help="sleep 0.5 ms between cycles")
    args = ap.parse_args(argv)
    print(f"{'joint':12} {'mode':8} {'p50 us':>7} {'p99 us':>7}  (StateHandler, in process, "
          f"{'cold: 0.5 ms sleep between cycles' if args.cold else 'warm'}, no put)")
    for drive in args.drives.split(","):
        for name, mode, p50, p99, n in measure(args.config, None if drive == "config" else drive,
                                               args.cycles, args.cold):
            print(f"{name:12} {mode:8} {p50:7.1f} {p99:7.1f}  ({n} commands)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
