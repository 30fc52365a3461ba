"""Tests of :mod:`contract.messages`: exact round trips, every rejection, and fuzzing."""

from __future__ import annotations

import math
import os
import struct
from dataclasses import FrozenInstanceError, fields

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from contract.messages import (
    FAULT_MASK,
    MESSAGE_TYPES,
    MODES,
    SCHEMA_VERSION,
    CommandMsg,
    ControlMsg,
    DriveCapabilities,
    MessageError,
    ParamMsg,
    ReadyMsg,
    StateMsg,
)

# the depth of the fuzzing: 10,000 cases, or what the run sets (conftest.py: the unit run)
FUZZ_EXAMPLES = int(os.environ.get("APAC_FUZZ_EXAMPLES", "10000"))
FUZZ = settings(
    max_examples=FUZZ_EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

SPECIAL_FLOATS = [
    0.0,
    -0.0,
    5e-324,  # smallest subnormal
    -2.2250738585072014e-308,
    1.7976931348623157e308,
    0.1,
    1.0 / 3.0,
    math.pi,
    -123456.789e-7,
]


def bits(x: float) -> bytes:
    """The IEEE-754 float64 bit pattern of ``x``."""
    return struct.pack(">d", x)


def valid_examples() -> list:
    return [
        StateMsg(cycle=0, t=0.0, q=0.1, qdot=-0.2, current=1.5, fault=0),
        StateMsg(cycle=2**63, t=1e9, q=-0.0, qdot=5e-324, current=None, fault=FAULT_MASK,
                 applied_cycle=2**63 - 1),
        CommandMsg(cycle=17, mode="voltage", value=-24.0),
        DriveCapabilities(
            joint="shoulder_pan",
            kind="current",
            has_current_servo=True,
            torque_constant_known=True,
            torque_constant=0.0912 * 50,
            command_unit="A",
            max_command=12.5,
            watchdog_s=0.05,
            current_bandwidth_hz=1500.0,
        ),
        DriveCapabilities(
            joint="wrist_3",
            kind="voltage",
            has_current_servo=False,
            torque_constant_known=False,
            torque_constant=None,
            command_unit="V",
            max_command=48.0,
            watchdog_s=0.1,
            current_bandwidth_hz=None,
        ),
        ReadyMsg(joint="elbow", mode="torque", pid=4242),
        ControlMsg(kind="start", reason=""),
        ControlMsg(kind="stop", reason="agent 'elbow' exited with code 1\nsee log"),
    ]


# ----------------------------------------------------------------------- round trips


@pytest.mark.parametrize("msg", valid_examples(), ids=lambda m: type(m).__name__)
def test_round_trip_is_exact(msg):
    data = msg.encode()
    assert isinstance(data, bytes)
    back = type(msg).decode(data)
    assert back == msg
    for f in fields(msg):
        a, b = getattr(msg, f.name), getattr(back, f.name)
        assert type(a) is type(b)
        if type(a) is float:
            assert bits(a) == bits(b)
    assert back.encode() == data


@pytest.mark.parametrize("x", SPECIAL_FLOATS)
def test_floats_are_float64_on_the_wire(x):
    msg = StateMsg(cycle=1, t=abs(x), q=x, qdot=x, current=x, fault=0)
    data = msg.encode()
    assert b"\xcb" + bits(x) in data  # msgpack float64 marker + big-endian bits
    back = StateMsg.decode(data)
    for name in ("q", "qdot", "current"):
        assert bits(getattr(back, name)) == bits(x)
    cmd = CommandMsg(cycle=1, mode="torque", value=x)
    assert bits(CommandMsg.decode(cmd.encode()).value) == bits(x)


finite = st.floats(allow_nan=False, allow_infinity=False)


@settings(max_examples=500, deadline=None)
@given(
    cycle=st.integers(0, 2**64 - 1),
    t=st.floats(min_value=0.0, allow_infinity=False),
    q=finite,
    qdot=finite,
    current=st.none() | finite,
    fault=st.integers(0, FAULT_MASK),
    mode=st.sampled_from(MODES),
    value=finite,
)
def test_round_trip_property(cycle, t, q, qdot, current, fault, mode, value):
    s = StateMsg(cycle=cycle, t=t, q=q, qdot=qdot, current=current, fault=fault)
    s2 = StateMsg.decode(s.encode())
    assert (bits(s2.t), bits(s2.q), bits(s2.qdot)) == (bits(t), bits(q), bits(qdot))
    assert s2.current is None if current is None else bits(s2.current) == bits(current)
    assert (s2.cycle, s2.fault) == (cycle, fault)
    c = CommandMsg(cycle=cycle, mode=mode, value=value)
    c2 = CommandMsg.decode(c.encode())
    assert (c2.cycle, c2.mode, bits(c2.value)) == (cycle, mode, bits(value))


def test_payload_is_a_versioned_map():
    for msg in valid_examples():
        d = msgpack.unpackb(msg.encode())
        assert d["v"] == SCHEMA_VERSION == 1
        assert set(d) == {"v", *(f.name for f in fields(msg))}


def test_absent_current_means_none():
    d = msgpack.unpackb(valid_examples()[0].encode())
    del d["current"]
    assert StateMsg.decode(msgpack.packb(d)).current is None


def test_absent_applied_cycle_means_not_reported():
    d = msgpack.unpackb(valid_examples()[1].encode())
    assert d["applied_cycle"] == 2**63 - 1
    del d["applied_cycle"]
    assert StateMsg.decode(msgpack.packb(d)).applied_cycle is None
    with pytest.raises(MessageError, match=r"StateMsg\.applied_cycle: got -1 \(int\), allowed "
                                           r"an int in \[0, 2\*\*64\) or absent"):
        StateMsg.decode(msgpack.packb({**d, "applied_cycle": -1}))


def test_int_accepted_for_float_and_converted():
    d = {"v": 1, "cycle": 5, "t": 0, "q": 1, "qdot": -2, "current": 3, "fault": 0}
    s = StateMsg.decode(msgpack.packb(d))
    assert [type(getattr(s, n)) for n in ("t", "q", "qdot", "current")] == [float] * 4
    assert (s.q, s.qdot, s.current) == (1.0, -2.0, 3.0)
    assert type(CommandMsg(cycle=1, mode="torque", value=2).value) is float


def test_frozen():
    with pytest.raises(FrozenInstanceError):
        valid_examples()[0].q = 1.0


def test_decode_accepts_buffers_and_zbytes():
    msg = valid_examples()[0]
    data = msg.encode()
    assert StateMsg.decode(bytearray(data)) == msg
    assert StateMsg.decode(memoryview(data)) == msg
    zenoh = pytest.importorskip("zenoh")
    assert StateMsg.decode(zenoh.ZBytes(data)) == msg


def test_info_dict_conversion():
    info = valid_examples()[3]
    d = info.as_dict()
    assert "v" not in d and len(d) == 9
    assert DriveCapabilities.from_mapping(d) == info
    assert DriveCapabilities.from_mapping(info) == info  # attribute access works too
    with pytest.raises(MessageError, match=r"DriveCapabilities\.watchdog_s: missing"):
        DriveCapabilities.from_mapping({k: v for k, v in d.items() if k != "watchdog_s"})


# ----------------------------------------------------------------------- rejections


def wire(msg) -> dict:
    return msgpack.unpackb(msg.encode())


STATE = wire(valid_examples()[0])
CMD = wire(valid_examples()[2])
INFO = wire(valid_examples()[3])
INFO_V = wire(valid_examples()[4])
READY = wire(valid_examples()[5])
CTRL = wire(valid_examples()[6])

REJECTIONS = [
    # (class, payload dict, regex the one-line error must match)
    (StateMsg, {**STATE, "v": 2}, r"StateMsg\.v: got 2 .*allowed 1"),
    (StateMsg, {**STATE, "v": True}, r"StateMsg\.v: got True \(bool\)"),
    (StateMsg, {**STATE, "v": 1.0}, r"StateMsg\.v: got 1\.0 \(float\)"),
    (StateMsg, {k: v for k, v in STATE.items() if k != "v"}, r"StateMsg\.v: missing"),
    (StateMsg, {k: v for k, v in STATE.items() if k != "q"}, r"StateMsg: missing key\(s\) q"),
    (StateMsg, {**STATE, "extra": 1}, r"StateMsg: unexpected key\(s\) 'extra'"),
    (StateMsg, {**STATE, b"q2": 1}, r"StateMsg: unexpected key\(s\) b'q2'"),
    (StateMsg, {**STATE, "cycle": -1}, r"StateMsg\.cycle: got -1 \(int\), allowed an int in \["),
    (StateMsg, {**STATE, "cycle": True}, r"StateMsg\.cycle: got True \(bool\)"),
    (StateMsg, {**STATE, "cycle": 1.0}, r"StateMsg\.cycle: got 1\.0 \(float\)"),
    (StateMsg, {**STATE, "cycle": "1"}, r"StateMsg\.cycle: got '1' \(str\)"),
    (StateMsg, {**STATE, "t": -0.001}, r"StateMsg\.t: .*allowed a finite float >= 0"),
    (StateMsg, {**STATE, "q": math.nan}, r"StateMsg\.q: got nan .*allowed a finite float"),
    (StateMsg, {**STATE, "q": math.inf}, r"StateMsg\.q: got inf"),
    (StateMsg, {**STATE, "qdot": -math.inf}, r"StateMsg\.qdot: got -inf"),
    (StateMsg, {**STATE, "q": True}, r"StateMsg\.q: got True \(bool\)"),
    (StateMsg, {**STATE, "q": None}, r"StateMsg\.q: got None"),
    (StateMsg, {**STATE, "q": [1.0]}, r"StateMsg\.q: got \[1\.0\] \(list\)"),
    (StateMsg, {**STATE, "current": "1"}, r"StateMsg\.current: .*finite float or None"),
    (StateMsg, {**STATE, "current": math.nan}, r"StateMsg\.current: got nan"),
    (StateMsg, {**STATE, "fault": 8}, r"StateMsg\.fault: got 8 .*0b111"),
    (StateMsg, {**STATE, "fault": -1}, r"StateMsg\.fault: got -1"),
    (StateMsg, {**STATE, "fault": False}, r"StateMsg\.fault: got False \(bool\)"),
    (CommandMsg, {**CMD, "mode": "speed"}, r"CommandMsg\.mode: got 'speed' .*'torque' \|"),
    (CommandMsg, {**CMD, "mode": b"torque"}, r"CommandMsg\.mode: got b'torque' \(bytes\)"),
    (CommandMsg, {**CMD, "mode": None}, r"CommandMsg\.mode: got None"),
    (CommandMsg, {**CMD, "value": math.nan}, r"CommandMsg\.value: got nan"),
    (CommandMsg, {**CMD, "value": "1.0"}, r"CommandMsg\.value: got '1\.0'"),
    (CommandMsg, {**CMD, "cycle": -5}, r"CommandMsg\.cycle: got -5"),
    (CommandMsg, {**CMD, "v": 0}, r"CommandMsg\.v: got 0"),
    (CommandMsg, {**CMD, "joint": "x"}, r"CommandMsg: unexpected key\(s\) 'joint'"),
    (DriveCapabilities, {**INFO, "joint": ""}, r"DriveCapabilities\.joint: got '' .*non-empty str"),
    (DriveCapabilities, {**INFO, "joint": "a/b"}, r"DriveCapabilities\.joint: got 'a/b'"),
    (DriveCapabilities, {**INFO, "joint": "a b"}, r"DriveCapabilities\.joint: got 'a b'"),
    (DriveCapabilities, {**INFO, "joint": "j*"}, r"DriveCapabilities\.joint: got 'j\*'"),
    (DriveCapabilities, {**INFO, "joint": 3}, r"DriveCapabilities\.joint: got 3 \(int\)"),
    (DriveCapabilities, {**INFO, "kind": "position"},
     r"DriveCapabilities\.kind: got 'position'.*'voltage'"),
    (DriveCapabilities, {**INFO, "has_current_servo": 1},
     r"DriveCapabilities\.has_current_servo: got 1 \(int\)"),
    (DriveCapabilities, {**INFO, "torque_constant_known": None},
     r"DriveCapabilities\.torque_constant_known"),
    (DriveCapabilities, {**INFO, "torque_constant": None},
     r"DriveCapabilities\.torque_constant: got None"),
    (DriveCapabilities, {**INFO, "torque_constant": 0.0},
     r"DriveCapabilities\.torque_constant: .*non-zero"),
    (DriveCapabilities, {**INFO, "torque_constant": math.inf},
     r"DriveCapabilities\.torque_constant: got inf"),
    (DriveCapabilities, {**INFO_V, "torque_constant": 1.0},
     r"DriveCapabilities\.torque_constant: .*allowed None"),
    (DriveCapabilities, {**INFO, "command_unit": "V"},
     r"DriveCapabilities\.command_unit: got 'V'.*'A' for kind"),
    (DriveCapabilities, {**INFO, "max_command": 0.0},
     r"DriveCapabilities\.max_command: got 0\.0.*> 0"),
    (DriveCapabilities, {**INFO, "max_command": -1}, r"DriveCapabilities\.max_command: got -1"),
    (DriveCapabilities, {**INFO, "watchdog_s": math.nan},
     r"DriveCapabilities\.watchdog_s: got nan"),
    (DriveCapabilities, {**INFO, "current_bandwidth_hz": 0},
     r"DriveCapabilities\.current_bandwidth_hz: got 0"),
    (DriveCapabilities, {**INFO, "current_bandwidth_hz": "x"},
     r"DriveCapabilities\.current_bandwidth_hz"),
    (ReadyMsg, {**READY, "pid": 0}, r"ReadyMsg\.pid: got 0 .*\[1, 2\*\*63\)"),
    (ReadyMsg, {**READY, "pid": 2**63}, r"ReadyMsg\.pid: got 9223372036854775808"),
    (ReadyMsg, {**READY, "pid": True}, r"ReadyMsg\.pid: got True \(bool\)"),
    (ReadyMsg, {**READY, "mode": "pwm"}, r"ReadyMsg\.mode: got 'pwm'"),
    (ReadyMsg, {**READY, "joint": "x" * 129}, r"ReadyMsg\.joint: got 'xxx"),
    (ControlMsg, {**CTRL, "kind": "pause"}, r"ControlMsg\.kind: got 'pause'.*'start' \| 'stop'"),
    (ControlMsg, {**CTRL, "reason": None}, r"ControlMsg\.reason: got None"),
    (ControlMsg, {**CTRL, "reason": "r" * 5000}, r"ControlMsg\.reason: .*<= 4096"),
    (ControlMsg, {"v": 1, "kind": "stop"}, r"ControlMsg: missing key\(s\) reason"),
]


@pytest.mark.parametrize(
    ("cls", "payload", "pattern"),
    REJECTIONS,
    ids=[f"{c.__name__}-{i}" for i, (c, _, _) in enumerate(REJECTIONS)],
)
def test_rejects_invalid_field(cls, payload, pattern):
    data = msgpack.packb(payload)
    with pytest.raises(MessageError, match=pattern) as exc:
        cls.decode(data)
    text = str(exc.value)
    assert "\n" not in text and len(text) < 300
    # constructing the same invalid message directly is refused with the same error
    kwargs = {k: v for k, v in payload.items() if k != "v"}
    v = payload.get("v")
    if set(kwargs) == {f.name for f in fields(cls)} and type(v) is int and v == 1:
        with pytest.raises(MessageError, match=pattern):
            cls(**kwargs)


@pytest.mark.parametrize(
    ("data", "pattern"),
    [
        (b"", r"not valid msgpack"),
        (b"\xc1", r"not valid msgpack \(FormatError\)"),  # reserved byte
        (b"\x81\xa1v\x01\x00", r"not valid msgpack \(ExtraData"),  # trailing byte
        (b"\x85", r"not valid msgpack"),  # truncated map
        (b"\x81\xa1v\xa2\xff\xfe", r"not valid msgpack \(UnicodeDecodeError"),
        (b"\x81\x01\x01", r"not valid msgpack"),  # int map key
        (msgpack.packb([1, 2, 3]), r"payload is a msgpack list, expected a map"),
        (msgpack.packb(1.5), r"payload is a msgpack float, expected a map"),
        (msgpack.packb(None), r"payload is a msgpack NoneType, expected a map"),
        (msgpack.packb({}), r"\.v: missing"),
    ],
)
@pytest.mark.parametrize("cls", MESSAGE_TYPES, ids=lambda c: c.__name__)
def test_rejects_malformed_payload(cls, data, pattern):
    with pytest.raises(MessageError, match=f"^{cls.__name__}.*{pattern}") as exc:
        cls.decode(data)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("obj", ["text", 42, None, [b"\x80"]])
def test_rejects_non_bytes(obj):
    with pytest.raises(MessageError, match=r"^StateMsg: payload is a .*expected bytes"):
        StateMsg.decode(obj)


@pytest.mark.parametrize(
    ("make", "pattern"),
    [
        (lambda: StateMsg(cycle=2**64, t=0.0, q=0.0, qdot=0.0, current=None), r"cycle: got 1844"),
        (lambda: CommandMsg(cycle=2**70, mode="torque", value=0.0), r"CommandMsg\.cycle"),
        (lambda: StateMsg(cycle=1, t=1e400, q=0.0, qdot=0.0, current=None), r"\.t: got inf"),
        (lambda: StateMsg(cycle=1, t=0.0, q=10**400, qdot=0.0, current=None), r"\.q: got 1000"),
        (lambda: ControlMsg(kind="stop", reason="\ud800"), r"ControlMsg\.reason: .*UTF-8"),
        (lambda: ReadyMsg(joint="\ud800", mode="torque", pid=1), r"ReadyMsg\.joint"),
    ],
)
def test_unencodable_messages_cannot_be_built(make, pattern):
    """Whatever can be constructed can be encoded (no OverflowError/UnicodeError later)."""
    with pytest.raises(MessageError, match=pattern):
        make()


@pytest.mark.parametrize("cls", [StateMsg, CommandMsg], ids=lambda c: c.__name__)
def test_cycle_boundary_is_the_last_uint64(cls):
    """2**64 - 1 is built, encoded and decoded; 2**64 (no uint64) is refused when built, by
    the fast check of the fields as by the full validation."""
    make = ((lambda c: StateMsg(cycle=c, t=0.0, q=0.0, qdot=0.0, current=None))
            if cls is StateMsg else (lambda c: CommandMsg(cycle=c, mode="torque", value=0.0)))
    last = make(2**64 - 1)
    assert cls.decode(last.encode()) == last
    with pytest.raises(MessageError, match=rf"^{cls.__name__}\.cycle: got 18446744073709551616"):
        make(2**64)


def test_error_is_a_value_error():
    assert issubclass(MessageError, ValueError)


# ----------------------------------------------------------------------- fuzzing


def check_decoded(msg) -> None:
    """An accepted message is valid: exact types, finite floats, stable re-encoding."""
    for f in fields(msg):
        x = getattr(msg, f.name)
        assert type(x) in (int, float, str, bool, type(None)), (f.name, x)
        if type(x) is float:
            assert math.isfinite(x)
    assert type(msg).decode(msg.encode()) == msg


def decode_or_error(cls, data):
    try:
        msg = cls.decode(data)
    except MessageError as e:
        assert "\n" not in str(e)
        return None
    check_decoded(msg)
    return msg


@pytest.mark.fuzz
@FUZZ
@given(st.binary(max_size=64))
def test_fuzz_random_bytes(data):
    for cls in MESSAGE_TYPES:  # one example feeds every decoder
        decode_or_error(cls, data)


class Fuzzed:
    """Structure-aware fuzzing from one Hypothesis byte string (like libFuzzer's
    FuzzedDataProvider): a single cheap draw per example drives every choice, so
    10,000 examples take seconds, and Hypothesis still shrinks a failure to a short
    byte string. Reading past the end yields zeros, i.e. the first valid choice."""

    def __init__(self, data: bytes) -> None:
        self.data, self.i = data, 0

    def byte(self) -> int:
        b = self.data[self.i] if self.i < len(self.data) else 0
        self.i += 1
        return b

    def take(self, n: int) -> bytes:
        chunk = self.data[self.i : self.i + n]
        self.i += n
        return chunk.ljust(n, b"\0")


# Curated valid values per field; index 0 of every list forms a valid message together.
VALID = {
    "v": [1],
    "cycle": [0, 1, 999, 2**32, 2**64 - 1],
    "t": [0.0, 0.001, 7, 1e9, 5e-324, -0.0],
    "q": [0.0, -0.0, 1.5, -3, 1e300, -5e-324, 2**53],
    "qdot": [0.0, -12.5, 4, 1e-300],
    "current": [None, 0.0, 2.5, -40, 1e-9],
    "fault": [0, 1, 2, 4, 7],
    "applied_cycle": [None, 0, 41, 2**64 - 1],
    "mode": list(MODES),
    "value": [0.0, -0.0, 12.0, -3, 1e10],
    "joint": ["j0", "shoulder_pan_joint", "elbow-2", "\u00e4", "x" * 128],
    "kind": list(MODES),
    "has_current_servo": [False, True],
    "torque_constant_known": [False, True],
    "torque_constant": [None, 4.56, -0.5, 1],
    "command_unit": ["N m", "A", "V"],
    "max_command": [1.0, 1e-3, 250, 5e-324],
    "watchdog_s": [0.1, 1e-4, 2],
    "current_bandwidth_hz": [None, 1000.0, 3, 1e-3],
    "pid": [1, 4242, 2**22, 2**63],
    "ControlMsg.kind": ["start", "stop"],  # per-class override of "kind"
    "reason": ["", "agent 'j0' exited with code 1", "line\nbreak", "r" * 4096],
    "robot": ["two_link", "biped6", "\u00e4", "x" * 128],
    "duration_s": [4.0, 1e-3, 2, 5e-324],
    "cycles": [16000, 0, 2**64 - 1],
    "control_period_s": [0.00025, 1, 5e-324],
    "clock": ["lockstep", "realtime"],
    "name": ["K", "Lambda"],
    "ParamMsg.value": [200.0, 1e-3, 75, 5e-324, 1e300],
}
assert set(VALID) >= {f.name for c in MESSAGE_TYPES for f in fields(c)}
FLOAT_FIELDS = {"t", "q", "qdot", "current", "value", "torque_constant", "max_command",
                "watchdog_s", "current_bandwidth_hz", "duration_s",
                "control_period_s"}  # fmt: skip
STR_FIELDS = {"mode", "joint", "kind", "command_unit", "reason", "robot", "clock", "name"}
# Junk of every msgpack type, and values just outside the allowed sets.
JUNK = [None, True, False, -1, 0, 1, 2, 8, -(2**63), 2**64 - 1, 1.0, -1.0, 0.0, math.nan,
        math.inf, -math.inf, 1e-45, "", "x", "Torque", "torque ", "stop", "start", "N m",
        "j/1", "j 1", "*", "r" * 4097, b"", b"torque", [], [1.0], {}, {"v": 1}, 3.4e38]  # fmt: skip
EXTRA_KEYS = ["x", "", "V", "cycle ", b"v", b"cycle", *VALID]


def fuzzed_value(fz: Fuzzed, cls, name: str, b: int):
    if b < 128:
        choices = VALID.get(f"{cls.__name__}.{name}") or VALID[name]
        return choices[b % len(choices)]
    if b < 160:  # a random value of the field's wire type
        raw = fz.take(8)
        if name in FLOAT_FIELDS:
            return struct.unpack("<d", raw)[0]  # any double: nan, inf, subnormal, ...
        if name in STR_FIELDS:
            return raw[: b % 9].decode("latin-1")  # control chars, spaces, ...
        return int.from_bytes(raw, "little", signed=bool(b & 1))
    return JUNK[b % len(JUNK)]


def fuzzed_map(fz: Fuzzed, cls) -> dict:
    """A map with the keys of ``cls`` (byte 255: key missing), then extra keys."""
    d = {}
    for name in ("v", *(f.name for f in fields(cls))):
        b = fz.byte()
        if b != 255:
            d[name] = fuzzed_value(fz, cls, name, b)
    while fz.byte() >= 248:
        d[EXTRA_KEYS[fz.byte() % len(EXTRA_KEYS)]] = JUNK[fz.byte() % len(JUNK)]
    return d


def test_fuzzed_maps_cover_acceptance_and_rejection():
    for cls in MESSAGE_TYPES:
        assert cls.decode(msgpack.packb(fuzzed_map(Fuzzed(b""), cls)))  # all index 0: valid
        with pytest.raises(MessageError):
            cls.decode(msgpack.packb(fuzzed_map(Fuzzed(b"\xff"), cls)))  # "v" missing


@pytest.mark.fuzz
def test_fuzz_random_maps():
    accepted = dict.fromkeys(MESSAGE_TYPES, 0)

    @FUZZ
    @given(st.binary(max_size=96))
    def run(data):
        for cls in MESSAGE_TYPES:  # one example feeds every decoder, each its own map
            d = fuzzed_map(Fuzzed(data), cls)
            msg = decode_or_error(cls, msgpack.packb(d))
            if msg is None:
                continue
            accepted[cls] += 1
            for name, x in d.items():
                if name == "v":
                    continue
                got = getattr(msg, name)
                assert type(got) is type(x) or (type(x) is int and type(got) is float)
                assert got == (float(x) if type(got) is not type(x) else x)

    run()
    # the fuzzer reaches the accepting path of every decoder, not only rejections
    assert all(accepted.values()), accepted


def test_param_msg_round_trips_and_refuses_what_no_law_takes():
    m = ParamMsg(41, "joint1", "K", 200)
    assert m.value == 200.0 and type(m.value) is float
    assert ParamMsg.decode(m.encode()) == m
    # a plug-in's live parameter is any identifier (its agent drops one its law lacks)
    assert ParamMsg.decode(ParamMsg(1, "joint1", "eta", 2.0).encode()).name == "eta"
    for kw, field in [({"name": "1x"}, "name"), ({"name": "K" * 33}, "name"),
                      ({"name": "a.b"}, "name"), ({"value": 0.0}, "value"),
                      ({"value": -1.0}, "value"), ({"value": math.inf}, "value"),
                      ({"joint": "j/1"}, "joint"), ({"cycle": -1}, "cycle")]:
        args = {"cycle": 1, "joint": "joint1", "name": "K", "value": 1.0, **kw}
        with pytest.raises(MessageError, match=f"^ParamMsg.{field}: ") as e:
            ParamMsg(**args)
        assert "\n" not in str(e.value)
