"""The joint agent's loop over a bus (transport-agnostic shell around JointAgentCore).

The port (``bus.zenoh.ports.ZenohAgentPort`` or the CAN port) calls a state handler on
its bus thread for every state of this joint, delivers ``("control", payload)`` events through
``recv(timeout)``, and sends commands and readiness. Malformed or stale
messages are counted and dropped, never applied.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from contract.errors import RunError
from contract.messages import CommandMsg, ControlMsg, MessageError, StateMsg

if TYPE_CHECKING:
    from contract.ports import AgentEvent, AgentPort

    from .core import JointAgentCore


_clock_ns = time.perf_counter_ns


class AgentRunError(RunError):
    """The agent cannot go on (one-line message)."""


WORK_SAMPLES = 1 << 20
"""At most this many per-cycle work times are kept (the first ones: 8 MB of ints)."""


@dataclass
class AgentStats:
    """What the agent counted.

    ``work_ns`` holds the agent's own work of each cycle it answered, in ns: from the
    state's arrival in the handler to the return of its command's send (decode, checks, law,
    encode, put), measured in this process (the first :data:`WORK_SAMPLES` cycles)."""

    commands: int = 0
    dropped: Counter = field(default_factory=Counter)
    last_cycle: int = -1
    work_ns: list = field(default_factory=list)
    compute_ns: list = field(default_factory=list)  # the same, up to the send (no put)

    def work_summary(self, warmup: int = 100) -> dict[str, Any]:
        """p50 / p90 / p99 / max of the own work per cycle in us, after ``warmup`` cycles;
        ``compute_p50_us`` / ``compute_p99_us``: the same without the send (the put)."""
        n = len(self.work_ns)
        skip = warmup if n > warmup else 0
        w = sorted(self.work_ns[skip:])
        if not w:
            return {"cycles": 0}
        u = sorted(self.compute_ns[skip:])

        def pct(x: list, p: float) -> float:
            return float(x[min(len(x) - 1, int(round(p / 100 * (len(x) - 1))))]) / 1e3

        return {"cycles": len(w), "warmup": skip, "p50_us": pct(w, 50), "p90_us": pct(w, 90),
                "p99_us": pct(w, 99), "max_us": w[-1] / 1e3, "compute_p50_us": pct(u, 50),
                "compute_p99_us": pct(u, 99)}


class StateHandler:
    """Joint k's per-cycle work, run on the bus thread for every state sample: decode, check,
    step the law, send the command (no thread hand-off on the hot path)."""

    def __init__(self, core: JointAgentCore, port: AgentPort, mode: str, stats: AgentStats,
                 on_cycle: Callable[[int], Any] | None = None) -> None:
        self.core = core
        self.port = port
        self.mode = mode
        self.stats = stats
        self.on_cycle = on_cycle
        self.lock = threading.Lock()
        self.last_time = time.monotonic()
        self.error: BaseException | None = None

    def max_step(self, now: float) -> int:
        """How far the cycle may move forward since the last accepted state: two, plus 1.5 per
        control period of wall time that has passed (the cycles a real-time plant ran, or a
        lockstep plant held, while this agent heard nothing). A forged state far in the
        future is counted (``cycle_jump``) and dropped (docs/DESIGN.md section 4).

        The allowance grows faster than the plant's clock (1.5 cycles per period): an accepted
        state that arrived late, followed by one of a later cycle on time (a cycle lost in
        between), would otherwise keep every following state one step beyond the allowance,
        for ever."""
        return 2 + math.ceil(1.5 * (now - self.last_time) / self.core.control_period_s)

    def __call__(self, payload: bytes | StateMsg) -> None:
        """Handle one state: msgpack bytes (Zenoh) or a ``StateMsg`` (CAN ports assemble it
        from the cycle's frames)."""
        t0 = _clock_ns()
        stats = self.stats
        with self.lock:
            now = time.monotonic()
            try:
                st = payload if isinstance(payload, StateMsg) else StateMsg.decode(payload)
            except MessageError:
                stats.dropped["malformed"] += 1
                return
            if st.cycle <= stats.last_cycle:
                stats.dropped["stale"] += 1
                return
            if stats.last_cycle >= 0 and st.cycle > stats.last_cycle + self.max_step(now):
                stats.dropped["cycle_jump"] += 1  # never applied: it would freeze lockstep
                return
            try:
                value = self.core.step(st.cycle, st.q, st.qdot, st.current, st.fault,
                                       st.applied_cycle)
            except Exception as exc:  # noqa: BLE001 - reported by the main thread
                self.error = exc
                return
            stats.last_cycle = st.cycle
            self.last_time = now
            if not math.isfinite(value):  # a diverged law never reaches the bus
                stats.dropped["nonfinite_command"] += 1
                return
            t1 = _clock_ns()
            self.port.send_command(CommandMsg(st.cycle, self.mode, value))
            stats.commands += 1
            work = stats.work_ns
            if len(work) < WORK_SAMPLES:
                work.append(_clock_ns() - t0)
                stats.compute_ns.append(t1 - t0)
            if self.on_cycle is not None:
                self.on_cycle(st.cycle)


def run_agent(core: JointAgentCore, port: AgentPort, mode: str, pid: int,
              start_timeout_s: float = 60.0, state_timeout_s: float = 30.0,
              on_cycle: Callable[[int], Any] | None = None,
              should_stop: Callable[[], bool] = lambda: False,
              stats: AgentStats | None = None,
              on_started: Callable[[], Any] | None = None) -> AgentStats:
    """Serve joint ``core.name`` until the plant says stop.

    Parameters
    ----------
    core : JointAgentCore
    port : agent port (see module doc)
    mode : str
        The selected mode (announced in the ready message, sent with every command).
    pid : int
        This process's id (for the plant's supervision and logs).
    start_timeout_s, state_timeout_s : float
        How long to wait for the start, and then between states.
    on_cycle : callable(cycle), optional
        Called after each command is sent (checkpoints), on the bus thread.
    should_stop : callable() -> bool
        Polled by the main thread (signals).
    stats : AgentStats, optional
        Counters to update (a fresh one by default).
    on_started : callable(), optional
        Called once the first command is out (a resumed agent re-arms its drive there).

    Returns
    -------
    AgentStats

    Raises
    ------
    AgentRunError
        No start or no state from the plant in time.
    """
    stats = stats or AgentStats()
    handler = StateHandler(core, port, mode, stats, on_cycle)
    port.on_state(handler)
    try:
        deadline = time.monotonic() + start_timeout_s
        next_announce = 0.0
        while stats.last_cycle < 0:  # start barrier: announce until the plant starts
            now = time.monotonic()
            if should_stop():
                return stats
            if now >= deadline:
                raise AgentRunError(f"agent {core.name}: no start from the plant within "
                                    f"{start_timeout_s:g} s")
            if now >= next_announce:
                port.announce_ready(mode, pid)
                next_announce = now + 0.1
            ev = port.recv(min(0.1, deadline - now))
            if ev is not None and _is_stop(ev, stats):
                return stats
            if ev is not None and ev[0] == "control":
                break
        if on_started is not None:
            on_started()
        while True:
            ev = port.recv(0.2)
            if handler.error is not None:
                raise AgentRunError(f"agent {core.name}: control law failed: {handler.error}")
            if ev is not None and _is_stop(ev, stats):
                return stats
            if should_stop():
                return stats
            if time.monotonic() - handler.last_time > state_timeout_s:
                raise AgentRunError(f"agent {core.name}: no state from the plant for "
                                    f"{state_timeout_s:g} s")
    finally:
        port.on_state(None)


def _is_stop(ev: AgentEvent, stats: AgentStats) -> bool:
    kind, payload = ev
    if kind != "control":
        return False
    try:
        return ControlMsg.decode(payload).kind == "stop"
    except MessageError:
        stats.dropped["malformed"] += 1
        return False
