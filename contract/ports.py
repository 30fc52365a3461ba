"""What a bus must offer the plant and a joint agent: the two port protocols.

A transport (``bus.registry``) provides a :class:`PlantPort` for the plant process and an
:class:`AgentPort` for each joint agent. The plant loop (``plant_sim.server``) and the agent
loop (``joint_agent.agent``) are written against these protocols only; the Zenoh and CAN ports
implement them, and so do the stand-in ports of the tests. Handlers run on the port's receive
thread (no thread hand-off on the per-cycle path); everything else goes through ``recv``.

Payloads: a handler gets either the message's msgpack bytes (the Zenoh ports pass them on
undecoded, the handler decodes and counts what is malformed) or an already decoded and
checked message (the CAN ports assemble messages from frames).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

from .messages import CommandMsg, DriveCapabilities, StateMsg

__all__ = ["CommandHandler", "StateHandler", "PlantEvent", "AgentEvent", "PlantPort",
           "AgentPort"]

CommandHandler = Callable[[int, "bytes | CommandMsg"], None]
"""``handler(joint_index, payload)``: one joint's command, on the bus thread."""
StateHandler = Callable[["bytes | StateMsg"], None]
"""``handler(payload)``: this joint's state of one cycle, on the bus thread."""
PlantEvent = tuple[str, int, bytes]
"""``("ready" | "clear_fault", joint_index, msgpack payload)``."""
AgentEvent = tuple[str, Any]
"""``("control", msgpack payload)``, or ``("state", payload)`` while no handler is set."""


@runtime_checkable
class PlantPort(Protocol):
    """The plant's side of a bus: every drive's endpoint.

    Attributes
    ----------
    dropped : Counter
        What the port itself dropped, by reason (malformed frames, wrong node, ...).
    endpoint : str
        Where agents reach it (a Zenoh endpoint, ``interface:channel``), for the logs.
    """

    dropped: Counter
    endpoint: str

    def on_command(self, handler: CommandHandler | None) -> None:
        """Register the command handler (``None`` unregisters)."""

    def publish_state(self, k: int, msg: StateMsg) -> None:
        """Send joint k's state of one cycle.

        A port may also offer ``publish_state_payload(k, payload)``: the same state already
        encoded (the bytes of ``msg.encode()``, ``contract.messages.state_payload``, without
        the message object); the plant's loop then encodes every joint's state first and
        sends them back to back."""

    def send_control(self, kind: str, reason: str = "") -> None:
        """Broadcast ``start`` or ``stop`` to every agent."""

    def recv(self, timeout: float) -> PlantEvent | None:
        """The next ready / clear-fault event, or None after ``timeout`` s."""

    def metrics_extra(self) -> dict[str, Any]:
        """Transport-specific entries of ``metrics.json`` (e.g. CAN bus load)."""

    def close(self) -> None:
        """Release the bus."""


@runtime_checkable
class AgentPort(Protocol):
    """One joint agent's side of a bus: its own joint's keys or frames only.

    A port may also offer ``send_command_payload(payload)``: the command's bytes as they are
    (``contract.messages.command_payload``, the bytes of ``CommandMsg(...).encode()``),
    without the message object; the agent's loop uses it when it is there.
    """

    dropped: Counter

    def on_state(self, handler: StateHandler | None) -> None:
        """Register the state handler (``None`` unregisters)."""

    def query_capabilities(self, timeout: float) -> DriveCapabilities | None:
        """Ask the joint's drive what it can do; None after ``timeout`` s."""

    def announce_ready(self, mode: str, pid: int) -> None:
        """Tell the plant this agent is set up, with its selected mode."""

    def clear_fault(self) -> None:
        """Ask the joint's drive to clear a latched fault (explicit re-arm)."""

    def send_command(self, msg: CommandMsg) -> None:
        """Send this joint's command of one cycle."""

    def recv(self, timeout: float) -> AgentEvent | None:
        """The next control event, or None after ``timeout`` s."""

    def close(self) -> None:
        """Release the bus."""
