"""CAN ports for drives that speak a vendor protocol (ODrive CANSimple, moteus).

The ports around each protocol's logic (:mod:`bus.can.odrive.port`,
:mod:`bus.can.moteus.port`, on the sans-IO codecs) over the shared receive shell
(:class:`bus.can.shell.CanShell`): the plant's port emulates one ODrive axis or one moteus
per joint, the agent's port is an ODrive / moteus client. The run frame is
:mod:`bus.can.vendor_run`'s. Same :class:`contract.ports.PlantPort` /
:class:`contract.ports.AgentPort` as :mod:`bus.can.apac.port` (the ``apac`` protocol), chosen
by ``[drive] protocol``.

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
The frames carry no cycle: in lockstep a node's second command in one run tick is a
``bus_conflict``; a drive state change during the run (ODrive Estop, IDLE, another control
mode; a moteus stop of a servo without fault) is applied and ends the run ``faulted``; an
agent takes a run tick only within its controller's allowance (``cycle_jump``). What this can
and cannot detect: docs/DESIGN.md section 4, "What CAN can and cannot protect".
"""

from __future__ import annotations

import sys
import threading
import time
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

from ..errors import BusConfigError, BusDivergedError
from .drive_link import SERVED_MODES, DriveLink
from .errors import CanFrameError
from .guard import CycleGate, within_float32
from .load_check import check_vendor_bus
from .moteus.port import MoteusClient, MoteusDrives
from .odrive.port import OdriveClient, OdriveDrives
from .settings import CanSettings
from .shell import CanShell
from .vendor_run import (
    RUN_FRAME_ID,
    RUN_STOP_COMPLETE,
    RUN_STOP_ERROR,
    RUN_TICK,
    decode_run_frame,
    encode_run_frame,
)

RETRY_S = 0.25
REASON_BUS_CONFLICT = "bus_conflict"

__all__ = ["VendorPlantPort", "VendorAgentPort"]


# ----------------------------------------------------------------------------- the plant


class VendorPlantPort(CanShell, PlantPortBase):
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
        self.modes = list(modes)
        h = [c.torque_constant for c in capabilities]
        self.drives: OdriveDrives | MoteusDrives = (
            OdriveDrives(self.nodes, h, control_period_s) if self.protocol == "odrive"
            else MoteusDrives(self.nodes, h))
        self._handler: CommandHandler | None = None
        self._cycle: int | None = None
        self.ticks = 0
        self.commands_accepted = 0
        self.commands_by_joint = [0] * self.n  # after start, before the plant's checks
        self.requests_answered = 0
        # lockstep: one command per node per run tick (no cycle in the frames: the count is
        # what the plant can check); a second one is a second sender's
        self._one_per_tick = clock == "lockstep"
        self._commanded: list[int | None] = [None] * self.n  # the tick of each node's last
        self.conflicts: list[dict[str, Any]] = []  # bus_conflict (as the apac port's)
        self.drive_faults: list[dict[str, Any]] = []  # state changes during the run
        super().__init__(settings, None, f"{self.protocol}-plant-rx")

    # -- receive ---------------------------------------------------------------------------
    def _on_message(self, msg: can.Message) -> None:
        if msg.is_extended_id and msg.arbitration_id == RUN_FRAME_ID:  # only this plant sends it
            raise self._conflict(None, "a run frame that this plant did not send",
                                 "wrong_kind")
        with self._lock:
            for kind, k, value in self.drives.on_message(msg, self._cycle is not None):
                if kind in ("send", "answer"):
                    self._send(*value)
                    if kind == "answer":
                        self.requests_answered += 1
                else:
                    self._act(k, kind, value)

    def _conflict(self, k: int | None, what: str, reason: str = REASON_BUS_CONFLICT
                  ) -> CanFrameError:
        """Flag a ``bus_conflict`` on joint k's node (None: no joint's) for ``metrics.json``
        (said once on stderr) and return the drop (``reason``)."""
        self.conflicts.append({"node": 0 if k is None else self.nodes[k],
                               "joint": None if k is None else self.joints[k],
                               "cycle": self._cycle, "what": what})
        if len(self.conflicts) == 1:
            print(f"apac can: bus_conflict: {what} (cycle {self._cycle})", file=sys.stderr,
                  flush=True)
        return CanFrameError(reason, what)

    def _state_change(self, k: int, what: str) -> None:
        """Joint k's drive left the run's state (an Estop, IDLE, another control mode, a
        moteus stop) during the run: the drive applies it (as the real one would), the
        plant ends the run ``faulted`` with this reason (event ``drive_fault``)."""
        text = f"{what} (node {self.nodes[k]}) during the run"
        self.drive_faults.append({"node": self.nodes[k], "joint": self.joints[k],
                                  "cycle": self._cycle, "what": text})
        self.dropped["drive_state_change"] += 1
        print(f"apac can: {self.joints[k]}: {text}", file=sys.stderr, flush=True)
        self.events.put(("drive_fault", k, text.encode()))

    def _act(self, k: int, kind: str, value: Any) -> None:
        if kind == "state_change":
            self._state_change(k, value)
        elif kind == "ready":
            self.events.put(("ready", k, ReadyMsg(self.joints[k], self.modes[k], 1).encode()))
        elif kind == "clear":
            self.events.put(("clear_fault", k, ClearFaultMsg(self.joints[k]).encode()))
        elif kind == "command":
            mode, v = value if isinstance(value, tuple) else (self.modes[k], value)
            if self._cycle is None:
                self.dropped["before_start"] += 1
                return
            if self._one_per_tick and mode is not None:  # (a moteus stop's zero: not counted)
                if self._commanded[k] == self._cycle:
                    raise self._conflict(k, f"second command of node {self.nodes[k]} in "
                                            f"run tick {self._cycle}")
                self._commanded[k] = self._cycle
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
                frames = self.drives.state(k, msg, current)
            except (ValueError, OverflowError):
                raise BusDivergedError(f"the plant diverged at cycle {msg.cycle}: joint "
                               f"{self.joints[k]} does not fit the float32 frames") from None
            for frame in frames:
                self._send(*frame)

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
                        "bus_conflicts": list(self.conflicts),
                        "drive_faults": list(self.drive_faults), **self.counters()}}


