"""The plant's control loop over a bus (transport-agnostic shell around PlantSimulator).

Clocks (DESIGN section 4):

- ``lockstep``: cycle c is integrated only when every joint's command for cycle c is in;
  the run equals the in-process run to the last bit.
- ``realtime``: cycles start on the wall clock every ``Tc``; commands for cycle c that arrive
  before the cycle's deadline are applied; a joint whose command is late keeps its previous
  command (zero-order hold) and the cycle counts as a deadline miss; commands that arrive after
  their cycle are counted as late and dropped.

The port (``bus.zenoh_transport.ZenohPlantPort`` or the CAN port) delivers events
``("cmd" | "ready", joint_index, payload)`` and sends states and start/stop.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field

from bus.messages import CommandMsg, MessageError, ReadyMsg, StateMsg


class PlantRunError(RuntimeError):
    """The distributed run cannot go on (one-line message naming the joint)."""


@dataclass
class BusStats:
    """What the plant measured on the bus."""

    latencies_s: list = field(default_factory=list)
    deadline_misses: int = 0
    late_commands: int = 0
    dropped: Counter = field(default_factory=Counter)

    @property
    def dropped_messages(self) -> int:
        return int(sum(self.dropped.values()))


@dataclass(frozen=True)
class LoopOptions:
    """Timing of the plant loop."""

    clock: str = "lockstep"
    start_timeout_s: float = 60.0
    cycle_timeout_s: float = 10.0
    realtime_deadline_fraction: float = 0.8
    on_missing: str = "abort"  # lockstep: "abort" the run, or "hold" the last command


def wait_ready(port, joints, timeout_s: float) -> list[str]:
    """Start barrier: every agent's ReadyMsg (its selected mode) before t = 0."""
    modes: list[str | None] = [None] * len(joints)
    deadline = time.monotonic() + timeout_s
    while any(m is None for m in modes):
        ev = port.recv(deadline - time.monotonic())
        if ev is None:
            missing = [j for j, m in zip(joints, modes) if m is None]
            raise PlantRunError(f"start barrier: no ready message from agent(s) "
                                f"{', '.join(missing)} within {timeout_s:g} s")
        kind, k, payload = ev
        if kind != "ready":
            continue
        try:
            msg = ReadyMsg.decode(payload)
        except MessageError:
            continue
        if msg.joint == joints[k]:
            modes[k] = msg.mode
    return modes  # type: ignore[return-value]


def serve_plant(plant, port, recorder, joints, modes, cycles: int, opts: LoopOptions,
                on_fault=None, should_stop=lambda: False) -> BusStats:
    """Run ``cycles`` control cycles of ``plant`` over ``port``.

    Parameters
    ----------
    plant : PlantSimulator
    port : plant port (see module doc)
    recorder : RunRecorder
    joints, modes : list of str
        Joint names and the mode each agent selected.
    cycles : int
    opts : LoopOptions
    on_fault : callable(joint_index, plant), optional
        Called when a drive latches a watchdog fault.
    should_stop : callable() -> bool
        Polled once per cycle (signals).

    Returns
    -------
    BusStats
    """
    n = len(joints)
    Tc = plant.control_period_s
    stats = BusStats()
    realtime = opts.clock == "realtime"
    drives = plant.drives
    apply = plant.apply_command
    port.send_control("start")
    t_start = time.perf_counter()
    for c in range(cycles):
        if should_stop():
            break
        t_cycle = t_start + c * Tc if realtime else time.perf_counter()
        q = plant.q.tolist()
        qdot = plant.qdot.tolist()
        cur = plant.current.tolist()
        faults = [d.fault for d in drives]
        t = c * Tc
        t_sent = time.perf_counter()
        for k in range(n):
            port.publish_state(k, StateMsg(c, t, q[k], qdot[k], cur[k], faults[k]))
        got = [False] * n
        pending = n
        deadline = (t_cycle + opts.realtime_deadline_fraction * Tc if realtime
                    else t_sent + opts.cycle_timeout_s)
        while pending:
            ev = port.recv(deadline - time.perf_counter())
            if ev is None:
                if realtime:
                    stats.deadline_misses += 1
                    break
                missing = [joints[k] for k in range(n) if not got[k]]
                if opts.on_missing == "hold":
                    stats.dropped["missing"] += len(missing)
                    break
                raise PlantRunError(f"lockstep: no command from agent(s) {', '.join(missing)} "
                                    f"for cycle {c} within {opts.cycle_timeout_s:g} s")
            kind, k, payload = ev
            if kind != "cmd":
                continue
            try:
                msg = CommandMsg.decode(payload)
            except MessageError:
                stats.dropped["malformed"] += 1
                continue
            if msg.cycle != c:
                if msg.cycle < c:
                    stats.late_commands += 1
                    stats.dropped["stale"] += 1
                else:
                    stats.dropped["future"] += 1
                continue
            if got[k]:
                stats.dropped["duplicate"] += 1
                continue
            if not apply(k, msg.mode, msg.value):
                stats.dropped["refused_by_drive"] += 1
            got[k] = True
            pending -= 1
        stats.latencies_s.append(time.perf_counter() - t_sent)
        recorder.record(q, qdot, cur, [d.command_value for d in drives], faults)
        for k in plant.advance():
            if on_fault is not None:
                on_fault(k, plant)
        if realtime:
            wait = t_start + (c + 1) * Tc - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
    return stats
