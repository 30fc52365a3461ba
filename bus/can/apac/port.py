"""CAN ports of the plant and of one joint agent (python-can buses, frames of ``apac_can.dbc``).

The same interface as :mod:`bus.zenoh.ports` (``bus.registry`` opens one by
``--transport``), over a python-can bus: ``socketcan`` (``vcan0`` or a real ``can0``),
``virtual`` (buses of one process only: tests) or ``zenoh_can``
(:mod:`bus.can.interfaces.zenoh_can`, raw frames between processes over Zenoh on loopback, for
machines without the vcan module).

Frames (``bus/can/apac/apac_can.dbc``, ids ``node << 5 | cmd``, node = joint index + 1)
-------------------------------------------------------------------------------
Start-up, per node::

    agent -> drive   Get_Capabilities (0x06, DLC 0)     repeated every 0.25 s until answered
    drive -> agent   Capabilities_A (0x04), Capabilities_B (0x05)
    agent -> drive   Agent_Ready (0x0B: mode, pid)      repeated until the start
    drive -> agent   Run_Control (0x07: START | STOP, reason)   to every node

Every control cycle ``c`` (lockstep and realtime clocks alike), in this order::

    plant            SYNC (0x000, Cycle = c mod 2^32)    once, before the first joint's frames
    plant (drive k)  classical: [Heartbeat (0x01) when the fault bits or the command age
                                change,] Get_Iq (0x14), Get_Encoder_Estimates (0x09)
                     CAN-FD:    State_FD (0x10: q, q', i, cycle, fault bits, command age)
    agent k          classical: Set_Input_Torque | _Current | _Voltage (0x0E | 0x08 | 0x0A)
                     CAN-FD:    Command_FD (0x1E: value, cycle, mode)

Agent k's state is complete on its Get_Encoder_Estimates (sent last) or State_FD: then the
port calls the state handler with ``StateMsg(c, c * Tc, q, q', i, fault, applied_cycle)`` on
its receive thread (``i`` from this cycle's Get_Iq, None if none came; ``applied_cycle`` from
the command age, ``c - 1 - age``, of the State_FD or of the last heartbeat: a held command
shows there). The classical state frames carry
no cycle: the SYNC before them gives it (frames of one sender keep their order on CAN and
on ``zenoh_can``). Values are float32 on the wire, so the run equals the in-process run only
within float32 quantisation (``tests/can_run_test.py`` measures it).

What each port accepts
----------------------
Agent k's bus has acceptance filters for node k's ids and node 0 (SYNC) only: it never
sees another joint's frames (kernel filters on socketcan, python-can's software filters on
the others). Both ports decode and check every frame they get (:mod:`bus.can.apac.codec`): wrong
length or format, unknown id, NaN / Inf, out-of-range enum, wrong node, a command for
another than the current SYNC cycle (``stale_cycle`` / ``future_cycle``), a command of
another mode than the agent announced (``wrong_mode``), a frame a node of this kind never
receives (``wrong_kind``), a duplicate state frame, error and remote frames: each is counted
in the port's ``dropped`` Counter (reason -> count) and never handed on. Second senders
(docs/DESIGN.md section 4, "What CAN can and cannot protect"): a node's command for a cycle
its accepted commands already answered, open or closed, is a ``bus_conflict``; an
``Agent_Ready`` of another mode after the start is ``mode_change``; an agent takes a SYNC only
within its controller's allowance (``cycle_jump``, :class:`bus.can.guard.CycleGate`). A late
command in a realtime run (for a cycle nobody answered) is therefore counted as
``stale_cycle`` by the plant's port (the Zenoh path counts it in ``late_commands``).

Bus load (``bus.can.load_check``, worst-case bit stuffing, ``utilisation_limit`` = 0.8)
--------------------------------------------------------------------------------------
Per cycle: classical CAN 1 SYNC (4 bytes) + 3 frames of 8 bytes per joint; CAN-FD 1 classical
SYNC + per joint one State_FD (20 bytes) and one Command_FD (12 bytes). The plant refuses a
configuration that does not fit (one line, exit 2) unless ``transport.can.allow_overload``
(or ``--can-allow-overload``): a lockstep run over ``zenoh_can`` or ``virtual`` simulates
time, so it still runs; a real bus at that load could not keep a realtime clock.

- two-link at 0.25 ms (4 kHz), 2 joints: classical 1 Mbit/s 362 % (28,000 frames/s);
  CAN-FD 1 / 8 Mbit/s 131.5 %; nothing fits at 4 kHz, the override is needed.
- two-link at 1 kHz (``configs/two_link_1khz.toml``): classical 90.5 % (does not fit);
  CAN-FD 1 / 5 Mbit/s 38.7 % (fits).
- six-joint biped at 1 kHz: classical 252.5 % (19,000 frames/s); CAN-FD 1 Mbit/s nominal /
  5 Mbit/s data 97.2 % (does not fit 0.8; the data rate would have to be >= 7.9 Mbit/s);
  **chosen: 1 Mbit/s nominal / 8 Mbit/s data, 79.6 % worst case (68.3 % without stuffing),
  13,000 frames/s, 2.85 Mbit/s of bits** -- fits, with a thin margin (0.4 points); an
  8 Mbit/s data phase needs signal-improvement (SIC, CiA 601-4) transceivers and a short bus
  (plain ISO 11898-2:2016 transceivers are specified up to 5 Mbit/s), and the config schema
  stops there (``data_bitrate <= 8e6``). The configuration::

      [transport.can]
      fd = true
      bitrate = 1_000_000        # arbitration phase
      data_bitrate = 8_000_000   # data phase (BRS)

  (The biped's own 0.2 ms period, 5 kHz, fits no CAN bus: 398 % at 1 / 8 Mbit/s.)

On socketcan the bit rates belong to the link (``ip link set can0 type can bitrate 1000000
dbitrate 8000000 fd on``); the config's values are then only used for the bus-load check.
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import can

from contract.messages import (
    ClearFaultMsg,
    CommandMsg,
    ControlMsg,
    DriveCapabilities,
    MessageError,
    ReadyMsg,
    StateMsg,
)
from contract.ports import (
    AgentEvent,
    AgentPortBase,
    CommandHandler,
    PlantEvent,
    PlantPortBase,
    StateHandler,
)

from ...errors import BusConfigError, BusDivergedError
from ..errors import CanFrameError
from ..guard import CycleGate, within_float32
from ..load_check import check_bus_load
from ..settings import CanSettings
from ..shell import REASON_ERROR_FRAME, CanShell
from . import codec as cc
from .codec import (
    AgentReadyFrame,
    CapabilitiesRequestFrame,
    RunControlFrame,
    encode_agent_ready,
    encode_capabilities_request,
    encode_run_control,
)

CAPABILITIES_RETRY_S = 0.25
ANSWERED_WINDOW = 1024  # the cycles per node whose answer the plant port remembers
NODE_MASK = 0x7E0  # acceptance mask: the node bits of an 11-bit id

REASON_DUPLICATE = "duplicate"
REASON_BEFORE_SYNC = "before_sync"
REASON_REMOTE_FRAME = cc.REASON_REMOTE_FRAME
REASON_UNENCODABLE = "unencodable"
REASON_MODE_CHANGE = "mode_change"
REASON_MALFORMED = "malformed"

_STOP_REASON_TEXT = {"none": "", "complete": "run complete", "error": "the plant stopped with "
                     "an error (see its log)"}


def decode_message(msg: can.Message) -> cc.Frame | cc.RunFrame:
    """Decode and validate one received python-can message (:func:`bus.can.apac.codec.decode`).

    Raises
    ------
    CanFrameError
        Everything a receiver must drop (``reason`` is the counter key).
    """
    if msg.is_error_frame:
        raise CanFrameError(REASON_ERROR_FRAME, "CAN error frame")
    return cc.decode(msg.arbitration_id, msg.data, msg.is_fd, extended=msg.is_extended_id,
                     remote=msg.is_remote_frame)


class _ApacPort(CanShell):
    """The shell's frames decoded with the apac codec, handed to ``_on_frame``."""

    def _on_message(self, msg: can.Message) -> None:
        frame = decode_message(msg)
        try:
            self._on_frame(frame)
        except MessageError as exc:
            raise CanFrameError(REASON_MALFORMED, str(exc)) from None

    def _on_frame(self, frame: cc.Frame | cc.RunFrame) -> None:  # pragma: no cover - overridden
        raise NotImplementedError


