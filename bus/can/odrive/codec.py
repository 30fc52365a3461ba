"""ODrive CANSimple (firmware 0.6.x), sans-IO: the frames of one axis as exact bytes.

Facts (ODrive's published CANSimple protocol, ``docs/can-protocol.rst`` of the ODrive
repository, and its DBC for firmware 0.6.10; our own table below, not a copy):

- classical CAN, 11-bit id ``node_id << 5 | cmd_id`` (node id 0..0x3E, 0x3F broadcast),
  little-endian, IEEE-754 float32 for physical values; ``Get_*`` values are sent cyclically
  or on request by a remote (RTR) frame with the same id.
- units: position in turns [rev], velocity in turns/s, torque in N m, current in A.
- ``Heartbeat`` (0x01): ``Axis_Error`` u32 (bytes 0-3), ``Axis_State`` u8 (byte 4),
  ``Procedure_Result`` u8 (byte 5), ``Trajectory_Done_Flag`` (byte 6, bit 0).
- ``Set_Axis_State`` (0x07) u32: 1 IDLE, 8 CLOSED_LOOP_CONTROL; ``Set_Controller_Mode`` (0x0B)
  ``Control_Mode`` u32 (0 voltage, 1 torque, 2 velocity, 3 position), ``Input_Mode`` u32
  (1 passthrough, ...); ``Set_Input_Torque`` (0x0E) float32 N m; ``Estop`` (0x02, no data);
  ``Clear_Errors`` (0x18, ``Identify`` u8); the axis watchdog sets
  ``WATCHDOG_TIMER_EXPIRED`` (0x01000000) and disarms the axis (IDLE).

:data:`MESSAGES` is the profile (what our emulated axis and our client send), from which
``bus/can/odrive/make_dbc.py`` generates ``bus/can/odrive/odrive_cansimple.dbc``; the ``encode_*``
functions below pack the bytes with ``struct`` from the same facts, and a test requires them
to equal both our generated DBC's and the vendor's shipped DBC's encoding.

Units here: the emulated axis reports the *joint* side (an encoder on the output, torque at
the joint, ``docs/hil.md``); the conversion turns <-> rad is :func:`rad_to_turns`.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Any

from contract.vocabulary import FAULT_INVALID_COMMAND, FAULT_STOPPED, FAULT_WATCHDOG

from ..errors import CanFrameError

NODE_SHIFT = 5
CMD_MASK = 0x1F
BROADCAST_NODE = 0x3F

# command ids (CANSimple 0.6.x)
GET_VERSION = 0x00
HEARTBEAT = 0x01
ESTOP = 0x02
GET_ERROR = 0x03
SET_AXIS_STATE = 0x07
GET_ENCODER_ESTIMATES = 0x09
SET_CONTROLLER_MODE = 0x0B
SET_INPUT_TORQUE = 0x0E
GET_IQ = 0x14
GET_BUS_VOLTAGE_CURRENT = 0x17
CLEAR_ERRORS = 0x18
GET_TORQUES = 0x1C

# enumerations
AXIS_STATE = {0: "UNDEFINED", 1: "IDLE", 8: "CLOSED_LOOP_CONTROL"}
IDLE = 1
CLOSED_LOOP_CONTROL = 8
CONTROL_MODE = {0: "VOLTAGE_CONTROL", 1: "TORQUE_CONTROL", 2: "VELOCITY_CONTROL",
                3: "POSITION_CONTROL"}
TORQUE_CONTROL = 1
POSITION_CONTROL = 3
INPUT_MODE = {0: "INACTIVE", 1: "PASSTHROUGH", 2: "VEL_RAMP", 3: "POS_FILTER",
              4: "MIX_CHANNELS", 5: "TRAP_TRAJ", 6: "TORQUE_RAMP", 7: "MIRROR", 8: "TUNING"}
PASSTHROUGH = 1
PROCEDURE_SUCCESS = 0
PROCEDURE_DISARMED = 3

# ODrive axis error bits used by the emulation
ERROR_MISSING_INPUT = 0x40
ERROR_WATCHDOG_TIMER_EXPIRED = 0x0100_0000
ERROR_ESTOP_REQUESTED = 0x0200_0000

# emulated identity: protocol version 2, hardware 4.4 (ODrive Pro), firmware 0.6.10
VERSION = (2, 4, 4, 58, 0, 6, 10, 0)
BUS_VOLTAGE_V = 24.0
"""The emulated DC bus (an assumption, docs/hil.md)."""
HEARTBEAT_PERIOD_S = 0.1
"""ODrive's default heartbeat period (``can.heartbeat_msg_rate_ms`` = 100)."""


