"""CAN ports of the plant and of one joint agent (python-can buses, frames of ``apac_can.dbc``).

The same interface as :mod:`bus.zenoh.ports` (``bus.registry`` opens one by
``--transport``), over a python-can bus: ``socketcan`` (``vcan0`` or a real ``can0``),
``virtual`` (buses of one process only: tests) or ``zenoh_can`` (:mod:`bus.can.zenoh_can`, raw
frames between processes over Zenoh on loopback, for machines without the vcan module).

Frames (``bus/can/apac_can.dbc``, ids ``node << 5 | cmd``, node = joint index + 1)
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
the others). Both ports decode and check every frame they get (:mod:`bus.can.codec`): wrong
length or format, unknown id, NaN / Inf, out-of-range enum, wrong node, a command for
another than the current SYNC cycle (``stale_cycle`` / ``future_cycle``), a command of
another mode than the agent announced (``wrong_mode``), a frame a node of this kind never
receives (``wrong_kind``), a duplicate state frame, error and remote frames: each is counted
in the port's ``dropped`` Counter (reason -> count) and never handed on. A late command in a
realtime run is therefore counted as ``stale_cycle`` by the plant's port (the Zenoh path
counts it in ``late_commands``).

Bus load (``bus.can.load``, worst-case bit stuffing, limit ``utilisation_limit`` = 0.8)
------------------------------------------------------------------------------------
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

import contextlib
import queue
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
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

from ..errors import BusConfigError, BusError
from . import codec as cc
from .codec import CanFrameError
from .settings import CanSettings, check_bus_load, open_bus, send_counted

CAPABILITIES_RETRY_S = 0.25
MAX_SYNC_GAP = 1000  # an agent ignores a SYNC more than this many cycles ahead (spoofed)
RX_POLL_S = 0.1
NODE_MASK = 0x7E0  # acceptance mask: the node bits of an 11-bit id

REASON_DUPLICATE = "duplicate"
REASON_BEFORE_SYNC = "before_sync"
REASON_ERROR_FRAME = "error_frame"
REASON_REMOTE_FRAME = "remote_frame"
REASON_UNENCODABLE = "unencodable"
REASON_HANDLER_ERROR = "handler_error"

_STOP_REASON_TEXT = {"none": "", "complete": "run complete", "error": "the plant stopped with "
                     "an error (see its log)"}


# ----------------------------------------------------------------------------- run frames


@dataclass(frozen=True, slots=True)
class CapabilitiesRequestFrame:
    """Get_Capabilities (0x06): the agent asks its drive's capabilities."""

    node_id: int


@dataclass(frozen=True, slots=True)
class AgentReadyFrame:
    """Agent_Ready (0x0B): the agent is set up, with its selected mode and pid."""

    node_id: int
    mode: str
    pid: int


@dataclass(frozen=True, slots=True)
class RunControlFrame:
    """Run_Control (0x07): ``command`` start | stop, ``reason`` none | complete | error."""

    node_id: int
    command: str
    reason: str


RunFrame = CapabilitiesRequestFrame | AgentReadyFrame | RunControlFrame
"""A decoded run-control frame (the frames this module decodes itself)."""

_RUN_FRAMES = ("Get_Capabilities", "Agent_Ready", "Run_Control")


def _encode_run(base: str, node_id: int, signals: dict) -> tuple[int, bytes]:
    try:
        entry = cc.protocol().by_name[(base, node_id)]
    except KeyError:
        raise ValueError(f"message {base} not declared for node {node_id!r}") from None
    message = entry.message
    data = bytes(message.encode(signals, scaling=False, strict=True)) if message.signals else b""
    return message.frame_id, data


def encode_capabilities_request(node_id: int) -> tuple[int, bytes]:
    """Encode Get_Capabilities (DLC 0)."""
    return _encode_run("Get_Capabilities", node_id, {})


def encode_agent_ready(node_id: int, mode: str, pid: int) -> tuple[int, bytes]:
    """Encode Agent_Ready: Control_Mode u8 (byte 0), Agent_Pid u32 (bytes 4-7)."""
    values = cc.protocol().values["Control_Mode"]
    if mode not in values:
        raise ValueError(f"mode must be one of {sorted(values)}, got {mode!r}")
    if isinstance(pid, bool) or not isinstance(pid, int) or not 1 <= pid <= 0xFFFFFFFF:
        raise ValueError(f"pid must be an int in 1..2^32-1, got {pid!r}")
    return _encode_run("Agent_Ready", node_id, {"Control_Mode": values[mode], "Agent_Pid": pid})