# ----------------------------------------------------------------------------- the plant


REASON_BUS_CONFLICT = "bus_conflict"
"""A frame that shows a second sender on the bus (``CanPlantPort._conflict``)."""
_PLANT_SENDS = (cc.SyncFrame, cc.EncoderEstimatesFrame, cc.CurrentFrame, cc.StateFrame,
                cc.HeartbeatFrame, cc.CapabilitiesAFrame, cc.CapabilitiesBFrame)
"""The frames only the plant (the drives) sends: one received by the plant is an impostor."""


class CanPlantPort(_ApacPort, PlantPortBase):
    """The plant's side: every drive's node, and the SYNC clock.

    Parameters
    ----------
    settings : CanSettings
        The bus (interface, channel, bit rates, load limit).
    joints : list of str
        Joint names in model order (joint k is node k + 1).
    control_period_s : float
        The control period (for the bus-load check).
    capabilities : list of DriveCapabilities
        Each drive's capabilities, answered on Get_Capabilities.
    clock : {"lockstep", "realtime"}
        Only for the wording of the overload warning.
    warn : callable, optional
        Receives warning lines.

    Raises
    ------
    BusConfigError
        Overloaded bus (without the override), more joints than the DBC declares, or a bus
        that cannot be opened.
    """

    def __init__(self, settings: CanSettings, joints: list[str], control_period_s: float,
                 capabilities: list[DriveCapabilities], clock: str = "lockstep",
                 warn: Callable[[str], Any] | None = None) -> None:
        s = settings
        self.joints = list(joints)
        self.n = len(self.joints)
        if self.n > cc.max_node_id():
            raise BusConfigError(f"{self.n} joints but bus/can/apac/apac_can.dbc declares node ids "
                              f"1..{cc.max_node_id()}: regenerate it with python "
                              f"bus/can/apac/make_dbc.py --nodes {self.n}")
        self.control_period_s = control_period_s
        self.bus_load = check_bus_load(self.n, control_period_s, s, warn, clock)
        self._caps: list[tuple[tuple[int, bytes], tuple[int, bytes]]] = []
        for k, c in enumerate(capabilities):
            try:
                self._caps.append(cc.encode_capabilities(
                    k + 1, kind=c.kind, has_current_servo=c.has_current_servo,
                    torque_constant=c.torque_constant if c.torque_constant_known else None,
                    max_command=c.max_command, watchdog_s=c.watchdog_s,
                    current_bandwidth_hz=c.current_bandwidth_hz))
            except ValueError as exc:
                raise BusConfigError(f"joints.{self.joints[k]}.drive: cannot be advertised in the "
                                  f"CAN capabilities frames: {exc}") from None
        self._kinds = [c.kind for c in capabilities]
        self.modes: list[str | None] = [None] * self.n  # as announced by Agent_Ready
        self._handler: CommandHandler | None = None
        self._cycle: int | None = None  # the cycle of the last SYNC sent (full count)
        self._status_sent: list[tuple[int, int] | None] = [None] * self.n  # (fault, age)
        self.syncs_sent = 0
        self.periodic_sent = 0  # SYNC + state frames (what bus_load counts, with the commands)
        self.commands_accepted = 0
        # the cycles (mod 2^32) each node's accepted commands answered, the last
        # ANSWERED_WINDOW of them: a command for one of these is a second sender's
        self._answered: list[set[int]] = [set() for _ in range(self.n)]
        self._answered_order: list[deque[int]] = [deque() for _ in range(self.n)]
        self.conflicts: list[dict[str, Any]] = []  # bus_conflict: see _conflict
        self._started = False  # Run_Control START sent
        super().__init__(s, None, "can-plant-rx")

    # -- receive (bus thread) --------------------------------------------------------------
    def _conflict(self, node: int, what: str,
                  reason: str = REASON_BUS_CONFLICT) -> CanFrameError:
        """Flag a ``bus_conflict``: a second sender on the bus where there is one (a node's
        second command in a cycle, a frame from a node that does not exist, a frame that only
        this plant sends). Recorded for ``metrics.json``, counted by ``reason`` (``bus_conflict``
        for a second command, else ``wrong_node`` / ``wrong_kind``), dropped."""
        self.conflicts.append({"node": node, "cycle": self._cycle, "what": what})
        if len(self.conflicts) == 1:
            print(f"apac can: bus_conflict: {what} (cycle {self._cycle})", file=sys.stderr,
                  flush=True)
        return CanFrameError(reason, what)

    def _on_frame(self, frame: cc.Frame | cc.RunFrame) -> None:
        node = frame.node_id
        if isinstance(frame, _PLANT_SENDS):
            raise self._conflict(node, f"{type(frame).__name__} of node {node} that this plant "
                                       "did not send", cc.REASON_WRONG_KIND)
        if not 1 <= node <= self.n:
            raise self._conflict(node, f"{type(frame).__name__} for node {node}; the drives "
                                       f"are nodes 1..{self.n}", cc.REASON_WRONG_NODE)
        k = node - 1
        if isinstance(frame, cc.CommandFrame):
            expected = self._cycle
            if expected is None:
                raise CanFrameError(cc.REASON_FUTURE_CYCLE, f"command of node {node} before "
                                                            "the first SYNC")
            cc.check_command(frame, node, None, self.modes[k])  # kind, node, mode
            self._check_second(node, frame.cycle, expected)
            cc.check_frame(frame, node, expected)  # stale_cycle / future_cycle
            self._book_answer(k, expected & 0xFFFFFFFF)
            self.commands_accepted += 1
            handler = self._handler
            if handler is not None:
                handler(k, CommandMsg(expected, frame.mode, frame.value).encode())
        elif isinstance(frame, CapabilitiesRequestFrame):
            a, b = self._caps[k]
            self._send(*a)
            self._send(*b)
        elif isinstance(frame, AgentReadyFrame):
            if self._started and frame.mode != self.modes[k]:
                raise CanFrameError(REASON_MODE_CHANGE, f"Agent_Ready of node {node} in "
                                                        f"{frame.mode} mode after the start "
                                                        f"(its agent announced {self.modes[k]})")
            self.modes[k] = frame.mode
            self.events.put(("ready", k, ReadyMsg(self.joints[k], frame.mode,
                                                  frame.pid).encode()))
        elif isinstance(frame, cc.ClearErrorsFrame):
            self.events.put(("clear_fault", k, ClearFaultMsg(self.joints[k]).encode()))
        else:
            raise CanFrameError(cc.REASON_WRONG_KIND, f"{type(frame).__name__} of node {node}: "
                                                      "not a frame a drive receives")

    def _check_second(self, node: int, cycle32: int, expected: int) -> None:
        """A command for a cycle that this node's accepted commands already answered is a
        second sender's, whether that cycle is still open or was closed by the first one (a
        forged command that came first closes a lockstep cycle: the agent's own then answers
        a closed cycle, and the forger may have answered the next ones too). Only the drive's
        one agent sends on its node: ``bus_conflict``. A late command for a cycle nobody
        answered (held) stays ``stale_cycle``."""
        if cycle32 in self._answered[node - 1]:
            off = cc.cycle_offset(cycle32, expected)
            state = "open" if off == 0 else "closed"
            raise self._conflict(node, f"second command frame of node {node} for cycle "
                                       f"{expected + off} ({state})")

    def _book_answer(self, k: int, cycle32: int) -> None:
        answered, order = self._answered[k], self._answered_order[k]
        answered.add(cycle32)
        order.append(cycle32)
        if len(order) > ANSWERED_WINDOW:
            answered.discard(order.popleft())

    def on_command(self, handler: CommandHandler | None) -> None:
        """Register ``handler(joint_index, payload)``, called on the bus thread for every
        command that passed the checks (``None`` unregisters)."""
        self._handler = handler

    # -- send (plant thread) ---------------------------------------------------------------
    def publish_state(self, k: int, msg: StateMsg) -> None:
        """Send joint k's state: SYNC first if this is the cycle's first state, then the
        joint's frames (see the module doc)."""
        if msg.cycle != self._cycle:
            self._cycle = msg.cycle
            self._send(*cc.encode_sync(msg.cycle))
            self.syncs_sent += 1
            self.periodic_sent += 1
        node = k + 1
        current = 0.0 if msg.current is None else msg.current
        try:
            self._send_state(k, node, msg, current)
        except (ValueError, OverflowError):  # beyond float32: the plant diverged
            raise BusDivergedError(f"the plant diverged at cycle {msg.cycle} (t = {msg.t:g} s): "
                           f"joint {self.joints[k]} q = {msg.q:g}, q' = {msg.qdot:g}, "
                           f"i = {current:g} do not fit the float32 CAN signals") from None

    def _send_state(self, k: int, node: int, msg: StateMsg, current: float) -> None:
        age = cc.command_age(msg.cycle, msg.applied_cycle)
        if self.settings.fd:
            self._send(*cc.encode_state_fd(node, msg.q, msg.qdot, current, msg.cycle, msg.fault,
                                           age), fd=True)
            self.periodic_sent += 1
            return
        # classical frames have no room for the age: a heartbeat carries it when it (or the
        # fault bits) change, i.e. around a held command, never in the steady state
        if (msg.fault, age) != self._status_sent[k]:
            self._status_sent[k] = (msg.fault, age)
            self._send(*cc.encode_heartbeat(node, msg.fault, "idle" if msg.fault
                                            else "closed_loop_control", self._kinds[k], age))
        if msg.current is not None:
            self._send(*cc.encode_current(node, 0.0, current))
            self.periodic_sent += 1
        self._send(*cc.encode_encoder_estimates(node, msg.q, msg.qdot))
        self.periodic_sent += 1

    def send_control(self, kind: str, reason: str = "") -> None:
        """Run_Control START | STOP to every node's agent."""
        if kind == "start":
            code = "none"
            self._started = True  # from now on an agent's mode is fixed
        else:
            code = "complete" if reason in ("", "run complete") else "error"
            self._stop_sent = True
        for k in range(self.n):
            self._send(*encode_run_control(k + 1, kind, code))

    def recv(self, timeout: float) -> PlantEvent | None:
        """Next ``("ready" | "clear_fault", joint_index, payload)`` event, or None."""
        return super().recv(timeout)

    def metrics_extra(self) -> dict[str, Any]:
        """``bus_load`` and the ``can`` frame counters for ``metrics.json``."""
        cycles = max(self.syncs_sent, 1)
        periodic = self.periodic_sent + self.commands_accepted
        return {"bus_load": self.bus_load,
                "can": {"interface": self.settings.interface, "channel": self.settings.channel_name,
                        "fd": self.settings.fd, "endpoint": self.endpoint,
                        "cycles": self.syncs_sent,
                        "frames_per_cycle_measured": periodic / cycles,
                        "bus_conflicts": list(self.conflicts), **self.counters()}}


