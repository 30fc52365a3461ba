"""The messages between the plant and the joint agents (schema v1) and their msgpack form.

Every message is a frozen dataclass whose fields are validated at construction, so an
invalid message can neither be built nor decoded. The wire format is a msgpack map whose
keys are the field names plus the schema version ``"v": 1`` (``docs/DESIGN.md`` section 4).
The CAN codec (``bus.can.codec``) carries the same messages as frames.
Floats always travel as msgpack float64 and round-trip bit-exactly (including ``-0.0``).
The msgpack form itself and the hot path that builds and reads the cycle's state and
command payloads without message objects are in :mod:`contract.wire` (its public names are
re-exported here).

Decoding is strict: anything malformed raises :class:`MessageError`, a one-line
``ValueError`` that names the message, the field and the allowed values. Callers on the
hot path count and drop such payloads.

========== ======================== ===========================================
message    key expression           direction
========== ======================== ===========================================
StateMsg   ``apac/<r>/<j>/state``   plant -> agent of joint j, every cycle
CommandMsg ``apac/<r>/<j>/cmd``     agent of joint j -> plant, every cycle
DriveCaps. ``apac/<r>/<j>/info``    queryable reply of the plant for drive j
ReadyMsg   ``apac/<r>/<j>/ready``   agent -> plant, once the agent is set up
ControlMsg ``apac/<r>/control``     plant -> all agents: start / stop
RunInfoMsg ``apac/<r>/run``         queryable reply of the plant: the run it serves
ParamMsg   ``apac/<r>/<j>/param``   plant -> agent of joint j: a live gain, from a cycle on
========== ======================== ===========================================
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import msgpack

from .vocabulary import (
    CLOCKS,
    COMMAND_UNITS,
    FAULT_MASK,
    MODES,
    NAME_RULE,
    is_valid_name,
)
from .wire import (
    _U64,
    SCHEMA_VERSION,
    CommandFields,
    MessageError,
    StateFields,
    _command_fields_ok,
    _fail,
    _fast_command,
    _fast_state,
    _key_error,
    _state_fields_ok,
    _unpack,
    command_head,
    command_heads,
    command_payload,
    expected_command_value,
    state_payload,
)

__all__ = [
    "SCHEMA_VERSION",
    "CONTROL_KINDS",
    "MessageError",
    "StateMsg",
    "CommandMsg",
    "DriveCapabilities",
    "ReadyMsg",
    "ControlMsg",
    "ClearFaultMsg",
    "RunInfoMsg",
    "ParamMsg",
    "MESSAGE_TYPES",
    "StateFields",
    "CommandFields",
    "state_payload",
    "command_payload",
    "expected_command_value",
    "command_head",
    "command_heads",
    "decode_state_fields",
    "decode_command_fields",
]

CONTROL_KINDS = ("start", "stop")
"""Kinds of :class:`ControlMsg`."""

_MISSING = object()  # a field absent from a mapping
_MAX_REASON_LEN = 4096



def _choices(values: tuple[str, ...]) -> str:
    return " | ".join(repr(v) for v in values)


_MODES_TEXT = _choices(MODES)
_CONTROL_TEXT = _choices(CONTROL_KINDS)


def _int(msg: str, field: str, x: Any, lo: int, allowed: str, hi: int = _U64) -> None:
    """Check that ``x`` is an ``int`` (not a ``bool``) with ``lo <= x < hi``."""
    if type(x) is not int or not lo <= x < hi:
        raise _fail(msg, field, x, allowed)


def _float(msg: str, field: str, x: Any, allowed: str = "a finite float") -> float:
    """Return ``x`` as a finite float; ints are accepted and converted, bools are not."""
    t = type(x)
    if t is float:
        if x - x == 0.0:  # False for nan and +-inf
            return x
    elif t is int:
        try:
            return float(x)
        except OverflowError:
            pass
    raise _fail(msg, field, x, allowed)


def _bool(msg: str, field: str, x: Any) -> None:
    if type(x) is not bool:
        raise _fail(msg, field, x, "True | False")


def _name(msg: str, field: str, x: Any) -> None:
    """A joint name usable as one chunk of a Zenoh key expression."""
    if not is_valid_name(x):
        raise _fail(msg, field, x, NAME_RULE)


def _set_float(obj: Any, field: str, x: Any, value: float) -> None:
    """Store the float conversion of an int field value on a frozen dataclass."""
    if value is not x:
        object.__setattr__(obj, field, value)


_new = object.__new__


def _build(cls: type[_Codec], d: dict) -> Any:
    """Instantiate ``cls`` from a dict whose keys were checked, then validate it.

    Equivalent to ``cls(**d)`` without ``"v"``, but twice as fast: a frozen dataclass'
    ``__init__`` goes through ``object.__setattr__`` for each field, while this sets the
    slots through their descriptors.
    """
    obj: Any = _new(cls)
    for name, setter in cls._SETTERS:
        setter(obj, d[name])
    obj.__post_init__()
    return obj


class _Codec:
    """Shared ``decode`` for the message dataclasses (keys -> instance -> validation)."""

    _KEYS: ClassVar[frozenset[str]]  # the wire keys, including "v"
    _SETTERS: ClassVar[tuple]  # ((field name, slot descriptor __set__), ...), set below

    __slots__ = ()

    @classmethod
    def decode(cls, data: bytes) -> Any:
        """Decode and validate a msgpack payload.

        Parameters
        ----------
        data : bytes
            The payload (``bytes``, ``bytearray``, ``memoryview`` or any object with
            ``__bytes__`` such as ``zenoh.ZBytes``).

        Returns
        -------
        message
            An instance of the class it was called on.

        Raises
        ------
        MessageError
            On invalid msgpack, a payload that is not a map, a wrong schema version,
            missing or unexpected keys, or a field value outside its allowed values.
        """
        d = _unpack(cls.__name__, data)
        if d.keys() != cls._KEYS:
            raise _key_error(cls.__name__, d, cls._KEYS)
        return _build(cls, d)


# --------------------------------------------------------------------------- messages


@dataclass(frozen=True, slots=True)
class StateMsg(_Codec):
    """Sensor data of one joint for one control cycle (plant -> agent).

    Parameters
    ----------
    cycle : int
        Control cycle index, 0 <= cycle < 2**64.
    t : float
        Simulated time in s (``cycle * control_period``), finite and >= 0.
    q : float
        Joint position in rad, finite.
    qdot : float
        Joint velocity in rad/s, finite.
    current : float or None
        Measured armature current in A; ``None`` when the drive has no current sensor
        (the key may then also be absent on the wire).
    fault : int
        Fault bit set, a combination of ``contract.Fault`` bits (0 when healthy).
    applied_cycle : int or None
        The cycle whose command the drive applied over the period that ended at this sample
        (``cycle - 1`` unless that command was late and the previous one was held); ``None``
        when not reported (no command yet, or a transport that does not carry it); an absent
        key means ``None`` (payloads of the first v1 encoder decode unchanged).
    """

    cycle: int
    t: float
    q: float
    qdot: float
    current: float | None
    fault: int = 0
    applied_cycle: int | None = None

    _KEYS: ClassVar[frozenset[str]] = frozenset(
        ("v", "cycle", "t", "q", "qdot", "current", "fault", "applied_cycle")
    )

    def __post_init__(self) -> None:
        # fast path: every field already of its exact type and in range
        c, t, q, qd, i, f = self.cycle, self.t, self.q, self.qdot, self.current, self.fault
        a = self.applied_cycle
        if _state_fields_ok(c, t, q, qd, i, f, a):
            return
        self._check()

    def _check(self) -> None:
        """Full validation with int -> float conversion and a precise error."""
        n = "StateMsg"
        _int(n, "cycle", self.cycle, 0, "an int in [0, 2**64)")
        x: float | None = self.t
        _set_float(self, "t", x, _float(n, "t", x, "a finite float >= 0"))
        if self.t < 0.0:
            raise _fail(n, "t", x, "a finite float >= 0")
        x = self.q
        _set_float(self, "q", x, _float(n, "q", x))
        x = self.qdot
        _set_float(self, "qdot", x, _float(n, "qdot", x))
        x = self.current
        if x is not None:
            _set_float(self, "current", x, _float(n, "current", x, "a finite float or None"))
        x = self.fault
        if type(x) is not int or x & ~FAULT_MASK or x < 0:
            raise _fail(n, "fault", x, f"an int bit set within {FAULT_MASK:#05b}")
        if self.applied_cycle is not None:
            _int(n, "applied_cycle", self.applied_cycle, 0, "an int in [0, 2**64) or absent")

    @classmethod
    def decode(cls, data: bytes) -> StateMsg:
        """Decode and validate a state payload; an absent ``current`` or ``applied_cycle``
        means ``None``.

        Parameters
        ----------
        data : bytes
            The msgpack payload.

        Returns
        -------
        StateMsg
            The decoded message.

        Raises
        ------
        MessageError
            On any malformed payload or field.
        """
        # fast path: a bytes payload of a full, well-typed map is accepted by the checks of
        # __post_init__'s fast path (_state_fields_ok); anything else takes the full decoder
        # below, which gives the precise one-line error
        got = _fast_state(data)
        if got is not None:
            obj: StateMsg = _new(cls)
            _set_state(obj, *got)
            return obj
        d = _unpack("StateMsg", data)
        if "current" not in d:
            d["current"] = None
        if "applied_cycle" not in d:
            d["applied_cycle"] = None
        if d.keys() != cls._KEYS:
            raise _key_error("StateMsg", d, cls._KEYS)
        return _build(cls, d)

    def encode(self) -> bytes:
        """Encode as a msgpack map (floats as float64).

        Returns
        -------
        bytes
            The payload.
        """
        return state_payload(self.cycle, self.t, self.q, self.qdot, self.current, self.fault,
                             self.applied_cycle)


@dataclass(frozen=True, slots=True)
class CommandMsg(_Codec):
    """Command of one joint for one control cycle (agent -> plant).

    Parameters
    ----------
    cycle : int
        The cycle of the :class:`StateMsg` this command answers, 0 <= cycle < 2**64.
    mode : str
        One of :data:`MODES`: ``"torque"`` | ``"current"`` | ``"voltage"``.
    value : float
        Command value in the unit of the mode (N m | A | V), finite.
    """

    cycle: int
    mode: str
    value: float

    _KEYS: ClassVar[frozenset[str]] = frozenset(("v", "cycle", "mode", "value"))

    def __post_init__(self) -> None:
        c, m, x = self.cycle, self.mode, self.value
        if _command_fields_ok(c, m, x):
            return
        self._check()

    def _check(self) -> None:
        """Full validation with int -> float conversion and a precise error."""
        n = "CommandMsg"
        _int(n, "cycle", self.cycle, 0, "an int in [0, 2**64)")
        if type(self.mode) is not str or self.mode not in MODES:
            raise _fail(n, "mode", self.mode, _MODES_TEXT)
        x = self.value
        _set_float(self, "value", x, _float(n, "value", x))

    def encode(self) -> bytes:
        """Encode as a msgpack map (floats as float64).

        Returns
        -------
        bytes
            The payload.
        """
        return command_payload(self.cycle, self.mode, self.value)

    @classmethod
    def decode(cls, data: bytes) -> CommandMsg:
        """Decode and validate a command payload (see :meth:`_Codec.decode`).

        Parameters
        ----------
        data : bytes
            The msgpack payload.

        Returns
        -------
        CommandMsg
            The decoded message.

        Raises
        ------
        MessageError
            On any malformed payload or field.
        """
        got = _fast_command(data)  # fast path, as in StateMsg.decode
        if got is not None:
            obj: CommandMsg = _new(cls)
            _set_command(obj, *got)
            return obj
        # (no zero-argument super() in a slots dataclass: the decorator makes a new class)
        return _Codec.decode.__func__(cls, data)  # type: ignore[attr-defined]


_INFO_FIELDS = (
    "joint",
    "kind",
    "has_current_servo",
    "torque_constant_known",
    "torque_constant",
    "command_unit",
    "max_command",
    "watchdog_s",
    "current_bandwidth_hz",
)


@dataclass(frozen=True, slots=True)
class DriveCapabilities(_Codec):
    """What one drive can do: what a drive advertises and an agent selects its mode from.

    The one form of a drive's capabilities: the emulated drive builds it, the Zenoh ``info``
    queryable answers with its msgpack form, the CAN port carries it as two frames
    (``Capabilities_A`` / ``Capabilities_B``). :meth:`as_dict` / :meth:`from_mapping` convert
    to and from plain mappings (JSON, checkpoints).

    Parameters
    ----------
    joint : str
        Joint name (a valid key-expression chunk).
    kind : str
        Command mode the drive accepts, one of :data:`MODES`.
    has_current_servo : bool
        Whether the drive closes a current loop itself.
    torque_constant_known : bool
        Whether the controller may use the torque constant.
    torque_constant : float or None
        Joint-side torque constant ``h = N * K_t`` in N m/A (finite, non-zero) when
        ``torque_constant_known``, else ``None``.
    command_unit : str
        ``COMMAND_UNITS[kind]``: ``"N m"`` | ``"A"`` | ``"V"``.
    max_command : float
        Saturation of the command, > 0.
    watchdog_s : float
        Command watchdog timeout in s, > 0.
    current_bandwidth_hz : float or None
        Bandwidth of the drive's current loop in Hz (> 0), or ``None``.
    """

    joint: str
    kind: str
    has_current_servo: bool
    torque_constant_known: bool
    torque_constant: float | None
    command_unit: str
    max_command: float
    watchdog_s: float
    current_bandwidth_hz: float | None

    _KEYS: ClassVar[frozenset[str]] = frozenset(("v", *_INFO_FIELDS))

    def __post_init__(self) -> None:
        n = "DriveCapabilities"
        _name(n, "joint", self.joint)
        if type(self.kind) is not str or self.kind not in MODES:
            raise _fail(n, "kind", self.kind, _MODES_TEXT)
        _bool(n, "has_current_servo", self.has_current_servo)
        _bool(n, "torque_constant_known", self.torque_constant_known)
        x = self.torque_constant
        if self.torque_constant_known:
            v = _float(n, "torque_constant", x, "a finite non-zero float (torque_constant_known)")
            if v == 0.0:
                raise _fail(
                    n, "torque_constant", x, "a finite non-zero float (torque_constant_known)"
                )
            _set_float(self, "torque_constant", x, v)
        elif x is not None:
            raise _fail(n, "torque_constant", x, "None (torque_constant_known is False)")
        unit = COMMAND_UNITS[self.kind]
        if type(self.command_unit) is not str or self.command_unit != unit:
            raise _fail(n, "command_unit", self.command_unit, f"{unit!r} for kind {self.kind!r}")
        for f in ("max_command", "watchdog_s"):
            x = getattr(self, f)
            v = _float(n, f, x, "a finite float > 0")
            if v <= 0.0:
                raise _fail(n, f, x, "a finite float > 0")
            _set_float(self, f, x, v)
        x = self.current_bandwidth_hz
        if x is not None:
            v = _float(n, "current_bandwidth_hz", x, "a finite float > 0 or None")
            if v <= 0.0:
                raise _fail(n, "current_bandwidth_hz", x, "a finite float > 0 or None")
            _set_float(self, "current_bandwidth_hz", x, v)

    def as_dict(self) -> dict[str, Any]:
        """Return the capabilities as a plain dict (the fields, without ``"v"``).

        Returns
        -------
        dict
            ``{field: value}`` for the nine fields, e.g. ``DriveCapabilities(**d)``.
        """
        return {f: getattr(self, f) for f in _INFO_FIELDS}

    @classmethod
    def from_mapping(cls, caps: Any) -> DriveCapabilities:
        """Build from a mapping or an object with the capability attributes.

        Parameters
        ----------
        caps : Mapping or object
            A dict with the nine fields, or e.g. a ``DriveCapabilities`` dataclass.
            Other keys / attributes are ignored.

        Returns
        -------
        DriveCapabilities
            The validated message.

        Raises
        ------
        MessageError
            If a field is missing or invalid.
        """
        get = caps.get if isinstance(caps, Mapping) else lambda f, d: getattr(caps, f, d)
        values = {}
        for f in _INFO_FIELDS:
            v = get(f, _MISSING)
            if v is _MISSING:
                raise MessageError(f"DriveCapabilities.{f}: missing in {type(caps).__name__}")
            values[f] = v
        return cls(**values)

    def encode(self) -> bytes:
        """Encode as a msgpack map (floats as float64).

        Returns
        -------
        bytes
            The payload.
        """
        d = {"v": SCHEMA_VERSION}
        for f in _INFO_FIELDS:
            d[f] = getattr(self, f)
        return msgpack.packb(d)


@dataclass(frozen=True, slots=True)
class ReadyMsg(_Codec):
    """An agent announces that it is set up and which command mode it selected.

    Parameters
    ----------
    joint : str
        Joint name (a valid key-expression chunk).
    mode : str
        Selected command mode, one of :data:`MODES`.
    pid : int
        Process id of the agent, 0 < pid < 2**63 (for supervision).
    """

    joint: str
    mode: str
    pid: int

    _KEYS: ClassVar[frozenset[str]] = frozenset(("v", "joint", "mode", "pid"))

    def __post_init__(self) -> None:
        n = "ReadyMsg"
        _name(n, "joint", self.joint)
        if type(self.mode) is not str or self.mode not in MODES:
            raise _fail(n, "mode", self.mode, _MODES_TEXT)
        _int(n, "pid", self.pid, 1, "an int in [1, 2**63)", 1 << 63)

    def encode(self) -> bytes:
        """Encode as a msgpack map.

        Returns
        -------
        bytes
            The payload.
        """
        return msgpack.packb(
            {"v": SCHEMA_VERSION, "joint": self.joint, "mode": self.mode, "pid": self.pid}
        )


@dataclass(frozen=True, slots=True)
class ControlMsg(_Codec):
    """Run control from the plant to every agent.

    Parameters
    ----------
    kind : str
        ``"start"`` (all agents are ready, the first state follows) or ``"stop"``
        (the run ends; agents exit).
    reason : str
        Human-readable reason (may be empty), at most 4096 characters, UTF-8 encodable.
    """

    kind: str
    reason: str = ""

    _KEYS: ClassVar[frozenset[str]] = frozenset(("v", "kind", "reason"))

    def __post_init__(self) -> None:
        n = "ControlMsg"
        if type(self.kind) is not str or self.kind not in CONTROL_KINDS:
            raise _fail(n, "kind", self.kind, _CONTROL_TEXT)
        r = self.reason
        allowed = f"a UTF-8 encodable str of <= {_MAX_REASON_LEN} characters"
        if type(r) is not str or len(r) > _MAX_REASON_LEN:
            raise _fail(n, "reason", r, allowed)
        try:
            r.encode()
        except UnicodeEncodeError:  # lone surrogates: msgpack could not encode it
            raise _fail(n, "reason", r, allowed) from None

    def encode(self) -> bytes:
        """Encode as a msgpack map.

        Returns
        -------
        bytes
            The payload.
        """
        return msgpack.packb({"v": SCHEMA_VERSION, "kind": self.kind, "reason": self.reason})


@dataclass(frozen=True, slots=True)
class ClearFaultMsg(_Codec):
    """An agent asks its drive to clear a latched fault and re-arm (after a restart).

    Parameters
    ----------
    joint : str
        Joint name (a valid key-expression chunk).
    """

    joint: str

    _KEYS: ClassVar[frozenset[str]] = frozenset(("v", "joint"))

    def __post_init__(self) -> None:
        _name("ClearFaultMsg", "joint", self.joint)

    def encode(self) -> bytes:
        """Encode as a msgpack map.

        Returns
        -------
        bytes
            The payload.
        """
        return msgpack.packb({"v": SCHEMA_VERSION, "joint": self.joint})


@dataclass(frozen=True, slots=True)
class RunInfoMsg(_Codec):
    """What run a plant serves (the reply of its ``apac/<robot>/run`` queryable): an agent
    refuses to join a run of another length or period, a second plant of the same robot
    refuses to start, and ``apac ls`` lists the runs of a network.

    Parameters
    ----------
    robot : str
        Robot name (a valid key-expression chunk).
    duration_s : float
        Simulated length of the run in s, > 0.
    cycles : int
        Control cycles of the run, >= 0.
    control_period_s : float
        Control period in s, > 0.
    clock : str
        ``"lockstep"`` | ``"realtime"``.
    pid : int
        Process id of the plant, 0 < pid < 2**63.
    """

    robot: str
    duration_s: float
    cycles: int
    control_period_s: float
    clock: str
    pid: int

    _KEYS: ClassVar[frozenset[str]] = frozenset(
        ("v", "robot", "duration_s", "cycles", "control_period_s", "clock", "pid"))

    def __post_init__(self) -> None:
        n = "RunInfoMsg"
        _name(n, "robot", self.robot)
        for f in ("duration_s", "control_period_s"):
            x = getattr(self, f)
            v = _float(n, f, x, "a finite float > 0")
            if v <= 0.0:
                raise _fail(n, f, x, "a finite float > 0")
            _set_float(self, f, x, v)
        _int(n, "cycles", self.cycles, 0, "an int in [0, 2**64)")
        if type(self.clock) is not str or self.clock not in CLOCKS:
            raise _fail(n, "clock", self.clock, _choices(CLOCKS))
        _int(n, "pid", self.pid, 1, "an int in [1, 2**63)", 1 << 63)

    def encode(self) -> bytes:
        """Encode as a msgpack map (floats as float64).

        Returns
        -------
        bytes
            The payload.
        """
        return msgpack.packb({"v": SCHEMA_VERSION, "robot": self.robot,
                              "duration_s": self.duration_s, "cycles": self.cycles,
                              "control_period_s": self.control_period_s,
                              "clock": self.clock, "pid": self.pid})


@dataclass(frozen=True, slots=True)
class ParamMsg(_Codec):
    """A live gain change (``apac run --live``): joint ``joint``'s law uses ``name = value``
    from cycle ``cycle`` on (applied by its agent before that cycle's command).

    Parameters
    ----------
    cycle : int
        First cycle with the new value, in [0, 2**64).
    joint : str
        Joint name (a valid key-expression chunk).
    name : str
        The live parameter of the joint's law (APAC's and PD's: ``"K"`` | ``"Lambda"``; a
        plug-in's: its ``live_params``): a Python identifier of at most 32 characters. The
        agent drops and counts a name its law does not take (``refused_param``).
    value : float
        Its new value, a finite float > 0.
    """

    cycle: int
    joint: str
    name: str
    value: float

    _KEYS: ClassVar[frozenset[str]] = frozenset(("v", "cycle", "joint", "name", "value"))

    def __post_init__(self) -> None:
        n = "ParamMsg"
        _int(n, "cycle", self.cycle, 0, "an int in [0, 2**64)")
        _name(n, "joint", self.joint)
        if type(self.name) is not str or not self.name.isidentifier() or len(self.name) > 32:
            raise _fail(n, "name", self.name, "an identifier of at most 32 characters")
        v = _float(n, "value", self.value, "a finite float > 0")
        if v <= 0.0:
            raise _fail(n, "value", self.value, "a finite float > 0")
        _set_float(self, "value", self.value, v)

    def encode(self) -> bytes:
        """Encode as a msgpack map (the value as float64).

        Returns
        -------
        bytes
            The payload.
        """
        return msgpack.packb({"v": SCHEMA_VERSION, "cycle": self.cycle, "joint": self.joint,
                              "name": self.name, "value": self.value})


MESSAGE_TYPES = (StateMsg, CommandMsg, DriveCapabilities, ReadyMsg, ControlMsg, ClearFaultMsg,
                 RunInfoMsg, ParamMsg)
"""Every message class of this module."""

for _cls in MESSAGE_TYPES:
    _cls._SETTERS = tuple((f.name, _cls.__dict__[f.name].__set__) for f in fields(_cls))
    assert _cls._KEYS == frozenset(("v", *(f.name for f in fields(_cls))))
del _cls


_S = {n: StateMsg.__dict__[n].__set__ for n in StateMsg._KEYS - {"v"}}
_C = {n: CommandMsg.__dict__[n].__set__ for n in CommandMsg._KEYS - {"v"}}
_s_cycle, _s_t, _s_q, _s_qdot = _S["cycle"], _S["t"], _S["q"], _S["qdot"]
_s_current, _s_fault, _s_applied = _S["current"], _S["fault"], _S["applied_cycle"]
_c_cycle, _c_mode, _c_value = _C["cycle"], _C["mode"], _C["value"]


def _set_state(obj: StateMsg, c: int, t: float, q: float, qd: float, i: float | None,
               f: int, a: int | None) -> None:
    """Set the slots of a decoded, already checked state (no __init__, no __post_init__)."""
    _s_cycle(obj, c)
    _s_t(obj, t)
    _s_q(obj, q)
    _s_qdot(obj, qd)
    _s_current(obj, i)
    _s_fault(obj, f)
    _s_applied(obj, a)


def _set_command(obj: CommandMsg, c: int, m: str, x: float) -> None:
    """Set the slots of a decoded, already checked command."""
    _c_cycle(obj, c)
    _c_mode(obj, m)
    _c_value(obj, x)


# --------------------------------------------------------------------------- hot-path codecs
def decode_state_fields(data: bytes) -> StateFields:
    """The fields of a state payload, checked as :meth:`StateMsg.decode` checks them.

    Parameters
    ----------
    data : bytes
        The msgpack payload.

    Returns
    -------
    tuple
        ``(cycle, t, q, qdot, current, fault, applied_cycle)``; an absent ``current`` or
        ``applied_cycle`` is None.

    Raises
    ------
    MessageError
        On any malformed payload or field (the one-line error of :meth:`StateMsg.decode`).
    """
    got = _fast_state(data)
    if got is not None:
        return got
    m = StateMsg.decode(data)
    return m.cycle, m.t, m.q, m.qdot, m.current, m.fault, m.applied_cycle


def decode_command_fields(data: bytes) -> CommandFields:
    """The fields of a command payload, checked as :meth:`CommandMsg.decode` checks them.

    Parameters
    ----------
    data : bytes
        The msgpack payload.

    Returns
    -------
    tuple
        ``(cycle, mode, value)``.

    Raises
    ------
    MessageError
        On any malformed payload or field.
    """
    got = _fast_command(data)
    if got is not None:
        return got
    msg = CommandMsg.decode(data)
    return msg.cycle, msg.mode, msg.value