def encode_run_control(node_id: int, command: str, reason: str = "none") -> tuple[int, bytes]:
    """Encode Run_Control: Run_Command (start | stop), Stop_Reason (none | complete | error)."""
    p = cc.protocol()
    try:
        signals = {"Run_Command": p.values["Run_Command"][command],
                   "Stop_Reason": p.values["Stop_Reason"][reason]}
    except KeyError:
        raise ValueError(f"bad Run_Control {command!r} / {reason!r}") from None
    return _encode_run("Run_Control", node_id, signals)


def _decode_run(entry: cc._Entry, arbitration_id: int, payload: bytes, is_fd: bool) -> RunFrame:
    """The run-control frame of ``entry``, after the codec's receiver checks."""
    raw = cc.checked_signals(entry, arbitration_id, payload, is_fd)
    choices = cc.protocol().choices
    n = entry.node_id
    if entry.base == "Get_Capabilities":
        return CapabilitiesRequestFrame(n)
    if entry.base == "Agent_Ready":
        return AgentReadyFrame(n, choices["Control_Mode"][int(raw["Control_Mode"])],
                               int(raw["Agent_Pid"]))
    return RunControlFrame(n, choices["Run_Command"][int(raw["Run_Command"])],
                           choices["Stop_Reason"][int(raw["Stop_Reason"])])


def decode_message(msg: can.Message) -> cc.Frame | RunFrame:
    """Decode and validate one received python-can message (codec frames and run frames).

    Raises
    ------
    CanFrameError
        Everything a receiver must drop (``reason`` is the counter key).
    """
    if msg.is_error_frame:
        raise CanFrameError(REASON_ERROR_FRAME, "CAN error frame")
    if msg.is_remote_frame:
        raise CanFrameError(REASON_REMOTE_FRAME,
                            f"remote frame 0x{msg.arbitration_id:03X}: this protocol uses none")
    if msg.is_extended_id:
        raise CanFrameError(cc.REASON_UNKNOWN_ID, f"extended id 0x{msg.arbitration_id:08X}: "
                                                  "this protocol uses 11-bit ids")
    entry = cc.protocol().entries.get(msg.arbitration_id)
    if entry is not None and entry.base in _RUN_FRAMES:
        return _decode_run(entry, msg.arbitration_id, bytes(msg.data), msg.is_fd)
    return cc.decode_frame(msg.arbitration_id, msg.data, msg.is_fd)


def _message(encoded: tuple[int, bytes], fd: bool = False, brs: bool = False) -> can.Message:
    arb, data = encoded
    return can.Message(arbitration_id=arb, data=data, is_extended_id=False, is_fd=fd,
                       bitrate_switch=fd and brs, check=False)


# ----------------------------------------------------------------------------- common shell


class _CanPort:
    """A bus, a receive thread that decodes and dispatches every frame, drop counters."""

    def __init__(self, settings: CanSettings, can_filters: list[dict[str, Any]] | None = None,
                 name: str = "can-rx") -> None:
        self.settings = settings
        self.dropped: Counter = Counter()
        self.frames_sent = 0
        self.frames_received = 0
        self.frames_accepted = 0
        self.events: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._send_lock = threading.Lock()
        self._closed = threading.Event()
        self._reported_handler_error = False
        self.bus = open_bus(settings, can_filters)
        self._thread = threading.Thread(target=self._rx_loop, daemon=True, name=name)
        self._thread.start()

    def _send(self, encoded: tuple[int, bytes], fd: bool = False) -> None:
        msg = _message(encoded, fd, self.settings.brs)
        with self._send_lock:
            if not self._closed.is_set() and send_counted(self.bus, msg, self.dropped):
                self.frames_sent += 1

    def _rx_loop(self) -> None:
        bus = self.bus
        while not self._closed.is_set():
            try:
                msg = bus.recv(RX_POLL_S)
            except (can.CanError, OSError, ValueError):
                if self._closed.is_set():
                    return
                self.dropped["receive_error"] += 1
                time.sleep(RX_POLL_S)
                continue
            if msg is None:
                continue
            self.frames_received += 1
            try:
                self._on_frame(decode_message(msg))
            except CanFrameError as exc:
                self.dropped[exc.reason] += 1
            except MessageError:
                self.dropped["malformed"] += 1
            except Exception as exc:  # noqa: BLE001 - a handler bug must not kill the bus thread
                self.dropped[REASON_HANDLER_ERROR] += 1
                if not self._reported_handler_error:
                    self._reported_handler_error = True
                    print(f"apac can: frame handler failed: {type(exc).__name__}: {exc}",
                          file=sys.stderr, flush=True)
            else:
                self.frames_accepted += 1

    def _on_frame(self, frame: cc.Frame | RunFrame) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def counters(self) -> dict[str, Any]:
        """Frames sent, received, accepted and dropped by reason."""
        return {"sent": self.frames_sent, "received": self.frames_received,
                "accepted": self.frames_accepted, "dropped": dict(sorted(self.dropped.items()))}

    def recv(self, timeout: float) -> Any:
        """Next event (see the subclasses), or None after ``timeout`` s."""
        try:
            return self.events.get(timeout=max(timeout, 0.0))
        except queue.Empty:
            return None

    def close(self) -> None:
        """Stop the receive thread and shut the bus down (idempotent)."""
        if self._closed.is_set():
            return
        with self._send_lock:
            self._closed.set()
        self._thread.join(timeout=2.0)
        with contextlib.suppress(Exception):
            self.bus.shutdown()


