"""CAN ports for drives that speak a vendor protocol (ODrive CANSimple, moteus).

The python-can shell around the sans-IO codecs of :mod:`bus.can.protocols`: the plant's port
emulates one ODrive axis or one moteus per joint, the agent's port is an ODrive / moteus
client. Same :class:`contract.ports.PlantPort` / :class:`contract.ports.AgentPort` as
:mod:`bus.can.ports` (the ``apac`` protocol), chosen by ``[drive] protocol``.

Every cycle ``c`` (both clocks)::

    plant            run frame (extended id 0x1FFFFFA0: tick, cycle c mod 2^32)
    ODrive axis k    [Heartbeat every 0.1 s or on a change,] Get_Iq, Get_Encoder_Estimates
    agent k          Set_Input_Torque                        (the cycle's command)
    moteus k         the reply to its client's query, once per published state
    agent k          command + query (reply bit)             (the cycle's command)

Lockstep: the plant advances when it has one command per node after its last state
broadcast (``plant_sim.server``); a moteus reply is sent at the first state not yet replied
to that servo (at once when there is one, else when the next state is published), so
query/response paces the moteus clients. Real time: the same frames on the wall clock; the
drives hold the last command; the watchdog is the plant drive's. Start: an ODrive client arms
its axis (``Set_Axis_State`` CLOSED_LOOP_CONTROL), a moteus client sends any frame (its first
query): that is the drive's "ready". Stop: the run frame with kind stop.
A malformed, unknown or misdirected frame is counted in ``dropped`` by reason, never applied.
"""

from __future__ import annotations

import queue
import sys
import threading
import time
from collections import Counter
from collections.abc import Sequence
from typing import Any

import can