def heartbeat_every(control_period_s: float) -> int:
    """Control cycles between two heartbeats of an axis."""
    return max(1, round(HEARTBEAT_PERIOD_S / control_period_s))


@dataclass(frozen=True)
class Signal:
    """One signal: little-endian, DBC start bit and length; ``f`` float32, ``u`` unsigned."""

    name: str
    start: int
    length: int
    kind: str = "u"
    unit: str = ""
    choices: dict[int, str] | None = None


@dataclass(frozen=True)
class Message:
    """One CANSimple message of the profile."""

    name: str
    cmd_id: int
    length: int
    sender: str  # "ODrive" (the axis) | "Master" (the controller)
    signals: tuple[Signal, ...] = field(default=())


MESSAGES: tuple[Message, ...] = (
    Message("Get_Version", GET_VERSION, 8, "ODrive", (
        Signal("Protocol_Version", 0, 8), Signal("Hw_Version_Major", 8, 8),
        Signal("Hw_Version_Minor", 16, 8), Signal("Hw_Version_Variant", 24, 8),
        Signal("Fw_Version_Major", 32, 8), Signal("Fw_Version_Minor", 40, 8),
        Signal("Fw_Version_Revision", 48, 8), Signal("Fw_Version_Unreleased", 56, 8))),
    Message("Heartbeat", HEARTBEAT, 8, "ODrive", (
        Signal("Axis_Error", 0, 32), Signal("Axis_State", 32, 8, choices=AXIS_STATE),
        Signal("Procedure_Result", 40, 8), Signal("Trajectory_Done_Flag", 48, 1))),
    Message("Estop", ESTOP, 0, "Master"),
    Message("Get_Error", GET_ERROR, 8, "ODrive", (
        Signal("Active_Errors", 0, 32), Signal("Disarm_Reason", 32, 32))),
    Message("Set_Axis_State", SET_AXIS_STATE, 8, "Master", (
        Signal("Axis_Requested_State", 0, 32, choices=AXIS_STATE),)),
    Message("Get_Encoder_Estimates", GET_ENCODER_ESTIMATES, 8, "ODrive", (
        Signal("Pos_Estimate", 0, 32, "f", "rev"), Signal("Vel_Estimate", 32, 32, "f", "rev/s"))),
    Message("Set_Controller_Mode", SET_CONTROLLER_MODE, 8, "Master", (
        Signal("Control_Mode", 0, 32, choices=CONTROL_MODE),
        Signal("Input_Mode", 32, 32, choices=INPUT_MODE))),
    Message("Set_Input_Torque", SET_INPUT_TORQUE, 8, "Master", (
        Signal("Input_Torque", 0, 32, "f", "Nm"),)),
    Message("Get_Iq", GET_IQ, 8, "ODrive", (
        Signal("Iq_Setpoint", 0, 32, "f", "A"), Signal("Iq_Measured", 32, 32, "f", "A"))),
    Message("Get_Bus_Voltage_Current", GET_BUS_VOLTAGE_CURRENT, 8, "ODrive", (
        Signal("Bus_Voltage", 0, 32, "f", "V"), Signal("Bus_Current", 32, 32, "f", "A"))),
    Message("Clear_Errors", CLEAR_ERRORS, 1, "Master", (Signal("Identify", 0, 8),)),
    Message("Get_Torques", GET_TORQUES, 8, "ODrive", (
        Signal("Torque_Target", 0, 32, "f", "Nm"), Signal("Torque_Estimate", 32, 32, "f", "Nm"))),
)
BY_CMD = {m.cmd_id: m for m in MESSAGES}
BY_NAME = {m.name: m for m in MESSAGES}
REQUESTABLE = frozenset(m.cmd_id for m in MESSAGES if m.sender == "ODrive")
"""The ``Get_*`` / heartbeat ids an axis answers on a remote frame."""