# ----------------------------------------------------------------------------- the plant


REASON_BUS_CONFLICT = "bus_conflict"
"""A frame that shows a second sender on the bus (``CanPlantPort._conflict``)."""
_PLANT_SENDS = (cc.SyncFrame, cc.EncoderEstimatesFrame, cc.CurrentFrame, cc.StateFrame,
                cc.HeartbeatFrame, cc.CapabilitiesAFrame, cc.CapabilitiesBFrame)
"""The frames only the plant (the drives) sends: one received by the plant is an impostor."""


class CanPlantPort(_CanPort, PlantPortBase):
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
            raise BusConfigError(f"{self.n} joints but bus/can/apac_can.dbc declares node ids "
                              f"1..{cc.max_node_id()}: regenerate it with python "
                              f"bus/can/make_dbc.py --nodes {self.n}")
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
        self._command_cycle: list[int | None] = [None] * self.n  # each node's last command
        self.conflicts: list[dict[str, Any]] = []  # bus_conflict: see _conflict
        self._stop_sent = False
        super().__init__(s, None, "can-plant-rx")
        self.endpoint = (getattr(self.bus, "endpoint", "") if s.interface == "zenoh_can"
                         else f"{s.interface}:{s.channel_name}")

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

    def _on_frame(self, frame: cc.Frame | RunFrame) -> None:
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
            cc.check_command(frame, node, expected, self.modes[k])
            if self._command_cycle[k] == expected:
                raise self._conflict(node, f"second command frame of node {node} in cycle "
                                           f"{expected}")
            self._command_cycle[k] = expected
            self.commands_accepted += 1
            handler = self._handler
            if handler is not None:
                handler(k, CommandMsg(expected, frame.mode, frame.value).encode())
        elif isinstance(frame, CapabilitiesRequestFrame):
            a, b = self._caps[k]
            self._send(a)
            self._send(b)
        elif isinstance(frame, AgentReadyFrame):
            self.modes[k] = frame.mode
            self.events.put(("ready", k, ReadyMsg(self.joints[k], frame.mode,
                                                  frame.pid).encode()))
        elif isinstance(frame, cc.ClearErrorsFrame):
            self.events.put(("clear_fault", k, ClearFaultMsg(self.joints[k]).encode()))
        else:
            raise CanFrameError(cc.REASON_WRONG_KIND, f"{type(frame).__name__} of node {node}: "
                                                      "not a frame a drive receives")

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
            self._send(cc.encode_sync(msg.cycle))
            self.syncs_sent += 1
            self.periodic_sent += 1
        node = k + 1
        current = 0.0 if msg.current is None else msg.current
        try:
            self._send_state(k, node, msg, current)
        except ValueError:  # beyond float32: the plant diverged (float64 on the Zenoh path)
            raise BusError(f"the plant diverged at cycle {msg.cycle} (t = {msg.t:g} s): "
                           f"joint {self.joints[k]} q = {msg.q:g}, q' = {msg.qdot:g}, "
                           f"i = {current:g} do not fit the float32 CAN signals") from None

    def _send_state(self, k: int, node: int, msg: StateMsg, current: float) -> None:
        age = cc.command_age(msg.cycle, msg.applied_cycle)
        if self.settings.fd:
            self._send(cc.encode_state_fd(node, msg.q, msg.qdot, current, msg.cycle, msg.fault,
                                          age), fd=True)
            self.periodic_sent += 1
            return
        # classical frames have no room for the age: a heartbeat carries it when it (or the
        # fault bits) change, i.e. around a held command, never in the steady state
        if (msg.fault, age) != self._status_sent[k]:
            self._status_sent[k] = (msg.fault, age)
            self._send(cc.encode_heartbeat(node, msg.fault, "idle" if msg.fault
                                           else "closed_loop_control", self._kinds[k], age))
        if msg.current is not None:
            self._send(cc.encode_current(node, 0.0, current))
            self.periodic_sent += 1
        self._send(cc.encode_encoder_estimates(node, msg.q, msg.qdot))
        self.periodic_sent += 1

    def send_control(self, kind: str, reason: str = "") -> None:
        """Run_Control START | STOP to every node's agent."""
        if kind == "start":
            code = "none"
        else:
            code = "complete" if reason in ("", "run complete") else "error"
            self._stop_sent = True
        for k in range(self.n):
            self._send(encode_run_control(k + 1, kind, code))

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

    def close(self) -> None:
        """Let a stop reach the agents, then close the bus."""
        if self._stop_sent and not self._closed.is_set():
            time.sleep(0.05)
        super().close()