# ----------------------------------------------------------------------------- an agent


class CanAgentPort(_ApacPort, AgentPortBase):
    """Joint k's side: node k + 1's frames and SYNC only (acceptance filters).

    Parameters
    ----------
    settings : CanSettings
        The bus.
    joint : str
        This agent's joint.
    index : int
        The joint's index in model order (node id ``index + 1``).
    control_period_s : float
        The control period.
    """

    def __init__(self, settings: CanSettings, joint: str, index: int,
                 control_period_s: float) -> None:
        s = settings
        self.joint = joint
        self.node = index + 1
        if self.node > cc.max_node_id():
            raise BusConfigError(f"joint {joint} is node {self.node} but bus/can/apac/apac_can.dbc "
                              f"declares 1..{cc.max_node_id()}: regenerate it with python "
                              f"bus/can/apac/make_dbc.py --nodes {self.node}")
        self.control_period_s = control_period_s
        self.can_filters = [
            {"can_id": self.node << cc.NODE_SHIFT, "can_mask": NODE_MASK, "extended": False},
            {"can_id": cc.BROADCAST_NODE, "can_mask": NODE_MASK, "extended": False},
        ]
        self._handler: StateHandler | None = None
        self._cycle: int | None = None
        self.gate = CycleGate(control_period_s)  # the SYNCs it takes (bus.can.guard)
        self.now: Callable[[], float] = time.monotonic  # (a test's clock)
        self._iq: float | None = None
        self._complete = True  # no cycle open before the first SYNC
        self._fault = 0
        self._age = cc.AGE_UNKNOWN  # of the last heartbeat (classical CAN)
        self._caps_a: cc.CapabilitiesAFrame | None = None
        self._caps_b: cc.CapabilitiesBFrame | None = None
        self._caps_ready = threading.Event()
        self.states = 0
        self.commands_cut = 0  # commands beyond float32, sent as its extreme (bus.can.guard)
        super().__init__(s, self.can_filters, f"can-agent{self.node}-rx")

    # -- receive (bus thread) --------------------------------------------------------------
    def _on_frame(self, frame: cc.Frame | cc.RunFrame) -> None:
        cc.check_frame(frame, self.node)  # a frame of another node (filters let none through)
        if isinstance(frame, cc.SyncFrame):
            self._on_sync(frame.cycle)
        elif isinstance(frame, cc.CurrentFrame):
            self._open_cycle("Get_Iq")
            if self._iq is not None:
                raise CanFrameError(REASON_DUPLICATE, f"second Get_Iq in cycle {self._cycle}")
            self._iq = frame.measured
        elif isinstance(frame, cc.EncoderEstimatesFrame):
            self._open_cycle("Get_Encoder_Estimates")
            self._deliver(frame.pos, frame.vel, self._iq, self._fault, self._age)
        elif isinstance(frame, cc.StateFrame):
            self._open_cycle("State_FD")
            cc.check_frame(frame, self.node, self._cycle)  # stale / future cycle
            self._deliver(frame.pos, frame.vel, frame.current, frame.fault, frame.command_age)
        elif isinstance(frame, cc.HeartbeatFrame):
            self._fault = frame.fault
            self._age = frame.command_age
        elif isinstance(frame, cc.CapabilitiesAFrame):
            self._caps_a = frame
            if self._caps_b is not None:
                self._caps_ready.set()
        elif isinstance(frame, cc.CapabilitiesBFrame):
            self._caps_b = frame
            if self._caps_a is not None:
                self._caps_ready.set()
        elif isinstance(frame, RunControlFrame):
            self.events.put(("control", ControlMsg(frame.command,
                                                   _STOP_REASON_TEXT[frame.reason]).encode()))
        else:
            raise CanFrameError(cc.REASON_WRONG_KIND, f"{type(frame).__name__} of node "
                                                      f"{frame.node_id}: not a frame an agent "
                                                      "receives")

    def _on_sync(self, cycle32: int) -> None:
        """A SYNC within the agent's allowance (:class:`bus.can.guard.CycleGate`) opens its
        cycle; one behind, the same again or beyond the allowance (forged) is dropped."""
        self._cycle = self.gate.admit(cycle32, self.now())
        self._iq = None
        self._complete = False

    def _open_cycle(self, what: str) -> None:
        if self._cycle is None:
            raise CanFrameError(REASON_BEFORE_SYNC, f"{what} before the first SYNC")
        if self._complete:
            raise CanFrameError(REASON_DUPLICATE, f"{what} after the state of cycle "
                                                  f"{self._cycle} was complete")

    def _deliver(self, q: float, qdot: float, current: float | None, fault: int,
                 age: int) -> None:
        c = self._cycle
        assert c is not None  # _open_cycle checked it
        self._complete = True
        msg = StateMsg(c, c * self.control_period_s, q, qdot, current, fault,
                       cc.applied_cycle_of(c, age))
        self.states += 1
        handler = self._handler
        if handler is not None:
            handler(msg.encode())
        else:
            self.events.put(("state", msg.encode()))

    def on_state(self, handler: StateHandler | None) -> None:
        """Register ``handler(payload)``, called on the bus thread once a cycle's frames of
        this joint are complete (``None`` unregisters)."""
        self._handler = handler

    # -- requests --------------------------------------------------------------------------
    def query_capabilities(self, timeout: float) -> DriveCapabilities | None:
        """Ask the drive (Get_Capabilities, repeated) until both capabilities frames are in.

        Returns
        -------
        DriveCapabilities or None
            What the frames carried (float32 values), None after ``timeout``.
        """
        deadline = time.monotonic() + timeout
        while not self._caps_ready.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self._send(*encode_capabilities_request(self.node))
            self._caps_ready.wait(min(CAPABILITIES_RETRY_S, left))
        assert self._caps_a is not None and self._caps_b is not None  # _caps_ready is set
        caps = cc.merge_capabilities(self._caps_a, self._caps_b)
        return DriveCapabilities(joint=self.joint, **caps)

    def announce_ready(self, mode: str, pid: int) -> None:
        """Agent_Ready with the selected mode (the agent repeats it until the start)."""
        self._send(*encode_agent_ready(self.node, mode, int(pid) & 0xFFFFFFFF or 1))

    def clear_fault(self) -> None:
        """Clear_Errors: ask this joint's drive to clear its latched fault."""
        self._send(*cc.encode_clear_errors(self.node))

    def send_command(self, msg: CommandMsg) -> None:
        """This joint's command for SYNC cycle ``msg.cycle`` (float32 on the wire)."""
        value, cut = within_float32(msg.value)  # the drive saturates it (bus.can.guard)
        if cut:
            self.commands_cut += 1  # sent as the float32 extreme of its sign
        try:
            if self.settings.fd:
                encoded = cc.encode_command_fd(self.node, msg.mode, value, msg.cycle)
            else:
                encoded = cc.encode_command(self.node, msg.mode, value, msg.cycle)
        except ValueError:  # not finite: never sent (the agent sends none)
            self.dropped[REASON_UNENCODABLE] += 1
            return
        self._send(*encoded, fd=self.settings.fd)

    def recv(self, timeout: float) -> AgentEvent | None:
        """Next ``("control", ControlMsg payload)`` event (or ``("state", StateMsg)`` while no
        handler is registered), or None after ``timeout`` s."""
        return super().recv(timeout)


__all__ = [
    "decode_message", "encode_capabilities_request", "encode_agent_ready",
    "encode_run_control", "CapabilitiesRequestFrame", "AgentReadyFrame", "RunControlFrame",
    "CanPlantPort", "CanAgentPort",
]
