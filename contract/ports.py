"""What a bus must offer the plant and a joint agent: the two port protocols.

A transport (``bus.registry``) provides a :class:`PlantPort` for the plant and an
:class:`AgentPort` for each joint agent. The plant loop (``plant_sim.server``) and the agent
loop (``joint_agent.agent``) are written against these protocols only; the in-process, Zenoh
and CAN ports implement them, and so do the stand-in ports of the tests. Handlers run on the
port's receive thread (no thread hand-off on the per-cycle path); everything else goes through
``recv``.

One decoding layer: every port hands the plant and the agent the msgpack bytes of the
schema-v1 message (``contract.messages.state_payload``, ``command_payload``) and takes them
back the same way. The Zenoh and in-process ports pass them on as they are; the CAN ports
encode what they assembled from frames (and decode what they are given into frames). The
plant checks a command with one comparison of bytes (``expected_command_value``), the agent
its usual state in one compiled call (``joint_agent.hot``); both count what is malformed.

Optional capabilities are declared, never probed: :class:`PlantPortBase` and
:class:`AgentPortBase` give every one a default (a port that has it overrides the method and
sets the flag), so the loops call them unconditionally or branch on a declared flag.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence, Sized
from typing import Any, Protocol, runtime_checkable

from .messages import CommandMsg, DriveCapabilities, ParamMsg, RunInfoMsg, StateMsg

__all__ = ["CommandHandler", "StateHandler", "PlantEvent", "AgentEvent", "PlantPort",
           "AgentPort", "PlantPortBase", "AgentPortBase"]

CommandHandler = Callable[[int, bytes], None]
"""``handler(joint_index, payload)``: one joint's command payload, on the bus thread."""
StateHandler = Callable[[bytes], None]
"""``handler(payload)``: this joint's state payload of one cycle, on the bus thread."""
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
    forwards_params : bool
        :meth:`send_param` reaches the joint's agent (live gain changes).
    drives_loop : bool
        The port delivers nothing on a thread of its own: the plant's loop calls
        :meth:`pump` to deliver what is queued (the in-process transport).
    event_queue : Sized or None
        Where the port holds the events :meth:`recv` returns, if it holds them in this
        process (the in-process transport): empty, :meth:`recv` has nothing to return, and
        the loop does not ask. None: ask :meth:`recv`.
    """

    dropped: Counter
    endpoint: str
    forwards_params: bool
    drives_loop: bool
    event_queue: Sized | None

    def on_command(self, handler: CommandHandler | None) -> None:
        """Register the command handler (``None`` unregisters)."""

    def publish_state(self, k: int, msg: StateMsg) -> None:
        """Send joint k's state of one cycle."""

    def publish_state_payload(self, k: int, payload: bytes) -> None:
        """Send joint k's state of one cycle, encoded (``contract.messages.state_payload``,
        the bytes of ``msg.encode()``): the plant's loop encodes every joint's state first
        and sends them back to back."""

    def publish_state_payloads(self, payloads: Sequence[bytes]) -> None:
        """Send one cycle's states, encoded: ``payloads[k]`` is joint k's (as
        :meth:`publish_state_payload`, joint by joint, in order)."""

    def send_control(self, kind: str, reason: str = "") -> None:
        """Broadcast ``start`` or ``stop`` to every agent."""

    def send_param(self, k: int, msg: ParamMsg) -> None:
        """Send joint k's agent a live gain change (where :attr:`forwards_params`)."""

    def recv(self, timeout: float) -> PlantEvent | None:
        """The next ready / clear-fault event, or None after ``timeout`` s."""

    def pump(self, until: Callable[[], bool]) -> None:
        """Deliver what is queued on the caller's thread until nothing is queued or
        ``until()`` (where :attr:`drives_loop`; else nothing to do)."""

    def metrics_extra(self) -> dict[str, Any]:
        """Transport-specific entries of ``metrics.json`` (e.g. CAN bus load)."""

    def close(self) -> None:
        """Release the bus."""


@runtime_checkable
class AgentPort(Protocol):
    """One joint agent's side of a bus: its own joint's keys or frames only.

    Attributes
    ----------
    dropped : Counter
        What the port itself dropped, by reason.
    forwards_params : bool
        :meth:`on_param` receives the live gain changes the plant sends.
    """

    dropped: Counter
    forwards_params: bool

    def on_state(self, handler: StateHandler | None) -> None:
        """Register the state handler (``None`` unregisters)."""

    def query_capabilities(self, timeout: float) -> DriveCapabilities | None:
        """Ask the joint's drive what it can do; None after ``timeout`` s."""

    def query_run_info(self, timeout: float = 1.0) -> RunInfoMsg | None:
        """The run the plant serves (its cycles and period); None: not told."""

    def announce_ready(self, mode: str, pid: int) -> None:
        """Tell the plant this agent is set up, with its selected mode."""

    def clear_fault(self) -> None:
        """Ask the joint's drive to clear a latched fault (explicit re-arm)."""

    def send_command(self, msg: CommandMsg) -> None:
        """Send this joint's command of one cycle."""

    def send_command_payload(self, payload: bytes) -> None:
        """Send this joint's command of one cycle, encoded
        (``contract.messages.command_payload``, or the agent's compiled usual cycle)."""

    def on_param(self, handler: Callable[[ParamMsg], Any]) -> None:
        """Receive this joint's live gain changes (where :attr:`forwards_params`)."""

    def recv(self, timeout: float) -> AgentEvent | None:
        """The next control event, or None after ``timeout`` s."""

    def close(self) -> None:
        """Release the bus."""


class PlantPortBase:
    """The defaults of a plant port's optional capabilities (see :class:`PlantPort`).

    A port sends the states' bytes as they are by overriding :meth:`publish_state_payload`;
    by default they are decoded into the message its :meth:`publish_state` sends (a port
    that builds frames from the message's fields). A cycle's states go out joint by joint
    through :meth:`publish_state_payload`, unless the port takes them at once
    (:meth:`publish_state_payloads`: the in-process port queues the cycle as one item)."""

    forwards_params: bool = False
    drives_loop: bool = False
    event_queue: Sized | None = None

    def publish_state(self, k: int, msg: StateMsg) -> None:
        raise NotImplementedError

    def publish_state_payload(self, k: int, payload: bytes) -> None:
        self.publish_state(k, StateMsg.decode(payload))

    def publish_state_payloads(self, payloads: Sequence[bytes]) -> None:
        for k, payload in enumerate(payloads):
            self.publish_state_payload(k, payload)

    def send_param(self, k: int, msg: ParamMsg) -> None:
        raise NotImplementedError(f"{type(self).__name__} forwards no gain changes")

    def pump(self, until: Callable[[], bool]) -> None:
        return None

    def metrics_extra(self) -> dict[str, Any]:
        return {}


class AgentPortBase:
    """The defaults of an agent port's optional capabilities (see :class:`AgentPort`).

    By default a command's bytes are decoded into the message :meth:`send_command` sends,
    the plant's run is not told (``query_run_info`` is None: not checked), and no gain change
    is forwarded."""

    forwards_params: bool = False

    def send_command(self, msg: CommandMsg) -> None:
        raise NotImplementedError

    def send_command_payload(self, payload: bytes) -> None:
        self.send_command(CommandMsg.decode(payload))

    def query_run_info(self, timeout: float = 1.0) -> RunInfoMsg | None:
        return None

    def on_param(self, handler: Callable[[ParamMsg], Any]) -> None:
        raise NotImplementedError(f"{type(self).__name__} forwards no gain changes")
