"""The plant's control loop over a bus (transport-agnostic shell around PlantSimulator).

Clocks (DESIGN section 4):

- ``lockstep``: cycle c is integrated only when every joint's command for cycle c is in;
  the run equals the in-process run to the last bit.
- ``realtime``: cycles start on the wall clock every ``Tc``; commands for cycle c that arrive
  before the cycle's deadline are applied; a joint whose command is late keeps its previous
  command (zero-order hold) and the cycle counts as a deadline miss; commands that arrive after
  their cycle are counted as late and dropped.

The port (``bus.zenoh_transport.ZenohPlantPort`` or the CAN port) calls a command handler
``(joint_index, payload)`` on its bus thread, delivers ``("ready", joint_index, payload)``
events through ``recv(timeout)``, and sends states and start/stop.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

from bus.messages import ClearFaultMsg, CommandMsg, MessageError, ReadyMsg, StateMsg


class PlantRunError(RuntimeError):
    """The distributed run cannot go on (one-line message naming the joint)."""


@dataclass
class BusStats:
    """What the plant measured on the bus."""

    latencies_s: list = field(default_factory=list)
    deadline_misses: int = 0
    late_commands: int = 0
    dropped: Counter = field(default_factory=Counter)
    absences: list = field(default_factory=list)
    readmissions: list = field(default_factory=list)
    fault_clears: list = field(default_factory=list)
    stopped_by_policy: dict | None = None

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
    agent_timeout_s: float = 0.5  # no command for this long (wall): the agent is absent
    fault_policy: str = "continue"  # a latched drive fault: "continue" or "stop" the robot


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


class CommandCollector:
    """Collects one cycle's commands on the bus thread; wakes the plant once, when all are in.

    Each valid command for the open cycle is applied to its drive at once (under the lock);
    the plant closes the cycle before it integrates, so a command that arrives later is counted
    as late and never applied.
    """

    def __init__(self, plant, stats: BusStats, n: int):
        self._plant = plant
        self._stats = stats
        self._n = n
        self._lock = threading.Lock()
        self.done = threading.Event()
        self.cycle = -1
        self.got = [False] * n
        self.pending = 0
        self.present = [True] * n

    def open(self, cycle: int, present) -> None:
        """Open ``cycle``: wait for the joints marked present (absent agents are not waited
        for, their late commands are still applied)."""
        with self._lock:
            self.cycle = cycle
            self.got = [False] * self._n
            self.present = list(present)
            self.pending = sum(self.present)
            self.done.clear()
            if self.pending == 0:
                self.done.set()

    def close(self) -> list[bool]:
        with self._lock:
            self.cycle = -1
            return list(self.got)

    def __call__(self, k: int, payload) -> None:
        """Handle joint k's command: msgpack bytes (Zenoh) or a decoded ``CommandMsg`` (CAN
        ports decode and check frames themselves)."""
        stats = self._stats
        try:
            msg = payload if isinstance(payload, CommandMsg) else CommandMsg.decode(payload)
        except MessageError:
            with self._lock:
                stats.dropped["malformed"] += 1
            return
        with self._lock:
            c = self.cycle
            if msg.cycle != c:
                if c < 0 or msg.cycle < c:
                    stats.late_commands += 1
                    stats.dropped["stale"] += 1
                else:
                    stats.dropped["future"] += 1
                return
            if self.got[k]:
                stats.dropped["duplicate"] += 1
                return
            if self._plant.drives[k].fault:
                self._plant.apply_command(k, msg.mode, msg.value)  # counted by the drive
                stats.dropped["drive_faulted"] += 1
            elif not self._plant.apply_command(k, msg.mode, msg.value):
                stats.dropped["refused_by_drive"] += 1
            self.got[k] = True
            if self.present[k]:
                self.pending -= 1
                if self.pending == 0:
                    self.done.set()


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
    tolerate = realtime or opts.on_missing == "hold"
    drives = plant.drives
    collector = CommandCollector(plant, stats, n)
    present = [True] * n
    last_heard = [time.perf_counter()] * n
    port.on_command(collector)
    port.send_control("start")
    t_start = time.perf_counter()
    publish = port.publish_state
    for c in range(cycles):
        if should_stop():
            break
        q = plant.q.tolist()
        qdot = plant.qdot.tolist()
        cur = plant.current.tolist()
        if not math.isfinite(sum(q) + sum(qdot) + sum(cur)):
            raise PlantRunError(f"the plant diverged at cycle {c} (t = {c * Tc:g} s): "
                                f"q = {q}, q' = {qdot}; the controller is unstable")
        # realtime: cycle 0 is waited for like a lockstep cycle (it absorbs the set-up of the
        # bus routes), the wall clock paces every cycle after it
        rt = realtime and c > 0
        faults = [d.fault for d in drives]
        t = c * Tc
        collector.open(c, present)
        t_sent = time.perf_counter()
        for k in range(n):
            publish(k, StateMsg(c, t, q[k], qdot[k], cur[k], faults[k]))
        timeout = (t_start + c * Tc + opts.realtime_deadline_fraction * Tc - t_sent if rt
                   else opts.cycle_timeout_s)
        complete = collector.done.wait(max(timeout, 0.0))
        now = time.perf_counter()
        stats.latencies_s.append(now - t_sent)
        got = collector.close()
        for k in range(n):
            if got[k]:
                last_heard[k] = now
        if not complete:
            missing = [k for k in range(n) if present[k] and not got[k]]
            if not tolerate:
                raise PlantRunError(
                    f"lockstep: no command from agent(s) {', '.join(joints[k] for k in missing)} "
                    f"for cycle {c} within {opts.cycle_timeout_s:g} s")
            if rt:
                stats.deadline_misses += 1
            stats.dropped["missing"] += len(missing)
            for k in missing:  # held command; an agent silent for long is absent
                if now - last_heard[k] > opts.agent_timeout_s:
                    present[k] = False
                    stats.absences.append({"joint": joints[k], "cycle": c, "t_s": t})
        _handle_events(port, plant, joints, present, last_heard, now, stats)
        recorder.record(q, qdot, cur, [d.command_value for d in drives], faults)
        latched = plant.advance()
        for k in latched:
            if on_fault is not None:
                on_fault(k, plant)
        if latched and opts.fault_policy == "stop":
            plant.stop_all()
            stats.stopped_by_policy = {"joint": joints[latched[0]], "t_s": plant.t}
            recorder.record(*_sample(plant), [d.command_value for d in drives],
                            [d.fault for d in drives])
            break
        if realtime and c == 0:
            t_start = time.perf_counter() - Tc
        if realtime:
            wait = t_start + (c + 1) * Tc - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
    port.on_command(None)
    return stats


def _sample(plant):
    return plant.q.tolist(), plant.qdot.tolist(), plant.current.tolist()


def _handle_events(port, plant, joints, present, last_heard, now, stats) -> None:
    """Between cycles: a ready message from an absent agent re-admits it (restart); a
    clear-fault request re-arms its drive."""
    while (ev := port.recv(0.0)) is not None:
        kind, k, payload = ev
        if kind == "ready" and not present[k]:
            try:
                ReadyMsg.decode(payload)
            except MessageError:
                stats.dropped["malformed"] += 1
                continue
            present[k] = True
            last_heard[k] = now
            stats.readmissions.append({"joint": joints[k], "cycle": plant.cycle,
                                       "t_s": plant.t})
        elif kind == "clear_fault":
            try:
                ClearFaultMsg.decode(payload)
            except MessageError:
                stats.dropped["malformed"] += 1
                continue
            if plant.drives[k].fault:
                plant.drives[k].clear_fault(plant.t)
                stats.fault_clears.append({"joint": joints[k], "cycle": plant.cycle,
                                           "t_s": plant.t})