_F2 = struct.Struct("<ff")
_F1 = struct.Struct("<f4x")
_HB = struct.Struct("<IBBBx")
_U2 = struct.Struct("<II")
_U1 = struct.Struct("<I4x")
_B8 = struct.Struct("<8B")
_TURN = 2.0 * math.pi


def arbitration_id(node: int, cmd: int) -> int:
    """``node << 5 | cmd``."""
    if not 0 <= node <= BROADCAST_NODE or not 0 <= cmd <= CMD_MASK:
        raise ValueError(f"ODrive node id 0..63 and command 0..31, got {node!r}, {cmd!r}")
    return node << NODE_SHIFT | cmd


def split_id(arb: int) -> tuple[int, int]:
    """``(node, cmd)`` of an 11-bit id."""
    return arb >> NODE_SHIFT, arb & CMD_MASK


def rad_to_turns(x: float) -> float:
    """rad -> turns (rev)."""
    return x / _TURN


def turns_to_rad(x: float) -> float:
    """turns (rev) -> rad."""
    return x * _TURN


def _f32(x: float, what: str) -> float:
    if not math.isfinite(x) or abs(x) > 3.4028234663852886e38:
        raise ValueError(f"{what} = {x!r} does not fit a float32")
    return x


# ----------------------------------------------------------------------------- encoders


def encode_heartbeat(node: int, axis_error: int, axis_state: int, procedure_result: int = 0,
                     trajectory_done: bool = True) -> tuple[int, bytes]:
    """Heartbeat (0x01)."""
    return arbitration_id(node, HEARTBEAT), _HB.pack(axis_error & 0xFFFFFFFF, axis_state,
                                                     procedure_result, int(trajectory_done))


def encode_version(node: int, version: tuple[int, ...] = VERSION) -> tuple[int, bytes]:
    """Get_Version (0x00): protocol, hardware major / minor / variant, firmware (4 bytes)."""
    return arbitration_id(node, GET_VERSION), _B8.pack(*version)


def encode_error(node: int, active_errors: int, disarm_reason: int) -> tuple[int, bytes]:
    """Get_Error (0x03)."""
    return arbitration_id(node, GET_ERROR), _U2.pack(active_errors, disarm_reason)


def encode_encoder_estimates(node: int, pos_turns: float, vel_turns_s: float
                             ) -> tuple[int, bytes]:
    """Get_Encoder_Estimates (0x09): position [rev], velocity [rev/s], float32."""
    return arbitration_id(node, GET_ENCODER_ESTIMATES), _F2.pack(
        _f32(pos_turns, "Pos_Estimate"), _f32(vel_turns_s, "Vel_Estimate"))


def encode_iq(node: int, setpoint: float, measured: float) -> tuple[int, bytes]:
    """Get_Iq (0x14): Iq setpoint and measured [A]."""
    return arbitration_id(node, GET_IQ), _F2.pack(_f32(setpoint, "Iq_Setpoint"),
                                                  _f32(measured, "Iq_Measured"))


def encode_torques(node: int, target: float, estimate: float) -> tuple[int, bytes]:
    """Get_Torques (0x1C): torque target and estimate [N m]."""
    return arbitration_id(node, GET_TORQUES), _F2.pack(_f32(target, "Torque_Target"),
                                                       _f32(estimate, "Torque_Estimate"))