from contract.messages import (
    ClearFaultMsg,
    CommandMsg,
    ControlMsg,
    DriveCapabilities,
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
from .protocols import (
    RUN_FRAME_ID,
    RUN_STOP_COMPLETE,
    RUN_STOP_ERROR,
    RUN_TICK,
    SERVED_MODES,
    DriveLink,
    ProtocolError,
    decode_run_frame,
    encode_run_frame,
)
from .protocols import load as vload
from .protocols import moteus as mt
from .protocols import odrive as od
from .settings import CanSettings, open_bus, send_counted

RX_POLL_S = 0.1
RETRY_S = 0.25
MAX_TICK_GAP = 1000
QUERY_RETRY_TICKS = 3  # a moteus query unanswered for this many run ticks is sent again

__all__ = ["VendorPlantPort", "VendorAgentPort", "vendor_bus_load"]


def vendor_bus_load(protocol: str, n_joints: int, control_period_s: float,
                    s: CanSettings) -> dict[str, Any]:
    """The bus load of a vendor profile on ``s``; ``configured`` as in ``bus_load_report``."""
    load = vload.bus_load(protocol, n_joints, control_period_s, s.bitrate,
                          s.data_bitrate if s.fd else None, s.utilisation_limit)
    return {**load, "configured": load, "overload_allowed": s.allow_overload,
            "interface": s.interface}


def check_vendor_bus(protocol: str, n_joints: int, control_period_s: float, s: CanSettings,
                     warn: Any = None) -> dict[str, Any]:
    """Refuse a bus that cannot carry the profile (one line, exit 2) unless allowed."""
    if protocol == "moteus" and not s.fd:
        raise BusConfigError("joints: drive.protocol = 'moteus' needs CAN-FD: set "
                             "transport.can.fd = true (and data_bitrate, e.g. 5e6)")
    report = vendor_bus_load(protocol, n_joints, control_period_s, s)
    if not report["fits"]:
        if not s.allow_overload:
            raise BusConfigError(f"transport.can: {report['message']}: does not fit; set "
                                 "transport.can.allow_overload = true or pass "
                                 "--can-allow-overload to run anyway")
        if warn is not None:
            warn(f"apac: warning: CAN bus overloaded, run anyway: {report['message']}")
    return report


def _msg(arb: int, data: bytes, fd: bool, brs: bool, extended: bool) -> can.Message:
    return can.Message(arbitration_id=arb, data=data, is_extended_id=extended, is_fd=fd,
                       bitrate_switch=fd and brs, check=False)


class _Shell:
    """A bus, a receive thread, drop counters."""

    def __init__(self, settings: CanSettings, filters: list[dict[str, Any]] | None,
                 name: str) -> None:
        self.settings = settings
        self.dropped: Counter = Counter()
        self.frames_sent = self.frames_received = self.frames_accepted = 0
        self.events: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._lock = threading.RLock()
        self._closed = threading.Event()
        self._reported = False
        self._deferred: list[tuple[Any, tuple]] = []
        self.bus = open_bus(settings, filters)
        self._thread = threading.Thread(target=self._rx_loop, daemon=True, name=name)
        self._thread.start()

    def _send(self, arb: int, data: bytes, fd: bool = False, extended: bool = False) -> None:
        msg = _msg(arb, data, fd, self.settings.brs, extended)
        with self._lock:
            if not self._closed.is_set() and send_counted(self.bus, msg, self.dropped):
                self.frames_sent += 1

    def _rx_loop(self) -> None:
        while not self._closed.is_set():
            try:
                msg = self.bus.recv(RX_POLL_S)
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
                if msg.is_error_frame:
                    raise ProtocolError("error_frame", "CAN error frame")
                with self._lock:
                    self._on_message(msg)
                    calls, self._deferred = self._deferred, []
                # handlers run without the port's lock: the plant loop holds its own lock
                # while it publishes (which takes this one), so never the other way round
                for call, args in calls:
                    call(*args)
            except ProtocolError as exc:
                self.dropped[exc.reason] += 1
            except Exception as exc:  # noqa: BLE001 - a handler bug must not kill the thread
                self.dropped["handler_error"] += 1
                if not self._reported:
                    self._reported = True
                    print(f"apac can: frame handler failed: {type(exc).__name__}: {exc}",
                          file=sys.stderr, flush=True)
            else:
                self.frames_accepted += 1

    def _on_message(self, msg: can.Message) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def counters(self) -> dict[str, Any]:
        return {"sent": self.frames_sent, "received": self.frames_received,
                "accepted": self.frames_accepted, "dropped": dict(sorted(self.dropped.items()))}

    def recv(self, timeout: float) -> Any:
        try:
            return self.events.get(timeout=max(timeout, 0.0)) if timeout > 0 \
                else self.events.get_nowait()
        except queue.Empty:
            return None

    def close(self) -> None:
        with self._lock:
            self._closed.set()
        self._thread.join(timeout=2 * RX_POLL_S + 1.0)
        try:
            self.bus.shutdown()
        except Exception:  # noqa: BLE001, S110 - closing anyway
            pass


# ----------------------------------------------------------------------------- the plant


class VendorPlantPort(_Shell, PlantPortBase):
    """Every joint's emulated drive (all of one vendor protocol).

    Parameters
    ----------
    settings : CanSettings
    joints : list of str
    control_period_s : float
    capabilities : list of DriveCapabilities
    links : list of DriveLink
        Each joint's protocol and node id.
    modes : list of str
        Each joint's configured agent mode (the mode of its commands).
    clock : str
    """

    def __init__(self, settings: CanSettings, joints: Sequence[str], control_period_s: float,
                 capabilities: Sequence[DriveCapabilities], links: Sequence[DriveLink],
                 modes: Sequence[str], clock: str = "lockstep", warn: Any = None) -> None:
        self.joints = list(joints)
        self.n = len(self.joints)
        self.protocol = links[0].protocol
        self.fd = self.protocol == "moteus"
        self.bus_load = check_vendor_bus(self.protocol, self.n, control_period_s, settings, warn)
        self.nodes = [link.node(k) for k, link in enumerate(links)]
        self.by_node = {n: k for k, n in enumerate(self.nodes)}
        self.modes = list(modes)
        h = [c.torque_constant for c in capabilities]
        self.axes = [od.OdriveAxis(n, h[k]) for k, n in enumerate(self.nodes)]
        self.servos = [mt.MoteusServo(n, h[k]) for k, n in enumerate(self.nodes)]
        self.pending: list[dict[int, int] | None] = [None] * self.n
        self.published = [-1] * self.n
        self.replied = [-1] * self.n
        self.hb_every = vload.heartbeat_every(control_period_s)
        self._hb_sent: list[tuple[int, int] | None] = [None] * self.n
        self._handler: CommandHandler | None = None
        self._cycle: int | None = None
        self.ticks = 0
        self.commands_accepted = 0
        self.commands_by_joint = [0] * self.n  # after start, before the plant's checks
        self.requests_answered = 0
        self._stop_sent = False
        super().__init__(settings, None, f"{self.protocol}-plant-rx")
        self.endpoint = (getattr(self.bus, "endpoint", "") if settings.interface == "zenoh_can"
                         else f"{settings.interface}:{settings.channel_name}")

    # -- receive ---------------------------------------------------------------------------
    def _on_message(self, msg: can.Message) -> None:
        if self.protocol == "odrive":
            self._on_odrive(msg)
        else:
            self._on_moteus(msg)

    def _node_index(self, node: int) -> int:
        k = self.by_node.get(node)
        if k is None:
            raise ProtocolError("wrong_node", f"frame for node {node}; the drives are nodes "
                                              f"{sorted(self.by_node)}")
        return k

    def _on_odrive(self, msg: can.Message) -> None:
        if msg.is_extended_id or msg.is_fd:
            raise ProtocolError("unknown_id", f"0x{msg.arbitration_id:X}: CANSimple uses "
                                              "classical 11-bit frames")
        f = od.decode(msg.arbitration_id, bytes(msg.data), msg.is_remote_frame)
        k = self._node_index(f.node)
        for kind, value in self.axes[k].on_frame(f):
            if kind == "send":
                self._send(*value)
                self.requests_answered += 1
            else:
                self._act(k, kind, value)

    def _on_moteus(self, msg: can.Message) -> None:
        if msg.is_remote_frame:
            raise ProtocolError("remote_frame", "moteus uses no remote frames")
        prefix, _source, dest, reply = mt.split_id(msg.arbitration_id)
        if prefix != 0 or (msg.is_extended_id and msg.arbitration_id == RUN_FRAME_ID):
            raise ProtocolError("unknown_id", f"0x{msg.arbitration_id:X}: CAN prefix {prefix}")
        k = self._node_index(dest)
        p = mt.parse(bytes(msg.data))
        servo = self.servos[k]
        for kind, value in servo.on_writes(p.writes):
            self._act(k, kind, value)
        if self._cycle is None:
            self._act(k, "ready", None)
        if reply and p.reads:
            if all(r >= mt.MODEL_NUMBER for r in p.reads):  # identity: answered at once
                self._reply(k, p.reads)
                self.requests_answered += 1
            elif self.published[k] > self.replied[k]:
                self.replied[k] = self.published[k]
                self._reply(k, p.reads)
            else:
                self.pending[k] = dict(p.reads)

    def _reply(self, k: int, reads: dict[int, int]) -> None:
        data = self.servos[k].reply(reads)
        self._send(mt.command_id(mt.HOST_ID, self.nodes[k], reply=False), data, fd=True,
                   extended=True)

    def _act(self, k: int, kind: str, value: Any) -> None:
        if kind == "ready":
            self.events.put(("ready", k, ReadyMsg(self.joints[k], self.modes[k], 1).encode()))
        elif kind == "clear":
            self.events.put(("clear_fault", k, ClearFaultMsg(self.joints[k]).encode()))
        elif kind == "command":
            mode, v = value if isinstance(value, tuple) else (self.modes[k], value)
            if self._cycle is None:
                self.dropped["before_start"] += 1
                return
            self.commands_accepted += 1
            self.commands_by_joint[k] += 1
            handler = self._handler
            if handler is not None:
                self._deferred.append((handler, (k, CommandMsg(self._cycle, mode or self.modes[k],
                                                               float(v)).encode())))

    def on_command(self, handler: CommandHandler | None) -> None:
        """Register ``handler(joint_index, payload)`` (bus thread)."""
        self._handler = handler

    # -- send ------------------------------------------------------------------------------
    def publish_state(self, k: int, msg: StateMsg) -> None:
        """The run tick before a cycle's first state, then joint k's frames."""
        with self._lock:
            if msg.cycle != self._cycle:
                self._cycle = msg.cycle
                self._send(*encode_run_frame(msg.cycle, RUN_TICK), extended=True)
                self.ticks += 1
            current = 0.0 if msg.current is None else msg.current
            try:
                if self.protocol == "odrive":
                    self._odrive_state(k, msg, current)
                else:
                    self._moteus_state(k, msg, current)
            except (ValueError, OverflowError):
                raise BusError(f"the plant diverged at cycle {msg.cycle}: joint "
                               f"{self.joints[k]} does not fit the float32 frames") from None

    def _odrive_state(self, k: int, msg: StateMsg, current: float) -> None:
        ax = self.axes[k]
        ax.update(od.AxisSample(msg.q, msg.qdot, current, msg.fault))
        status = (ax.axis_error, ax.state)
        if status != self._hb_sent[k] or msg.cycle % self.hb_every == 0:
            self._hb_sent[k] = status
            self._send(*ax.heartbeat())
        self._send(*ax.iq())
        self._send(*ax.encoder_estimates())

    def _moteus_state(self, k: int, msg: StateMsg, current: float) -> None:
        self.servos[k].sample = mt.ServoSample(msg.q, msg.qdot, current, msg.fault)
        self.published[k] = msg.cycle
        reads = self.pending[k]
        if reads is not None:
            self.pending[k] = None
            self.replied[k] = msg.cycle
            self._reply(k, reads)

    def send_control(self, kind: str, reason: str = "") -> None:
        """Stop: the run frame with kind stop (start is the first tick)."""
        if kind != "stop":
            return
        code = RUN_STOP_COMPLETE if reason in ("", "run complete") else RUN_STOP_ERROR
        self._stop_sent = True
        self._send(*encode_run_frame(self._cycle or 0, code), extended=True)

    def recv(self, timeout: float) -> PlantEvent | None:
        return super().recv(timeout)

    def metrics_extra(self) -> dict[str, Any]:
        ticks = max(self.ticks, 1)
        return {"bus_load": self.bus_load,
                "can": {"interface": self.settings.interface,
                        "channel": self.settings.channel_name, "fd": self.fd,
                        "protocol": self.protocol, "endpoint": self.endpoint,
                        "cycles": self.ticks, "requests_answered": self.requests_answered,
                        "commands_by_joint": dict(zip(self.joints, self.commands_by_joint)),
                        "frames_per_cycle_measured": (self.frames_sent + self.commands_accepted
                                                      - self.requests_answered) / ticks,
                        **self.counters()}}

    def close(self) -> None:
        if self._stop_sent and not self._closed.is_set():
            time.sleep(0.05)
        super().close()


# ----------------------------------------------------------------------------- an agent


class VendorAgentPort(_Shell, AgentPortBase):
    """Joint k's client of its ODrive axis or moteus (its node's frames and the run frame).

    The capabilities are the configuration's (the vendors have no capability frames): the
    port checks that the drive answers (ODrive ``Get_Version`` by RTR, moteus registers
    0x100-0x102) and returns them.
    """

    def __init__(self, settings: CanSettings, joint: str, index: int, control_period_s: float,
                 link: DriveLink, capabilities: DriveCapabilities) -> None:
        self.joint = joint
        self.protocol = link.protocol
        self.node = link.node(index)
        self.fd = self.protocol == "moteus"
        self.control_period_s = control_period_s
        self.caps = capabilities
        run = {"can_id": RUN_FRAME_ID, "can_mask": 0x1FFFFFFF, "extended": True}
        if self.protocol == "odrive":
            filters = [{"can_id": self.node << od.NODE_SHIFT, "can_mask": 0x7E0,
                        "extended": False}, run]
        else:
            filters = [{"can_id": self.node << 8 | mt.HOST_ID, "can_mask": 0x1FFF7F7F,
                        "extended": True}, run]
        self._handler: StateHandler | None = None
        self._cycle: int | None = None
        self._complete = True
        self._iq: float | None = None
        self._fault = 0
        self._alive = threading.Event()
        self.states = 0
        # moteus: a servo replies only to a query, and the agent queries with each command;
        # a state the handler dropped (no command) or a lost frame would end the replies
        self._query_open = False  # a query sent since the last reply
        self._query_cycle = 0  # the run tick it was sent in
        self.requeries = 0
        super().__init__(settings, filters, f"{self.protocol}-agent{self.node}-rx")

    def _on_message(self, msg: can.Message) -> None:
        if msg.is_extended_id and msg.arbitration_id == RUN_FRAME_ID:
            cycle32, kind = decode_run_frame(bytes(msg.data))
            if kind == RUN_TICK:
                self._tick(cycle32)
            else:
                reason = "run complete" if kind == RUN_STOP_COMPLETE else \
                    "the plant stopped with an error (see its log)"
                self.events.put(("control", ControlMsg("stop", reason).encode()))
            return
        if self.protocol == "odrive":
            self._on_odrive(msg)
        else:
            self._on_moteus(msg)

    def _tick(self, cycle32: int) -> None:
        if self._cycle is None:
            self._cycle = cycle32
            self.events.put(("control", ControlMsg("start").encode()))
        else:
            off = (cycle32 - self._cycle) & 0xFFFFFFFF
            if off == 0 or off > MAX_TICK_GAP:
                raise ProtocolError("stale_cycle", f"run tick {cycle32} after {self._cycle}")
            self._cycle += off
            if self.protocol == "moteus" and (
                    not self._query_open or self._cycle - self._query_cycle >= QUERY_RETRY_TICKS):
                self._send_query(mt.query_only())
                self.requeries += 1
        self._complete = False
        self._iq = None

    def _send_query(self, data: bytes) -> None:
        """A moteus frame with the reply bit: a command with its query, or a query alone.

        Every run tick with no query open (the handler dropped the last state: no command
        followed it) or with one unanswered for :data:`QUERY_RETRY_TICKS` ticks sends a query
        alone, as a moteus client polls its servo: the replies never stop while the run goes
        on. A query alone holds the last command (the drive's watchdog still sees none)."""
        self._send(mt.command_id(self.node), data, fd=True, extended=True)
        self._query_open = True
        self._query_cycle = self._cycle or 0

    def _deliver(self, q: float, qdot: float, current: float | None, fault: int) -> None:
        if self._cycle is None:
            raise ProtocolError("before_sync", "a state before the first run tick")
        if self._complete:
            raise ProtocolError("duplicate", f"second state in cycle {self._cycle}")
        self._complete = True
        c = self._cycle
        st = StateMsg(c, c * self.control_period_s, q, qdot, current, fault, None)
        self.states += 1
        if self._handler is not None:
            self._handler(st.encode())
        else:
            self.events.put(("state", st.encode()))

    def _on_odrive(self, msg: can.Message) -> None:
        if msg.is_extended_id or msg.is_remote_frame:
            raise ProtocolError("wrong_kind", "not a frame an axis sends")
        f = od.decode(msg.arbitration_id, bytes(msg.data))
        if f.node != self.node:
            raise ProtocolError("wrong_node", f"frame of node {f.node}")
        if f.cmd == od.GET_VERSION:
            self._alive.set()
        elif f.cmd == od.HEARTBEAT:
            self._fault = od.fault_of(f.values["Axis_Error"])
            self._alive.set()
        elif f.cmd == od.GET_IQ:
            self._iq = f.values["Iq_Measured"]
        elif f.cmd == od.GET_ENCODER_ESTIMATES:
            self._deliver(od.turns_to_rad(f.values["Pos_Estimate"]),
                          od.turns_to_rad(f.values["Vel_Estimate"]), self._iq, self._fault)
        elif od.BY_CMD[f.cmd].sender != "ODrive":
            raise ProtocolError("wrong_kind", f"{f.name}: an axis never sends it")

    def _on_moteus(self, msg: can.Message) -> None:
        p = mt.parse(bytes(msg.data))
        if any(r >= mt.MODEL_NUMBER for r in p.replies):
            self._alive.set()
            return
        q, qdot, i, fault = mt.decode_state(p.replies)
        self._query_open = False  # answered (the handler's command queries again)
        self._deliver(q, qdot, i, fault)

    # -- AgentPort ---------------------------------------------------------------------------
    def on_state(self, handler: StateHandler | None) -> None:
        self._handler = handler

    def query_capabilities(self, timeout: float) -> DriveCapabilities | None:
        """Wait until the drive answers (repeated requests), then the configured capabilities."""
        deadline = time.monotonic() + timeout
        while not self._alive.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            if self.protocol == "odrive":
                self._send_remote(od.arbitration_id(self.node, od.GET_VERSION))
            else:
                self._send(mt.command_id(self.node), mt.query_only(
                    {mt.MODEL_NUMBER: mt.INT32, mt.FIRMWARE_VERSION: mt.INT32,
                     mt.REGISTER_MAP_VERSION: mt.INT32}), fd=True, extended=True)
            self._alive.wait(min(RETRY_S, left))
        return self.caps

    def _send_remote(self, arb: int) -> None:
        msg = can.Message(arbitration_id=arb, is_extended_id=False, is_remote_frame=True,
                          dlc=8, check=False)
        with self._lock:
            if send_counted(self.bus, msg, self.dropped):
                self.frames_sent += 1

    def announce_ready(self, mode: str, pid: int) -> None:
        """ODrive: torque control, passthrough, closed loop; moteus: a query."""
        if mode not in SERVED_MODES[self.protocol]:
            raise BusConfigError(f"joint {self.joint}: {mode} mode refused: its {self.protocol} "
                                 f"drive serves only {', '.join(SERVED_MODES[self.protocol])}")
        if self.protocol == "odrive":
            self._send(*od.encode_set_controller_mode(self.node))
            self._send(*od.encode_set_axis_state(self.node, od.CLOSED_LOOP_CONTROL))
        else:
            self._send_query(mt.query_only())

    def clear_fault(self) -> None:
        """ODrive: Clear_Errors and re-arm; moteus: stop (ends a latched timeout)."""
        if self.protocol == "odrive":
            self._send(*od.encode_clear_errors(self.node))
            self._send(*od.encode_set_axis_state(self.node, od.CLOSED_LOOP_CONTROL))
        else:
            self._send(mt.command_id(self.node, reply=False), mt.stop(), fd=True, extended=True)

    def send_command(self, msg: CommandMsg) -> None:
        """Set_Input_Torque, or the moteus command of the mode with its query."""
        try:
            if self.protocol == "odrive":
                if msg.mode != "torque":
                    self.dropped["wrong_mode"] += 1
                    return
                self._send(*od.encode_set_input_torque(self.node, msg.value))
            else:
                self._send_query(mt.COMMANDS[msg.mode](msg.value))
        except (ValueError, OverflowError):
            self.dropped["unencodable"] += 1

    def recv(self, timeout: float) -> AgentEvent | None:
        return super().recv(timeout)
