"""An agent's own work per cycle in process, warm: ``joint_agent.agent.StateHandler`` fed
encoded states in a loop (decode, checks, law, CommandMsg, encode), with a port whose send
only encodes the command (no Zenoh put), for every joint of a config and every drive mode.

The distributed figure (state in the handler -> put returned, in each agent process of a real
run) is printed by ``benchmarks/lockstep_latency.py``; this one is the same code without the bus
and without the cold caches of a process that sleeps between cycles. ``--cold`` sleeps 0.5 ms
between cycles (as an agent between states does) to show what that costs alone.

``--put``: the same loop through the agent's real Zenoh port (``ZenohAgentPort``: the command
put with its session token, to a subscriber in another process that counts what it gets), so
the figure is the agent's own work of a lockstep run ("state in the callback -> command's put
returned"), warm, in one agent. ``--json PATH`` also writes the rows there as JSON.

    python benchmarks/agent_work.py [--config configs/two_link.toml] [--cycles 20000] [--cold]
                                    [--put] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import subprocess  # noqa: E402

from apac.build import build_agent_core, build_drives  # noqa: E402
from apac.config import load_config  # noqa: E402
from contract.messages import CommandMsg, StateMsg  # noqa: E402
from joint_agent.agent import AgentStats, StateHandler  # noqa: E402


class _EncodingPort:
    """Each send encodes the command (or takes its bytes), as the Zenoh port does before its
    put."""

    def __init__(self) -> None:
        self.last = b""

    def send_command(self, msg: CommandMsg) -> None:
        self.last = msg.encode()

    def send_command_payload(self, payload: bytes) -> None:
        self.last = payload


_SUBSCRIBER = """
import os, sys, time
from bus.zenoh.session import open_session
s = open_session(connect=[sys.argv[1]])
n = [0]
sub = s.declare_subscriber(sys.argv[2], lambda smp: n.__setitem__(0, n[0] + 1))
print("ready", flush=True)
sys.stdin.readline()
time.sleep(0.5)  # the last commands in flight
print(n[0], flush=True)
os._exit(0)
"""


class _ZenohPort:
    """The agent's Zenoh port with a command subscriber in another process (``--put``)."""

    def __init__(self, robot: str, joint: str) -> None:
        from bus.zenoh.ports import ZenohAgentPort
        from bus.zenoh.session import endpoint, free_tcp_port, key

        ep = endpoint(free_tcp_port())
        self.port = ZenohAgentPort(robot, joint, listen=[ep])
        self.child = subprocess.Popen([sys.executable, "-c", _SUBSCRIBER, ep,
                                       key(robot, joint, "cmd")], cwd=ROOT, text=True,
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        assert self.child.stdout is not None
        self.child.stdout.readline()
        time.sleep(1.0)  # the subscriber's interest reaches this Zenoh session
        self.send_command = self.port.send_command
        self.send_command_payload = self.port.send_command_payload

    def bare_put_us(self, n: int = 5000) -> float:
        """p50 of a bare put of a command's bytes (the port's ``send_command_payload``: the put
        with the token, on the same publisher): the floor under the agent's work with the put
        (the bus's own cost on this host)."""
        data = CommandMsg(0, "torque", 1.0).encode()
        send, clock = self.port.send_command_payload, time.perf_counter_ns
        times = []
        for _ in range(n):
            t = clock()
            send(data)
            times.append(clock() - t)
        times.sort()
        return times[n // 2] / 1e3

    def close(self) -> int:
        """Stop the subscriber; returns how many commands it received."""
        try:
            out, _ = self.child.communicate("\n", timeout=30)
            return int(out.split()[-1])
        finally:
            if self.child.poll() is None:
                self.child.kill()
            self.port.session.close()


def measure(config: Path, drive: str | None, cycles: int, cold: bool,
            put: bool = False) -> list[tuple]:
    cfg = load_config(config, drive_kind=drive) if drive else load_config(config)
    drives = build_drives(cfg)
    rows = []
    Tc = cfg.control_period_s
    for j, d in zip(cfg.joints, drives):
        core = build_agent_core(cfg, j, "apac", d.capabilities)
        stats = AgentStats()
        port: _EncodingPort | _ZenohPort = (_ZenohPort(cfg.robot, j.name) if put
                                            else _EncodingPort())
        handler = StateHandler(core, port, core.mode, stats)  # type: ignore[arg-type]
        payloads = [StateMsg(c, c * Tc, 0.1 + 1e-5 * c, 0.01, 0.2, 0, c - 1 if c else None)
                    .encode() for c in range(cycles)]
        for p in payloads:
            if cold:
                time.sleep(0.0005)
            handler(p)
        w = stats.work_summary(warmup=min(1000, cycles // 10))
        bare = port.bare_put_us() if isinstance(port, _ZenohPort) else 0.0
        received = port.close() if isinstance(port, _ZenohPort) else stats.commands
        rows.append((j.name, core.mode, w["p50_us"], w["p99_us"], stats.commands, received,
                     w["compute_p50_us"], bare))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "two_link.toml")
    ap.add_argument("--drives", default="torque,current,voltage",
                    help="comma-separated drive modes (the config's own with 'config')")
    ap.add_argument("--cycles", type=int, default=20000)
    ap.add_argument("--cold", action="store_true", help="sleep 0.5 ms between cycles")
    ap.add_argument("--put", action="store_true",
                    help="send through the agent's Zenoh port to a subscriber process")
    ap.add_argument("--json", type=Path, metavar="PATH", help="also write the rows as JSON")
    args = ap.parse_args(argv)
    out = []
    print(f"{'joint':12} {'mode':8} {'p50 us':>7} {'p99 us':>7}  (StateHandler, in process, "
          f"{'cold: 0.5 ms sleep between cycles' if args.cold else 'warm'}, "
          f"{'Zenoh put to a subscriber process' if args.put else 'no put'})")
    for drive in args.drives.split(","):
        for name, mode, p50, p99, n, got, compute, bare in measure(
                args.config, None if drive == "config" else drive, args.cycles, args.cold,
                args.put):
            extra = (f", {got} received; p50 before the put {compute:.1f} us, a bare put of "
                     f"the same bytes {bare:.1f} us") if args.put else ""
            print(f"{name:12} {mode:8} {p50:7.1f} {p99:7.1f}  ({n} commands{extra})",
                  flush=True)
            out.append({"config": args.config.name, "drive": drive, "joint": name,
                        "mode": str(mode), "p50_us": p50, "p99_us": p99,
                        "compute_p50_us": compute, "commands": n, "received": got,
                        "bare_put_us": bare if args.put else None, "cold": args.cold,
                        "put": args.put, "cycles": args.cycles})
    if args.json:
        args.json.write_text(json.dumps({"rows": out}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
