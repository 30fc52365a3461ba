"""The moteus multiplex register protocol on CAN-FD, sans-IO: exact bytes of commands,
queries and replies, and one emulated servo.

Facts (mjbots' published reference, ``docs/reference.md`` of the moteus repository; our own
tables, not a copy):

- CAN-FD, 29-bit id ``can_prefix << 16 | 0x8000 (reply requested) | source << 8 |
  destination``; the host is id 0, a servo 1..126, 0x7F broadcast. A reply goes from the
  servo (source) to the host (destination), without the 0x8000 bit.
- A frame is a sequence of subframes: ``0x00 | type << 2 | count`` write, ``0x10 | ...`` read,
  ``0x20 | ...`` reply (``type`` 0 int8, 1 int16, 2 int32, 3 float32; ``count`` 1..3, or 0
  and a varuint count), then the first register as a varuint, then the values (writes and
  replies) of ``count`` consecutive registers; 0x30 / 0x31 write / read error; 0x50 is a NOP,
  which also pads a frame to a CAN-FD length.
- Registers and scalings (int8 / int16 / int32 per LSB; int types' minimum means NaN):
  0x000 mode; 0x001 position [rev] (0.01 / 1e-4 / 1e-5); 0x002 velocity [rev/s]
  (0.1 / 2.5e-4 / 1e-5); 0x003 torque [N m] (0.5 / 0.01 / 1e-3); 0x004 / 0x005 q / d current
  [A] (1 / 0.1 / 1e-3); 0x00d voltage [V] (0.5 / 0.1 / 1e-3); 0x00e temperature [C]
  (1 / 0.1 / 1e-3); 0x00f fault; 0x018 / 0x019 voltage-FOC theta / voltage; 0x01a / 0x01b
  voltage d / q; 0x01c / 0x01d commanded q / d current; 0x020-0x02d position-mode command
  (position, velocity, feedforward torque, kp scale, kd scale, maximum torque, stop position,
  watchdog timeout [s] (0.01 / 1e-3 / 1e-6), ...).
- Modes: 0 stopped, 1 fault, 7 voltage FOC, 8 voltage d/q, 9 current (d/q), 10 position,
  11 position timeout (latched until a stop command).

The emulated servo (:class:`MoteusServo`) reports the output side (``rotor_to_output_ratio``
applied, as moteus does when configured), positions in revolutions.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from contract.vocabulary import FAULT_INVALID_COMMAND, FAULT_STOPPED, FAULT_WATCHDOG

from ..errors import CanFrameError

INT8, INT16, INT32, F32 = 0, 1, 2, 3
WRITE, READ, REPLY = 0x00, 0x10, 0x20
WRITE_ERROR, READ_ERROR, NOP = 0x30, 0x31, 0x50
REPLY_BIT = 0x8000
HOST_ID = 0
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)

# registers
MODE, POSITION, VELOCITY, TORQUE, Q_CURRENT, D_CURRENT = 0x000, 0x001, 0x002, 0x003, 0x004, 0x005
VOLTAGE, TEMPERATURE, FAULT = 0x00D, 0x00E, 0x00F
VFOC_THETA, VFOC_VOLTAGE, VOLTAGE_D, VOLTAGE_Q = 0x018, 0x019, 0x01A, 0x01B
COMMAND_Q_CURRENT, COMMAND_D_CURRENT = 0x01C, 0x01D
COMMAND_POSITION, COMMAND_VELOCITY, COMMAND_FEEDFORWARD_TORQUE = 0x020, 0x021, 0x022
COMMAND_KP_SCALE, COMMAND_KD_SCALE, COMMAND_MAX_TORQUE = 0x023, 0x024, 0x025
COMMAND_TIMEOUT = 0x027
MODEL_NUMBER, FIRMWARE_VERSION, REGISTER_MAP_VERSION = 0x100, 0x101, 0x102

# modes
STOPPED, FAULTED, VOLTAGE_FOC, VOLTAGE_DQ, CURRENT, POSITION_MODE, TIMEOUT = 0, 1, 7, 8, 9, 10, 11

_POS = (0.01, 1e-4, 1e-5)
_VEL = (0.1, 2.5e-4, 1e-5)
_TORQUE = (0.5, 0.01, 1e-3)
_CURRENT = (1.0, 0.1, 1e-3)
_VOLT = (0.5, 0.1, 1e-3)
_TEMP = (1.0, 0.1, 1e-3)
_TIME = (0.01, 1e-3, 1e-6)
_PWM = (1.0 / 127, 1.0 / 32767, 1.0 / 2147483647)
_THETA = (math.pi / 127, math.pi / 32767, math.pi / 2147483647)
_INT = (1.0, 1.0, 1.0)
SCALES: dict[int, tuple[float, float, float]] = {
    MODE: _INT, POSITION: _POS, VELOCITY: _VEL, TORQUE: _TORQUE, Q_CURRENT: _CURRENT,
    D_CURRENT: _CURRENT, 0x006: _POS, VOLTAGE: _VOLT, TEMPERATURE: _TEMP, 0x00A: _TEMP,
    FAULT: _INT, VFOC_THETA: _THETA, VFOC_VOLTAGE: _VOLT, VOLTAGE_D: _VOLT, VOLTAGE_Q: _VOLT,
    COMMAND_Q_CURRENT: _CURRENT, COMMAND_D_CURRENT: _CURRENT,
    0x01E: (0.1 * math.pi, 2.5e-4 * math.pi, 1e-5 * math.pi),
    COMMAND_POSITION: _POS, COMMAND_VELOCITY: _VEL, COMMAND_FEEDFORWARD_TORQUE: _TORQUE,
    COMMAND_KP_SCALE: _PWM, COMMAND_KD_SCALE: _PWM, COMMAND_MAX_TORQUE: _TORQUE, 0x026: _POS,
    COMMAND_TIMEOUT: _TIME, 0x028: _VEL, 0x029: (0.05, 1e-3, 1e-5), 0x02A: _VOLT, 0x02B: _PWM,
    0x02C: _CURRENT, 0x02D: _INT, MODEL_NUMBER: _INT, FIRMWARE_VERSION: _INT,
    REGISTER_MAP_VERSION: _INT,
}
"""Register -> (int8, int16, int32) scale of the registers the emulation reads or writes."""
_INTEGER = frozenset((MODE, FAULT, 0x02D, MODEL_NUMBER, FIRMWARE_VERSION, REGISTER_MAP_VERSION))
_FMT = ("<b", "<h", "<i", "<f")
_SIZE = (1, 2, 4, 4)
_FLT_MAX = 3.4028234663852886e38
_NAN_INT = (-128, -32768, -(1 << 31))
_MAX_INT = (127, 32767, (1 << 31) - 1)

# the emulated identity (answers of 0x100-0x102)
MODEL = 0x0000_0403
FIRMWARE = 0x0001_0004
REGISTER_MAP = 5
SUPPLY_VOLTAGE_V = 24.0
"""The emulated supply (an assumption, docs/hil.md)."""
TEMPERATURE_C = 30.0
"""The emulated board temperature (not modelled)."""


# ----------------------------------------------------------------------------- ids


def command_id(destination: int, source: int = HOST_ID, reply: bool = True,
               prefix: int = 0) -> int:
    """The 29-bit id of a frame from ``source`` to ``destination``."""
    return (prefix << 16) | (REPLY_BIT if reply else 0) | (source << 8) | destination


def split_id(arb: int) -> tuple[int, int, int, bool]:
    """``(prefix, source, destination, reply requested)``."""
    return (arb >> 16) & 0x1FFF, (arb >> 8) & 0x7F, arb & 0x7F, bool(arb & REPLY_BIT)


def pad(data: bytes) -> bytes:
    """Pad with NOPs (0x50) to the next CAN-FD length."""
    n = next(n for n in FD_LENGTHS if n >= len(data))
    return data + bytes([NOP]) * (n - len(data))


# ----------------------------------------------------------------------------- values


def _varuint(x: int) -> bytes:
    out = bytearray()
    while True:
        b = x & 0x7F
        x >>= 7
        if x:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def scale_of(register: int) -> tuple[float, float, float]:
    try:
        return SCALES[register]
    except KeyError:
        raise CanFrameError("unknown_register", f"register 0x{register:03X} is not emulated"
                            ) from None


def pack_value(register: int, resolution: int, value: float) -> bytes:
    """One register value in ``resolution`` (NaN -> the int type's minimum; saturated)."""
    if resolution == F32:
        if abs(value) > _FLT_MAX:  # beyond float32: +-inf, as a float32 register reads
            value = math.copysign(math.inf, value)
        return struct.pack("<f", value)
    if register in _INTEGER:
        return struct.pack(_FMT[resolution], int(value))
    if math.isnan(value):
        return struct.pack(_FMT[resolution], _NAN_INT[resolution])
    raw = round(value / scale_of(register)[resolution])
    hi = _MAX_INT[resolution]
    return struct.pack(_FMT[resolution], max(-hi, min(hi, raw)))


def unpack_value(register: int, resolution: int, raw: bytes) -> float:
    """A register value in SI units (NaN for the int types' minimum)."""
    (v,) = struct.unpack(_FMT[resolution], raw)
    if resolution == F32:
        return float(v)
    if register in _INTEGER:
        return float(v)
    if v == _NAN_INT[resolution]:
        return math.nan
    return v * scale_of(register)[resolution]


def _groups(items: Sequence[tuple[int, int]]) -> list[tuple[int, int, int]]:
    """Runs of consecutive registers of one resolution: ``(first, resolution, count)``."""
    out: list[tuple[int, int, int]] = []
    for reg, res in sorted(items):
        if out and out[-1][1] == res and out[-1][0] + out[-1][2] == reg:
            first, r, n = out[-1]
            out[-1] = (first, r, n + 1)
        else:
            out.append((reg, res, 1))
    return out


def _head(base: int, resolution: int, count: int, first: int) -> bytes:
    if count <= 3:
        return bytes([base | resolution << 2 | count]) + _varuint(first)
    return bytes([base | resolution << 2]) + _varuint(count) + _varuint(first)


def encode_writes(values: Mapping[int, tuple[int, float]]) -> bytes:
    """Write subframes of ``{register: (resolution, value)}``."""
    out = bytearray()
    for first, res, n in _groups([(r, v[0]) for r, v in values.items()]):
        out += _head(WRITE, res, n, first)
        for r in range(first, first + n):
            out += pack_value(r, res, values[r][1])
    return bytes(out)


def encode_reads(registers: Mapping[int, int]) -> bytes:
    """Read subframes of ``{register: resolution}``."""
    out = bytearray()
    for first, res, n in _groups(list(registers.items())):
        out += _head(READ, res, n, first)
    return bytes(out)


def encode_reply(values: Mapping[int, tuple[int, float]]) -> bytes:
    """Reply subframes of ``{register: (resolution, value)}``."""
    out = bytearray()
    for first, res, n in _groups([(r, v[0]) for r, v in values.items()]):
        out += _head(REPLY, res, n, first)
        for r in range(first, first + n):
            out += pack_value(r, res, values[r][1])
    return bytes(out)


@dataclass
class Parsed:
    """A parsed frame: writes and replies ``{register: value}`` (SI units), reads
    ``{register: resolution}``, error subframes ``[(opcode, register, code)]``."""

    writes: dict[int, float] = field(default_factory=dict)
    reads: dict[int, int] = field(default_factory=dict)
    replies: dict[int, float] = field(default_factory=dict)
    errors: list[tuple[int, int, int]] = field(default_factory=list)


def _read_varuint(data: bytes, i: int) -> tuple[int, int]:
    x = shift = 0
    while True:
        if i >= len(data) or shift > 28:
            raise CanFrameError("malformed", "truncated varuint")
        b = data[i]
        i += 1
        x |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return x, i


def parse(data: bytes) -> Parsed:
    """Parse one multiplex frame.

    Raises
    ------
    CanFrameError
        A truncated subframe, an unknown opcode (``malformed``), a register the emulation
        does not know in a write (``unknown_register``).
    """
    data = bytes(data)
    out = Parsed()
    i = 0
    while i < len(data):
        op = data[i]
        i += 1
        if op == NOP:
            continue
        kind = op & 0xF0
        if op in (WRITE_ERROR, READ_ERROR):
            reg, i = _read_varuint(data, i)
            code, i = _read_varuint(data, i)
            out.errors.append((op, reg, code))
            continue
        if kind not in (WRITE, READ, REPLY):
            raise CanFrameError("malformed", f"unknown opcode 0x{op:02X}")
        res, count = (op >> 2) & 3, op & 3
        if count == 0:
            count, i = _read_varuint(data, i)
        first, i = _read_varuint(data, i)
        for reg in range(first, first + count):
            if kind == READ:
                out.reads[reg] = res
                continue
            size = _SIZE[res]
            if i + size > len(data):
                raise CanFrameError("malformed", f"register 0x{reg:03X} truncated")
            raw = data[i:i + size]
            i += size
            if kind == WRITE:
                out.writes[reg] = unpack_value(reg, res, raw)
            elif reg in SCALES:
                out.replies[reg] = unpack_value(reg, res, raw)
    return out


# ----------------------------------------------------------------------------- commands

AGENT_QUERY: dict[int, int] = {MODE: INT8, POSITION: F32, VELOCITY: F32, Q_CURRENT: F32}
"""What our agent queries with every command: float32 state, as the ODrive path; the mode
register carries the timeout (11) and fault (1) states (the fault code is left out: the
command and its reply then fit 24-byte CAN-FD frames)."""


def position_torque(torque: float, query: Mapping[int, int] | None = AGENT_QUERY) -> bytes:
    """Torque through position mode: kp_scale = kd_scale = 0 and the feedforward torque."""
    body = encode_writes({MODE: (INT8, POSITION_MODE)}) + encode_writes({
        COMMAND_FEEDFORWARD_TORQUE: (F32, torque), COMMAND_KP_SCALE: (F32, 0.0),
        COMMAND_KD_SCALE: (F32, 0.0)})
    return pad(body + (encode_reads(query) if query else b""))


def current_dq(q_current: float, d_current: float = 0.0,
               query: Mapping[int, int] | None = AGENT_QUERY) -> bytes:
    """d/q current mode (mode 9): commanded q and d current [A]."""
    body = encode_writes({MODE: (INT8, CURRENT)}) + encode_writes({
        COMMAND_Q_CURRENT: (F32, q_current), COMMAND_D_CURRENT: (F32, d_current)})
    return pad(body + (encode_reads(query) if query else b""))


def voltage_dq(q_voltage: float, d_voltage: float = 0.0,
               query: Mapping[int, int] | None = AGENT_QUERY) -> bytes:
    """Voltage d/q mode (mode 8): d and q voltage [V]."""
    body = encode_writes({MODE: (INT8, VOLTAGE_DQ)}) + encode_writes({
        VOLTAGE_D: (F32, d_voltage), VOLTAGE_Q: (F32, q_voltage)})
    return pad(body + (encode_reads(query) if query else b""))


def stop(query: Mapping[int, int] | None = None) -> bytes:
    """Stop (mode 0): zero output, and the way out of a latched timeout or fault."""
    return pad(encode_writes({MODE: (INT8, STOPPED)}) + (encode_reads(query) if query else b""))


def query_only(query: Mapping[int, int] = AGENT_QUERY) -> bytes:
    """A query without a command."""
    return pad(encode_reads(query))


COMMANDS: dict[str, Callable[[float], bytes]] = {
    "torque": position_torque, "current": current_dq, "voltage": voltage_dq}
"""The frame builder of each APAC mode."""


# ----------------------------------------------------------------------------- the servo


def mode_of(fault: int, commanded_mode: int) -> int:
    """The mode register for our drive's fault bits and the last commanded mode."""
    if fault & FAULT_WATCHDOG:
        return TIMEOUT
    if fault & (FAULT_STOPPED | FAULT_INVALID_COMMAND):
        return FAULTED
    return commanded_mode


def fault_code_of(fault: int) -> int:
    """The fault register (moteus codes 32.. ; 0 in a timeout, which is a mode, not a fault)."""
    if fault & FAULT_STOPPED:
        return 33  # motor driver fault: stopped by the plant's fault policy
    if fault & FAULT_INVALID_COMMAND:
        return 48  # invalid limits / command refused
    return 0


def fault_bits_of(mode: int, fault_code: int) -> int:
    """Our fault bits of a reply's mode and fault register."""
    if mode == TIMEOUT:
        return FAULT_WATCHDOG
    if mode == FAULTED:
        return FAULT_INVALID_COMMAND if fault_code == 48 else FAULT_STOPPED
    return 0


@dataclass
class ServoSample:
    """What the plant measured of one joint (output side, SI units)."""

    q: float = 0.0
    qdot: float = 0.0
    current: float = 0.0
    fault: int = 0


_TURN = 2.0 * math.pi


class MoteusServo:
    """One emulated moteus, sans-IO: parsed frames in, actions and reply bytes out.

    The servo gains of position mode are 0 in the emulation (``servo.pid_position.kp = kd = 0``,
    ``docs/hil.md``): a position-mode command applies its feedforward torque (limited by
    ``maximum torque``), whatever its kp / kd scales. Voltage FOC applies its voltage to the
    armature (the plant's motor is the DC equivalent and has no electrical angle); voltage d/q
    applies ``q`` voltage. The command timeout is the plant drive's watchdog; it latches
    (mode 11) until a stop command.

    Parameters
    ----------
    servo_id : int
    torque_constant : float or None
        h [N m/A] (the torque register is ``h i``; NaN when unknown).
    """

    def __init__(self, servo_id: int, torque_constant: float | None) -> None:
        self.id = servo_id
        self.h = torque_constant
        self.mode = STOPPED
        self.sample = ServoSample()
        self.commands = 0

    def on_writes(self, writes: Mapping[int, float], running: bool = False
                  ) -> list[tuple[str, Any]]:
        """Actions for a frame's writes: ``("command", (mode name, value))``, ``("clear",
        None)`` (a stop). ``running`` (the run has started): a stop of a servo that reports
        no fault (the one stop a client sends in a run ends a latched fault) takes it out of
        the run, and is reported as ``("state_change", what)``; it ends the run."""
        if MODE not in writes:
            if writes:
                raise CanFrameError("wrong_kind", f"servo {self.id}: writes without a mode")
            return []
        mode = int(writes[MODE])
        w = writes.get
        if mode == STOPPED:
            self.mode = STOPPED
            if running and not self.sample.fault:
                return [("state_change", "stop (mode 0)")]
            return [("clear", None), ("command", (None, 0.0))]
        if mode == POSITION_MODE:
            tau = w(COMMAND_FEEDFORWARD_TORQUE, 0.0)
            limit = w(COMMAND_MAX_TORQUE, math.nan)
            if not math.isnan(limit):
                tau = max(-limit, min(limit, tau))
            cmd = ("torque", tau)
        elif mode == CURRENT:
            cmd = ("current", w(COMMAND_Q_CURRENT, 0.0))
        elif mode == VOLTAGE_DQ:
            cmd = ("voltage", w(VOLTAGE_Q, 0.0))
        elif mode == VOLTAGE_FOC:
            cmd = ("voltage", w(VFOC_VOLTAGE, 0.0))
        else:
            raise CanFrameError("out_of_range", f"servo {self.id}: mode {mode} is not emulated "
                                                "(0 stop, 7, 8, 9, 10)")
        if not math.isfinite(cmd[1]):
            raise CanFrameError("not_finite", f"servo {self.id}: mode {mode} value {cmd[1]}")
        self.commands += 1
        if mode_of(self.sample.fault, mode) == mode:
            self.mode = mode
        return [("command", cmd)]

    def register(self, reg: int) -> float:
        """A register's value (SI units; positions in revolutions)."""
        s = self.sample
        if reg == MODE:
            return mode_of(s.fault, self.mode)
        if reg == POSITION:
            return s.q / _TURN
        if reg == VELOCITY:
            return s.qdot / _TURN
        if reg == TORQUE:
            return self.h * s.current if self.h is not None else math.nan
        if reg == Q_CURRENT:
            return s.current
        if reg == D_CURRENT:
            return 0.0
        if reg == VOLTAGE:
            return SUPPLY_VOLTAGE_V
        if reg in (TEMPERATURE, 0x00A):
            return TEMPERATURE_C
        if reg == FAULT:
            return fault_code_of(s.fault)
        if reg == MODEL_NUMBER:
            return MODEL
        if reg == FIRMWARE_VERSION:
            return FIRMWARE
        if reg == REGISTER_MAP_VERSION:
            return REGISTER_MAP
        raise CanFrameError("unknown_register", f"register 0x{reg:03X} is not emulated")

    def reply(self, reads: Mapping[int, int]) -> bytes:
        """The reply to ``reads`` with the latest sample (padded); unknown registers are
        answered with a read error subframe, as moteus does."""
        values: dict[int, tuple[int, float]] = {}
        errors = b""
        for reg, res in reads.items():
            try:
                values[reg] = (res, self.register(reg))
            except CanFrameError:
                errors += bytes([READ_ERROR]) + _varuint(reg) + _varuint(1)
        return pad(encode_reply(values) + errors)


def decode_state(replies: Mapping[int, float]) -> tuple[float, float, float | None, int]:
    """``(q [rad], qdot [rad/s], current [A] or None, fault bits)`` of a reply.

    Raises
    ------
    CanFrameError
        Position or velocity missing or not finite.
    """
    try:
        q, v = replies[POSITION], replies[VELOCITY]
    except KeyError:
        raise CanFrameError("wrong_kind", "reply without position and velocity") from None
    if not (math.isfinite(q) and math.isfinite(v)):
        raise CanFrameError("not_finite", f"reply position {q}, velocity {v}")
    i = replies.get(Q_CURRENT)
    if i is not None and not math.isfinite(i):
        i = None
    fault = fault_bits_of(int(replies.get(MODE, 0)), int(replies.get(FAULT, 0)))
    return q * _TURN, v * _TURN, i, fault


def frames_sizes(query: Iterable[int] = AGENT_QUERY) -> dict[str, int]:
    """The CAN-FD lengths of our agent's frames (for the bus load): command, reply."""
    q = {r: AGENT_QUERY[r] for r in query}
    return {"command": max(len(position_torque(0.0, q)), len(current_dq(0.0, 0.0, q)),
                           len(voltage_dq(0.0, 0.0, q))),
            "reply": len(MoteusServo(1, 1.0).reply(q))}
