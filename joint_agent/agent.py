"""The joint agent's loop over a bus (transport-agnostic shell around JointAgentCore).

The port (``bus.zenoh_transport.ZenohAgentPort`` or the CAN port) delivers events
``("state" | "control", payload)`` and sends commands and readiness. Malformed or stale
messages are counted and dropped, never applied.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass, field

from bus.messages import CommandMsg, ControlMsg, MessageError, StateMsg


class AgentRunError(RuntimeError):
    """The agent cannot go on (one-line message)."""


@dataclass
class AgentStats:
    """What the agent counted."""

    commands: int = 0
    dropped: Counter = field(default_factory=Counter)
    last_cycle: int = -1


def run_agent(core, port, mode: str, pid: int, start_timeout_s: float = 60.0,
              state_timeout_s: float = 30.0, on_cycle=None, should_stop=lambda: False,
              stats: AgentStats | None = None) -> AgentStats:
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
        How long to wait for the start, and then for each state.
    on_cycle : callable(cycle), optional
        Called after each command is sent (checkpoints).
    should_stop : callable() -> bool
        Polled between messages (signals).
    stats : AgentStats, optional
        Counters to update (a fresh one by default).

    Returns
    -------
    AgentStats

    Raises
    ------
    AgentRunError
        No start or no state from the plant in time.
    """
    stats = stats or AgentStats()
    started = False
    deadline = time.monotonic() + start_timeout_s
    next_announce = 0.0
    pending_state = None
    while not started:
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
        if ev is None:
            continue
        kind, payload = ev
        if kind == "control":
            try:
                ctl = ControlMsg.decode(payload)
            except MessageError:
                stats.dropped["malformed"] += 1
                continue
            if ctl.kind == "stop":
                return stats
            started = True
        elif kind == "state":  # the first state overtook the start message
            started = True
            pending_state = payload
    step = core.step
    send = port.send_command
    while True:
        if pending_state is not None:
            ev, pending_state = ("state", pending_state), None
        else:
            ev = port.recv(state_timeout_s)
        if ev is None:
            if should_stop():
                return stats
            raise AgentRunError(f"agent {core.name}: no state from the plant for "
                                f"{state_timeout_s:g} s")
        kind, payload = ev
        if kind == "state":
            try:
                st = StateMsg.decode(payload)
            except MessageError:
                stats.dropped["malformed"] += 1
                continue
            if st.cycle <= stats.last_cycle:
                stats.dropped["stale"] += 1
                continue
            value = step(st.cycle, st.q, st.qdot, st.current)
            if not math.isfinite(value):  # a diverged law never reaches the bus
                stats.dropped["nonfinite_command"] += 1
                stats.last_cycle = st.cycle
                continue
            send(CommandMsg(st.cycle, mode, value))
            stats.commands += 1
            stats.last_cycle = st.cycle
            if on_cycle is not None:
                on_cycle(st.cycle)
        elif kind == "control":
            try:
                ctl = ControlMsg.decode(payload)
            except MessageError:
                stats.dropped["malformed"] += 1
                continue
            if ctl.kind == "stop":
                return stats
        if should_stop():
            return stats