def encode_bus_voltage_current(node: int, voltage: float, current: float) -> tuple[int, bytes]:
    """Get_Bus_Voltage_Current (0x17) [V, A]."""
    return arbitration_id(node, GET_BUS_VOLTAGE_CURRENT), _F2.pack(
        _f32(voltage, "Bus_Voltage"), _f32(current, "Bus_Current"))


def encode_set_axis_state(node: int, state: int) -> tuple[int, bytes]:
    """Set_Axis_State (0x07)."""
    return arbitration_id(node, SET_AXIS_STATE), _U1.pack(state)


def encode_set_controller_mode(node: int, control_mode: int = TORQUE_CONTROL,
                               input_mode: int = PASSTHROUGH) -> tuple[int, bytes]:
    """Set_Controller_Mode (0x0B)."""
    return arbitration_id(node, SET_CONTROLLER_MODE), _U2.pack(control_mode, input_mode)


def encode_set_input_torque(node: int, torque: float) -> tuple[int, bytes]:
    """Set_Input_Torque (0x0E): float32 N m, bytes 4-7 zero (DLC 8)."""
    return arbitration_id(node, SET_INPUT_TORQUE), _F1.pack(_f32(torque, "Input_Torque"))


def encode_clear_errors(node: int, identify: int = 0) -> tuple[int, bytes]:
    """Clear_Errors (0x18, DLC 1)."""
    return arbitration_id(node, CLEAR_ERRORS), bytes((identify & 0xFF,))


def encode_estop(node: int) -> tuple[int, bytes]:
    """Estop (0x02, DLC 0)."""
    return arbitration_id(node, ESTOP), b""


# ----------------------------------------------------------------------------- decoding


@dataclass(frozen=True, slots=True)
class OdriveFrame:
    """A decoded CANSimple frame: node, command id, name, signal values (raw ints / floats);
    ``remote``: an RTR request for the message."""

    node: int
    cmd: int
    name: str
    values: dict[str, Any]
    remote: bool = False


def decode(arb: int, data: bytes, remote: bool = False) -> OdriveFrame:
    """Decode and check one 11-bit CANSimple frame of the profile.

    Raises
    ------
    CanFrameError
        Unknown command, too short, not finite (reason ``unknown_id``, ``wrong_length``,
        ``not_finite``); a remote frame for a message an axis does not send (``wrong_kind``).
    """
    if not 0 <= arb <= 0x7FF:
        raise CanFrameError("unknown_id", f"0x{arb:X} is not an 11-bit CANSimple id")
    node, cmd = split_id(arb)
    m = BY_CMD.get(cmd)
    if m is None:
        raise CanFrameError("unknown_id", f"command 0x{cmd:02X} of node {node} is not in the "
                                          "emulated CANSimple profile")
    if remote:
        if cmd not in REQUESTABLE:
            raise CanFrameError("wrong_kind", f"remote frame for {m.name}: not a Get_ message")
        return OdriveFrame(node, cmd, m.name, {}, True)
    need = (max((s.start + s.length for s in m.signals), default=0) + 7) // 8
    if len(data) < need:  # an axis reads the bytes it needs (shorter frames are refused)
        raise CanFrameError("wrong_length", f"{m.name} of node {node} needs >= {need} data "
                                            f"bytes, got {len(data)}")
    raw = int.from_bytes(bytes(data[:8]).ljust(8, b"\0"), "little")
    values: dict[str, Any] = {}
    for s in m.signals:
        bits = (raw >> s.start) & ((1 << s.length) - 1)
        if s.kind == "f":
            v = struct.unpack("<f", bits.to_bytes(4, "little"))[0]
            if not math.isfinite(v):
                raise CanFrameError("not_finite", f"{m.name}.{s.name} of node {node} is {v}")
            values[s.name] = v
        else:
            values[s.name] = bits
    return OdriveFrame(node, cmd, m.name, values)


# ----------------------------------------------------------------------------- fault map