# ----------------------------------------------------------------------------- an agent


class CanAgentPort(_CanPort, AgentPortBase):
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
            raise BusConfigError(f"joint {joint} is node {self.node} but bus/can/apac_can.dbc "
                              f"declares 1..{cc.max_node_id()}: regenerate it with python "
                              f"bus/can/make_dbc.py --nodes {self.node}")
        self.control_period_s = control_period_s
        self.can_filters = [
            {"can_id": self.node << cc.NODE_SHIFT, "can_mask": NODE_MASK, "extended": False},
            {"can_id": cc.BROADCAST_NODE, "can_mask": NODE_MASK, "extended": False},
        ]
        self._handler: StateHandler | None = None
        self._cycle: int | None = None
        self._iq: float | None = None
        self._complete = True  # no cycle open before the first SYNC
        self._fault = 0
        self._age = cc.AGE_UNKNOWN  # of the last heartbeat (classical CAN)
        self._caps_a: cc.CapabilitiesAFrame | None = None
        self._caps_b: cc.CapabilitiesBFrame | None = None
        self._caps_ready = threading.Event()
        self.states = 0
        super().__init__(s, self.can_filters, f"can-agent{self.node}-rx")

    # -- receive (bus thread) --------------------------------------------------------------
    def _on_frame(self, frame: cc.Frame | RunFrame) -> None:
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
        if self._cycle is None:
            full = cycle32
        else:
            off = cc.cycle_offset(cycle32, self._cycle)
            if off <= 0:
                raise CanFrameError(cc.REASON_STALE_CYCLE if off < 0 else REASON_DUPLICATE,
                                    f"SYNC {cycle32} after SYNC {self._cycle}")
            if off > MAX_SYNC_GAP:
                raise CanFrameError(cc.REASON_FUTURE_CYCLE, f"SYNC {cycle32} is {off} cycles "
                                                            f"after SYNC {self._cycle}")
            full = self._cycle + off
        self._cycle = full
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
            self._send(encode_capabilities_request(self.node))
            self._caps_ready.wait(min(CAPABILITIES_RETRY_S, left))
        assert self._caps_a is not None and self._caps_b is not None  # _caps_ready is set
        caps = cc.merge_capabilities(self._caps_a, self._caps_b)
        return DriveCapabilities(joint=self.joint, **caps)

    def announce_ready(self, mode: str, pid: int) -> None:
        """Agent_Ready with the selected mode (the agent repeats it until the start)."""
        self._send(encode_agent_ready(self.node, mode, int(pid) & 0xFFFFFFFF or 1))

    def clear_fault(self) -> None:
        """Clear_Errors: ask this joint's drive to clear its latched fault."""
        self._send(cc.encode_clear_errors(self.node))

    def send_command(self, msg: CommandMsg) -> None:
        """This joint's command for SYNC cycle ``msg.cycle`` (float32 on the wire)."""
        try:
            if self.settings.fd:
                encoded = cc.encode_command_fd(self.node, msg.mode, msg.value, msg.cycle)
            else:
                encoded = cc.encode_command(self.node, msg.mode, msg.value, msg.cycle)
        except ValueError:  # beyond float32: never sent
            self.dropped[REASON_UNENCODABLE] += 1
            return
        self._send(encoded, fd=self.settings.fd)

    def recv(self, timeout: float) -> AgentEvent | None:
        """Next ``("control", ControlMsg payload)`` event (or ``("state", StateMsg)`` while no
        handler is registered), or None after ``timeout`` s."""
        return super().recv(timeout)


__all__ = [
    "decode_message", "encode_capabilities_request", "encode_agent_ready",
    "encode_run_control", "CapabilitiesRequestFrame", "AgentReadyFrame", "RunControlFrame",
    "CanPlantPort", "CanAgentPort",
]
