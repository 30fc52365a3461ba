"""The moteus logic of the vendor ports: the emulated servos and our client (no I/O).

:class:`MoteusDrives` is the plant's side (one :class:`~bus.can.moteus.codec.MoteusServo`
per joint), :class:`MoteusClient` one agent's side; :mod:`bus.can.vendor_ports` runs them on
a python-can bus. Frames in, actions and frames out: a frame out is the argument tuple of
:meth:`bus.can.shell.CanShell._send` (``arbitration_id, data, fd, extended``).

Every cycle: the client sends its command with a query (reply bit); its servo replies once
per published state: at once when a state not yet replied to is there, else when the next
state is published, so query / response paces the clients in lockstep. Start: any frame of
the client (its first query) is its drive's "ready".
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import can

from contract.messages import StateMsg

from ..errors import CanFrameError
from ..vendor_run import RUN_FRAME_ID, Action, Reading
from . import codec as mt

__all__ = ["MoteusDrives", "MoteusClient", "QUERY_RETRY_TICKS"]

QUERY_RETRY_TICKS = 3  # a moteus query unanswered for this many run ticks is sent again
IDENTITY_QUERY = {mt.MODEL_NUMBER: mt.INT32, mt.FIRMWARE_VERSION: mt.INT32,
                  mt.REGISTER_MAP_VERSION: mt.INT32}


class MoteusDrives:
    """Every joint's emulated moteus.

    Parameters
    ----------
    nodes : sequence of int
        Each joint's moteus id.
    torque_constants : sequence of float or None
        Each drive's torque constant.
    """

    fd = True
    protocol = "moteus"

    def __init__(self, nodes: Sequence[int], torque_constants: Sequence[float | None]) -> None:
        n = len(nodes)
        self.nodes = list(nodes)
        self.by_node = {node: k for k, node in enumerate(self.nodes)}
        self.servos = [mt.MoteusServo(node, torque_constants[k])
                       for k, node in enumerate(self.nodes)]
        self.pending: list[dict[int, int] | None] = [None] * n  # a query waiting for a state
        self.published = [-1] * n  # the cycle of each servo's last state
        self.replied = [-1] * n  # the cycle of each servo's last state reply

    def _index(self, node: int) -> int:
        k = self.by_node.get(node)
        if k is None:
            raise CanFrameError("wrong_node", f"frame for node {node}; the drives are nodes "
                                              f"{sorted(self.by_node)}")
        return k

    def _reply(self, k: int, reads: dict[int, int]) -> tuple[Any, ...]:
        data = self.servos[k].reply(reads)
        return (mt.command_id(mt.HOST_ID, self.nodes[k], reply=False), data, True, True)

    def on_message(self, msg: can.Message, started: bool) -> list[Action]:
        """The actions of one received frame (``started``: the first tick was sent)."""
        if msg.is_remote_frame:
            raise CanFrameError("remote_frame", "moteus uses no remote frames")
        prefix, _source, dest, reply = mt.split_id(msg.arbitration_id)
        if prefix != 0 or (msg.is_extended_id and msg.arbitration_id == RUN_FRAME_ID):
            raise CanFrameError("unknown_id", f"0x{msg.arbitration_id:X}: CAN prefix {prefix}")
        k = self._index(dest)
        p = mt.parse(bytes(msg.data))
        actions: list[Action] = [(kind, k, value)
                                 for kind, value in self.servos[k].on_writes(p.writes,
                                                                             started)]
        if not started:
            actions.append(("ready", k, None))
        if reply and p.reads:
            actions.extend(self._query(k, dict(p.reads)))
        return actions

    def _query(self, k: int, reads: dict[int, int]) -> list[Action]:
        """A query: the identity at once, a state once per published state (else pending)."""
        if all(r >= mt.MODEL_NUMBER for r in reads):  # identity: answered at once
            return [("answer", k, self._reply(k, reads))]
        if self.published[k] > self.replied[k]:
            self.replied[k] = self.published[k]
            return [("send", k, self._reply(k, reads))]
        self.pending[k] = reads
        return []

    def state(self, k: int, msg: StateMsg, current: float) -> list[tuple[Any, ...]]:
        """Joint k's new state: the reply to a query that waited for it, if any."""
        self.servos[k].sample = mt.ServoSample(msg.q, msg.qdot, current, msg.fault)
        self.published[k] = msg.cycle
        reads = self.pending[k]
        if reads is None:
            return []
        self.pending[k] = None
        self.replied[k] = msg.cycle
        return [self._reply(k, reads)]


class MoteusClient:
    """Our client of one moteus (id ``node``).

    A servo replies only to a query, and the client queries with each command; a state the
    handler dropped (no command) or a lost frame would end the replies. So every run tick
    with no query open, or with one unanswered for :data:`QUERY_RETRY_TICKS` ticks, sends a
    query alone, as a moteus client polls its servo: the replies never stop while the run
    goes on. A query alone holds the last command (the drive's watchdog still sees none).

    Parameters
    ----------
    node : int
        The servo's id.
    """

    fd = True
    protocol = "moteus"

    def __init__(self, node: int) -> None:
        self.node = node
        self.query_open = False  # a query sent since the last reply
        self.query_cycle = 0  # the run tick it was sent in
        self.requeries = 0

    def filters(self) -> list[dict[str, Any]]:
        """Acceptance filters: this servo's replies to the host and the run frame."""
        return [{"can_id": self.node << 8 | mt.HOST_ID, "can_mask": 0x1FFF7F7F,
                 "extended": True},
                {"can_id": RUN_FRAME_ID, "can_mask": 0x1FFFFFFF, "extended": True}]

    def _query(self, data: bytes, cycle: int | None) -> tuple[Any, ...]:
        """A frame with the reply bit (a command with its query, or a query alone)."""
        self.query_open = True
        self.query_cycle = cycle or 0
        return (mt.command_id(self.node), data, True, True)

    def on_tick(self, cycle: int, first: bool = False) -> list[tuple[Any, ...]]:
        """A new run tick: after the first, poll when no query is open or it went unanswered."""
        if first or (self.query_open and cycle - self.query_cycle < QUERY_RETRY_TICKS):
            return []
        self.requeries += 1
        return [self._query(mt.query_only(), cycle)]

    def on_message(self, msg: can.Message) -> Reading:
        """What one reply of the servo says (the identity, or a whole state)."""
        p = mt.parse(bytes(msg.data))
        if any(r >= mt.MODEL_NUMBER for r in p.replies):
            return Reading(alive=True)
        state = mt.decode_state(p.replies)
        self.query_open = False  # answered (the handler's command queries again)
        return Reading(state=state)

    def capabilities_request(self) -> tuple[Any, ...]:
        """A query of the identity registers 0x100-0x102 (the servo answers: it is there)."""
        return (mt.command_id(self.node), mt.query_only(IDENTITY_QUERY), True, True)

    def ready(self, cycle: int | None) -> list[tuple[Any, ...]]:
        """A query (the servo's first frame from us: its "ready")."""
        return [self._query(mt.query_only(), cycle)]

    def clear(self) -> list[tuple[Any, ...]]:
        """Stop (ends a latched timeout)."""
        return [(mt.command_id(self.node, reply=False), mt.stop(), True, True)]

    def command(self, mode: str, value: float, cycle: int | None) -> list[tuple[Any, ...]]:
        """The command of ``mode`` with its query (raises ValueError beyond the registers)."""
        data = mt.COMMANDS[mode](value)
        return [self._query(data, cycle)]