def axis_error_of(fault: int) -> int:
    """The ODrive ``Axis_Error`` bits of our drive's fault bits."""
    e = 0
    if fault & FAULT_WATCHDOG:
        e |= ERROR_WATCHDOG_TIMER_EXPIRED
    if fault & FAULT_STOPPED:
        e |= ERROR_ESTOP_REQUESTED
    if fault & FAULT_INVALID_COMMAND:
        e |= ERROR_MISSING_INPUT
    return e


def fault_of(axis_error: int) -> int:
    """Our fault bits of an ``Axis_Error`` (the inverse of :func:`axis_error_of`; any other
    error bit reads as a stop)."""
    f = 0
    if axis_error & ERROR_WATCHDOG_TIMER_EXPIRED:
        f |= FAULT_WATCHDOG
    if axis_error & ERROR_MISSING_INPUT:
        f |= FAULT_INVALID_COMMAND
    if axis_error & ~(ERROR_WATCHDOG_TIMER_EXPIRED | ERROR_MISSING_INPUT):
        f |= FAULT_STOPPED
    return f


# ----------------------------------------------------------------------------- the axis


@dataclass
class AxisSample:
    """What the plant measured of one joint (joint side, SI units)."""

    q: float = 0.0
    qdot: float = 0.0
    current: float = 0.0
    fault: int = 0