# ----------------------------------------------------------------------------- an agent


class VendorAgentPort(CanShell, AgentPortBase):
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
        self.client: OdriveClient | MoteusClient = (
            OdriveClient(self.node) if self.protocol == "odrive" else MoteusClient(self.node))
        self._handler: StateHandler | None = None
        self._cycle: int | None = None
        self.gate = CycleGate(control_period_s)  # the run ticks it takes (bus.can.guard)
        self.now: Any = time.monotonic  # (a test's clock)
        self.commands_cut = 0  # commands beyond float32, sent as its extreme
        self._complete = True
        self._alive = threading.Event()
        self.states = 0
        super().__init__(settings, self.client.filters(), f"{self.protocol}-agent{self.node}-rx")

    @property
    def requeries(self) -> int:
        """Queries sent alone (a moteus client's polls)."""
        return self.client.requeries

    def _on_message(self, msg: can.Message) -> None:
        with self._lock:
            if msg.is_extended_id and msg.arbitration_id == RUN_FRAME_ID:
                self._on_run_frame(bytes(msg.data))
                return
            reading = self.client.on_message(msg)
            if reading.alive:
                self._alive.set()
            if reading.state is not None:
                self._deliver(*reading.state)

    def _on_run_frame(self, data: bytes) -> None:
        cycle32, kind = decode_run_frame(data)
        if kind == RUN_TICK:
            self._tick(cycle32)
        else:
            reason = "run complete" if kind == RUN_STOP_COMPLETE else \
                "the plant stopped with an error (see its log)"
            self.events.put(("control", ControlMsg("stop", reason).encode()))

    def _tick(self, cycle32: int) -> None:
        first = self._cycle is None
        self._cycle = self.gate.admit(cycle32, self.now(), "run tick")  # within the allowance
        if first:
            self.events.put(("control", ControlMsg("start").encode()))
        for frame in self.client.on_tick(self._cycle, first):
            self._send(*frame)
        self._complete = False

    def _deliver(self, q: float, qdot: float, current: float | None, fault: int) -> None:
        if self._cycle is None:
            raise CanFrameError("before_sync", "a state before the first run tick")
        if self._complete:
            raise CanFrameError("duplicate", f"second state in cycle {self._cycle}")
        self._complete = True
        c = self._cycle
        st = StateMsg(c, c * self.control_period_s, q, qdot, current, fault, None)
        self.states += 1
        if self._handler is not None:
            self._handler(st.encode())
        else:
            self.events.put(("state", st.encode()))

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
            self._send(*self.client.capabilities_request())
            self._alive.wait(min(RETRY_S, left))
        return self.caps

    def announce_ready(self, mode: str, pid: int) -> None:
        """ODrive: torque control, passthrough, closed loop; moteus: a query."""
        if mode not in SERVED_MODES[self.protocol]:
            raise BusConfigError(f"joint {self.joint}: {mode} mode refused: its {self.protocol} "
                                 f"drive serves only {', '.join(SERVED_MODES[self.protocol])}")
        self._send_all(self.client.ready(self._cycle))

    def clear_fault(self) -> None:
        """ODrive: Clear_Errors and re-arm; moteus: stop (ends a latched timeout)."""
        self._send_all(self.client.clear())

    def send_command(self, msg: CommandMsg) -> None:
        """Set_Input_Torque, or the moteus command of the mode with its query."""
        value, cut = within_float32(msg.value)  # the drive saturates it (bus.can.guard)
        self.commands_cut += cut
        try:
            frames = self.client.command(msg.mode, value, self._cycle)
        except CanFrameError as exc:  # a mode the protocol does not carry
            self.dropped[exc.reason] += 1
            return
        except (ValueError, OverflowError):
            self.dropped["unencodable"] += 1
            return
        self._send_all(frames)

    def _send_all(self, frames: list[tuple[Any, ...]]) -> None:
        with self._lock:
            for frame in frames:
                self._send(*frame)

    def recv(self, timeout: float) -> AgentEvent | None:
        return super().recv(timeout)
