"""The in-process transport: the plant's port and every agent's, wired by direct calls.

The plant's loop (``plant_sim.server.serve_plant``) and each agent's per-cycle step
(``joint_agent.agent.StateHandler``) are those of a distributed run; only the delivery
differs. A state the plant publishes is queued, and the plant's loop delivers the queue on
its own thread (:meth:`InprocPlantPort.pump`, the port :attr:`~InprocPlantPort.drives_loop`):
each state goes to its agent's handler, whose command goes straight to the plant's command
handler. The command that completes a cycle integrates it and publishes the next cycle's
states, which are queued, not delivered from inside that call: the cycles run in a flat
loop, never a recursion.

The payloads are the schema's msgpack bytes, as on Zenoh: the in-process run is the lockstep
distributed run's arithmetic to the bit, by construction.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

from contract.messages import (
    ClearFaultMsg,
    CommandMsg,
    ControlMsg,
    DriveCapabilities,
    ParamMsg,
    ReadyMsg,
    StateMsg,
)
from contract.ports import (
    AgentEvent,
    AgentPortBase,
    CommandHandler,
    PlantEvent,
    PlantPortBase,
)

__all__ = ["InprocBus", "InprocPlantPort", "InprocAgentPort"]

Replier = Callable[[bytes], "bytes | None"]
"""A state handler of this port: it may return its command's bytes (its reply, handed to the
plant's command handler as it returns) rather than put them in its port's outbox."""


class _One(NamedTuple):
    """One joint's queued state (``publish_state_payload``)."""

    k: int
    payload: bytes


class _Unheard:
    """Joint k's state handler while no agent's is set: its states are queued as its port's
    events (``("state", payload)``: ``InprocAgentPort.recv``)."""

    def __init__(self, events: deque[AgentEvent]) -> None:
        self.events = events

    def __call__(self, payload: bytes) -> None:
        self.events.append(("state", payload))


def _ignore(k: int, payload: bytes) -> None:
    """The command handler while the plant has none set: the command is not taken."""


class InprocPlantPort(PlantPortBase):
    """The plant's side (see module doc)."""

    drives_loop = True
    forwards_params = True
    endpoint = "inproc"

    def __init__(self, n: int, capabilities: Sequence[DriveCapabilities] = ()) -> None:
        self.dropped: Counter = Counter()
        self.capabilities = list(capabilities)
        self.command_handler: CommandHandler | None = None
        self.param_handlers: list[Callable[[ParamMsg], Any] | None] = [None] * n
        self.agent_events: list[deque[AgentEvent]] = [deque() for _ in range(n)]
        # each joint's state handler: its agent's, or while there is none, its _Unheard (the
        # pump calls whichever, with no test of its own)
        self.unheard = [_Unheard(events) for events in self.agent_events]
        self.state_handlers: list[Replier] = list(self.unheard)
        # each agent port's outbox (InprocAgentPort.outbox), emptied by the pump
        self.outboxes: list[deque[bytes]] = [deque() for _ in range(n)]
        # the states to deliver: a _One is joint k's state; any other item is a cycle's
        # states, joint 0's first (publish_state_payloads)
        self._states: deque[Any] = deque()
        # a cycle's states, queued as they are: the queue's own append (no frame of the
        # port's own, once a cycle)
        self.publish_state_payloads = self._states.append  # type: ignore[method-assign,assignment]
        self._events: deque[PlantEvent] = deque()
        self.event_queue = self._events  # recv's: the loop asks only when it is not empty

    def on_command(self, handler: CommandHandler | None) -> None:
        self.command_handler = handler

    def publish_state(self, k: int, msg: StateMsg) -> None:
        self._states.append(_One(k, msg.encode()))

    def publish_state_payload(self, k: int, payload: bytes) -> None:
        self._states.append(_One(k, payload))

    def publish_state_payloads(self, payloads: Sequence[bytes]) -> None:
        """Queue a cycle's states as one item (replaced in ``__init__`` by the queue's own
        append, the same step)."""
        self._states.append(payloads)

    def pump(self, until: Callable[[], bool]) -> None:
        """Deliver the queued states, in order, until none is queued or ``until()`` (asked
        before each item: a cycle's states, or one joint's); after each state handler, the
        command it returned, or the commands it put in its port's
        :attr:`InprocAgentPort.outbox`, in order, to the command handler (read once an item:
        it is set before the run and cleared after it, never by a handler)."""
        states, handlers, outboxes = self._states, self.state_handlers, self.outboxes
        popleft = states.popleft
        while states and not until():
            item = popleft()
            if item.__class__ is _One:
                self._deliver(item.k, item.payload)
                continue
            take = self.command_handler or _ignore
            for k, payload in enumerate(item):
                command = handlers[k](payload)
                if command is not None:  # its reply: the command's bytes, returned
                    take(k, command)
                    continue
                out = outboxes[k]
                while out:
                    take(k, out.popleft())

    def _deliver(self, k: int, payload: bytes) -> None:
        """Joint k's one state: to its handler, then its reply or its outbox to the command
        handler (as :meth:`pump` does for each joint of a cycle)."""
        command = self.state_handlers[k](payload)
        take = self.command_handler or _ignore
        if command is not None:  # its reply (see pump)
            take(k, command)
            return
        out = self.outboxes[k]
        while out:
            take(k, out.popleft())

    def send_control(self, kind: str, reason: str = "") -> None:
        payload = ControlMsg(kind, reason).encode()
        for events in self.agent_events:
            events.append(("control", payload))

    def send_param(self, k: int, msg: ParamMsg) -> None:
        handler = self.param_handlers[k]
        if handler is not None:
            handler(msg)

    def recv(self, timeout: float) -> PlantEvent | None:
        """The next ready / clear-fault event (nothing is waited for: in one process, an
        event is queued before the call or never)."""
        return self._events.popleft() if self._events else None

    def put_event(self, event: PlantEvent) -> None:
        self._events.append(event)

    def close(self) -> None:
        self._states.clear()