class OdriveAxis:
    """One emulated ODrive axis, sans-IO: frames in, actions out.

    State machine: power-up IDLE, control mode POSITION_CONTROL / PASSTHROUGH (an axis as
    configured out of the box); ``Set_Axis_State(CLOSED_LOOP_CONTROL)`` arms it (when it has
    no error); any error disarms it to IDLE (``Procedure_Result`` DISARMED) until
    ``Clear_Errors`` and a new ``Set_Axis_State``. The torque applied is ``Input_Torque`` when
    armed in TORQUE_CONTROL, else 0 (the motor is off). The axis watchdog is the plant
    drive's (fed by every command, ``drive.watchdog_s``).

    Parameters
    ----------
    node : int
    torque_constant : float or None
        h [N m/A] of the joint (Torque_Estimate = h i; 0 when unknown).
    """

    def __init__(self, node: int, torque_constant: float | None) -> None:
        self.node = node
        self.h = torque_constant or 0.0
        self.state = IDLE
        self.control_mode = POSITION_CONTROL
        self.input_mode = PASSTHROUGH
        self.procedure_result = PROCEDURE_SUCCESS
        self.own_error = 0  # errors of the axis itself (Estop)
        self.input_torque = 0.0
        self.sample = AxisSample()
        self.commands = 0

    @property
    def axis_error(self) -> int:
        return self.own_error | axis_error_of(self.sample.fault)

    @property
    def armed(self) -> bool:
        return self.state == CLOSED_LOOP_CONTROL and not self.axis_error

    def applied_torque(self) -> float:
        """The torque the axis applies for its current input."""
        return self.input_torque if self.armed and self.control_mode == TORQUE_CONTROL else 0.0

    def update(self, sample: AxisSample) -> None:
        """A new plant sample; an error that appears disarms the axis."""
        had = self.axis_error
        self.sample = sample
        if self.axis_error and not had:
            self._disarm()

    def _disarm(self) -> None:
        if self.state != IDLE:
            self.procedure_result = PROCEDURE_DISARMED
        self.state = IDLE

    def on_frame(self, f: OdriveFrame, running: bool = False) -> list[tuple[str, Any]]:
        """Actions for one frame to this node: ``("send", (id, data))``, ``("command",
        torque)`` (the torque to apply now), ``("ready", None)``, ``("clear", None)``;
        ``running`` (the run has started): a frame that takes the axis out of the run's state
        (Estop, IDLE, another control or input mode) is applied, as by an ODrive, and
        reported as ``("state_change", what)`` instead of its zero torque (the frame says
        nothing of its sender: it ends the run, docs/DESIGN.md section 4)."""
        if f.remote:
            return [("send", self.reply(f.cmd))]
        name = f.name
        if name == "Set_Input_Torque":
            self.input_torque = f.values["Input_Torque"]
            self.commands += 1
            return [("command", self.applied_torque())]
        if name == "Set_Axis_State":
            return self._axis_state(f.values["Axis_Requested_State"], running)
        if name == "Set_Controller_Mode":
            return self._controller_mode(f.values["Control_Mode"], f.values["Input_Mode"],
                                         running)
        if name == "Clear_Errors":
            self.own_error = 0
            self.procedure_result = PROCEDURE_SUCCESS
            return [("clear", None)]
        if name == "Estop":
            self.own_error |= ERROR_ESTOP_REQUESTED
            self._disarm()
            return [("state_change", "Estop")] if running else [("command", 0.0)]
        raise CanFrameError("wrong_kind", f"{name} of node {self.node}: an axis sends it, "
                                          "never receives it")

    def _axis_state(self, req: int, running: bool) -> list[tuple[str, Any]]:
        if req == CLOSED_LOOP_CONTROL:  # arming (or re-arming after Clear_Errors)
            if self.axis_error:
                self.procedure_result = PROCEDURE_DISARMED
                return []
            self.state = CLOSED_LOOP_CONTROL
            self.procedure_result = PROCEDURE_SUCCESS
            return [("ready", None)]
        if req == IDLE:
            was = self.state
            self.state = IDLE
            if running and was != IDLE:
                return [("state_change", "Set_Axis_State(IDLE)")]
            return [("command", 0.0)]
        raise CanFrameError("out_of_range", f"Set_Axis_State {req} of node {self.node}: "
                                            "the emulated axis is calibrated (IDLE or "
                                            "CLOSED_LOOP_CONTROL only)")

    def _controller_mode(self, cm: int, im: int, running: bool) -> list[tuple[str, Any]]:
        if cm not in CONTROL_MODE or im not in INPUT_MODE:
            raise CanFrameError("out_of_range", f"Set_Controller_Mode {cm}, {im} of node "
                                                f"{self.node}")
        changed = (cm, im) != (self.control_mode, self.input_mode)
        self.control_mode, self.input_mode = cm, im
        if running and changed:
            return [("state_change", f"Set_Controller_Mode({CONTROL_MODE[cm]}, "
                                     f"{INPUT_MODE[im]})")]
        return []

    def reply(self, cmd: int) -> tuple[int, bytes]:
        """The frame of ``Get_*`` command ``cmd`` with the latest sample."""
        s, n = self.sample, self.node
        if cmd == HEARTBEAT:
            return self.heartbeat()
        if cmd == GET_VERSION:
            return encode_version(n)
        if cmd == GET_ERROR:
            return encode_error(n, self.axis_error, self.axis_error)
        if cmd == GET_ENCODER_ESTIMATES:
            return self.encoder_estimates()
        if cmd == GET_IQ:
            return self.iq()
        if cmd == GET_TORQUES:
            return encode_torques(n, self.applied_torque(), self.h * s.current)
        # bus power = mechanical power (losses not modelled), docs/hil.md
        power = self.h * s.current * s.qdot
        return encode_bus_voltage_current(n, BUS_VOLTAGE_V, power / BUS_VOLTAGE_V)

    def heartbeat(self) -> tuple[int, bytes]:
        reported = IDLE if self.axis_error else self.state
        return encode_heartbeat(self.node, self.axis_error, reported, self.procedure_result)

    def encoder_estimates(self) -> tuple[int, bytes]:
        s = self.sample
        return encode_encoder_estimates(self.node, rad_to_turns(s.q), rad_to_turns(s.qdot))

    def iq(self) -> tuple[int, bytes]:
        setpoint = self.applied_torque() / self.h if self.h else 0.0
        return encode_iq(self.node, setpoint, self.sample.current)