class InprocAgentPort(AgentPortBase):
    """Joint k's side: its command goes straight to the plant's command handler.

    A state handler that runs in the plant's pump may instead put its command's bytes in
    :attr:`outbox` (``outbox.append``: no call of the port's own per command): the pump hands
    them to the command handler, in order, as soon as that state handler returns."""

    forwards_params = True

    def __init__(self, plant: InprocPlantPort, k: int, joint: str) -> None:
        self.dropped: Counter = Counter()
        self._plant = plant
        self.k = k
        self.joint = joint
        self.outbox: deque[bytes] = plant.outboxes[k]

    def on_state(self, handler: Replier | None) -> None:
        plant = self._plant
        plant.state_handlers[self.k] = plant.unheard[self.k] if handler is None else handler

    def query_capabilities(self, timeout: float) -> DriveCapabilities | None:
        caps = self._plant.capabilities
        return caps[self.k] if self.k < len(caps) else None

    def announce_ready(self, mode: str, pid: int) -> None:
        self._plant.put_event(("ready", self.k, ReadyMsg(self.joint, mode, pid).encode()))

    def clear_fault(self) -> None:
        self._plant.put_event(("clear_fault", self.k, ClearFaultMsg(self.joint).encode()))

    def send_command(self, msg: CommandMsg) -> None:
        self.send_command_payload(msg.encode())

    def send_command_payload(self, payload: bytes) -> None:
        handler = self._plant.command_handler
        if handler is not None:
            handler(self.k, payload)

    def on_param(self, handler: Callable[[ParamMsg], Any]) -> None:
        self._plant.param_handlers[self.k] = handler

    def recv(self, timeout: float) -> AgentEvent | None:
        events = self._plant.agent_events[self.k]
        return events.popleft() if events else None

    def close(self) -> None:
        self.on_state(None)


class InprocBus:
    """The plant's port and one port per joint agent, in this process.

    Parameters
    ----------
    joints : list of str
        Joint names, in model order.
    capabilities : list of DriveCapabilities, optional
        Each drive's, answered by ``query_capabilities``.
    """

    def __init__(self, joints: Sequence[str],
                 capabilities: Sequence[DriveCapabilities] = ()) -> None:
        self.plant = InprocPlantPort(len(joints), capabilities)
        self.agents = [InprocAgentPort(self.plant, k, j) for k, j in enumerate(joints)]
