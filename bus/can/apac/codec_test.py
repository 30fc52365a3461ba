"""Tests of :mod:`bus.can.apac.codec` and the DBC: exact bytes, round trips, rejections, fuzzing."""

from __future__ import annotations

import dataclasses
import math
import random
import struct
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bus.can.apac import codec as cc
from bus.can.apac import make_dbc
from bus.can.apac.codec import CanFrameError
from contract.vocabulary import FAULT_WATCHDOG

NAN = struct.pack("<f", math.nan)
INF = struct.pack("<f", math.inf)
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def f32(x: float) -> float:
    """``x`` rounded to float32, as it comes back from the wire."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


def reject(reason: str, arbitration_id: int, data: bytes, is_fd: bool = False) -> str:
    with pytest.raises(CanFrameError) as info:
        cc.decode_frame(arbitration_id, data, is_fd)
    assert info.value.reason == reason, str(info.value)
    message = str(info.value)
    assert "\n" not in message and message
    return message


# ----------------------------------------------------------------------------- the DBC


def test_committed_dbc_is_the_generated_one():
    with open(make_dbc.DBC_PATH, encoding="utf-8") as fh:
        assert fh.read() == make_dbc.render(make_dbc.DEFAULT_NODES), (
            "bus/can/apac/apac_can.dbc is stale: run python bus/can/apac/make_dbc.py")


def test_dbc_declares_every_message_for_nodes_1_to_8():
    db = cc.database()
    assert cc.max_node_id() == 8
    per_node = [m for m in make_dbc.MESSAGES if not m.broadcast]
    assert len(db.messages) == 1 + 8 * len(per_node)
    for m in per_node:
        for node in range(1, 9):
            msg = db.get_message_by_name(f"Node{node}_{m.name}")
            assert msg.frame_id == node << 5 | m.cmd_id
            assert msg.length == m.length and msg.is_fd == m.fd
            assert msg.comment and "cmd 0x" in msg.comment
    sync = db.get_message_by_name("SYNC")
    assert sync.frame_id == 0x000 and sync.length == 4 and not sync.is_fd
    # every frame fits its format: classical <= 8 bytes, FD frames at most 64
    for msg in db.messages:
        assert msg.length <= (64 if msg.is_fd else 8)
        assert msg.frame_id <= 0x7FF and not msg.is_extended_frame


def test_odrive_command_ids_are_reused_where_the_meaning_matches():
    assert cc.frame_id("Heartbeat", 1) == 1 << 5 | 0x01
    assert cc.frame_id("Get_Encoder_Estimates", 1) == 1 << 5 | 0x09
    assert cc.frame_id("Set_Input_Torque", 1) == 1 << 5 | 0x0E
    assert cc.frame_id("Get_Iq", 1) == 1 << 5 | 0x14
    assert cc.frame_id("Clear_Errors", 1) == 1 << 5 | 0x18
    assert cc.is_fd_frame(cc.frame_id("State_FD", 3))
    assert not cc.is_fd_frame(cc.frame_id("Get_Iq", 3))


# ----------------------------------------------------------------------------- exact bytes


def test_sync_bytes():
    assert cc.encode_sync(1) == (0x000, bytes([1, 0, 0, 0]))
    assert cc.encode_sync(0x12345678) == (0x000, bytes([0x78, 0x56, 0x34, 0x12]))
    assert cc.encode_sync(2**32 + 5) == (0x000, struct.pack("<I", 5))  # wraps


def test_command_bytes():
    assert cc.encode_command(2, "torque", 1.5, 7) == (2 << 5 | 0x0E, struct.pack("<fI", 1.5, 7))
    assert cc.encode_command(1, "current", -0.25, 3) == (1 << 5 | 0x08,
                                                          struct.pack("<fI", -0.25, 3))
    assert cc.encode_command(6, "voltage", 24.0, 2**32 - 1) == (
        6 << 5 | 0x0A, struct.pack("<fI", 24.0, 2**32 - 1))
    assert cc.encode_command_fd(2, "voltage", -3.0, 9) == (
        2 << 5 | 0x1E, struct.pack("<fIB3x", -3.0, 9, 2))
    assert cc.encode_command_fd(8, "torque", 0.5, 1)[1] == struct.pack("<fIB3x", 0.5, 1, 0)
    assert cc.encode_command_fd(8, "current", 0.5, 1)[1] == struct.pack("<fIB3x", 0.5, 1, 1)


def test_state_bytes():
    assert cc.encode_encoder_estimates(3, 0.5, -2.0) == (3 << 5 | 0x09,
                                                          struct.pack("<ff", 0.5, -2.0))
    assert cc.encode_current(4, 1.25, 1.0) == (4 << 5 | 0x14, struct.pack("<ff", 1.25, 1.0))
    assert cc.encode_state_fd(6, 0.1, 0.2, 0.3, 42, fault=5) == (
        6 << 5 | 0x10, struct.pack("<fffII", 0.1, 0.2, 0.3, 42, 5))


def test_command_age_bytes_and_round_trip():
    # byte 6 of the heartbeat, byte 17 of State_FD
    assert cc.encode_heartbeat(1, 5, "idle", "torque", command_age=3)[1] == struct.pack(
        "<IBBBx", 5, 1, 0, 3)
    assert cc.encode_state_fd(6, 0.1, 0.2, 0.3, 42, fault=5, command_age=2)[1] == struct.pack(
        "<fffIBBxx", 0.1, 0.2, 0.3, 42, 5, 2)
    frame = cc.decode_frame(*cc.encode_heartbeat(2, 0, "closed_loop_control", "torque", 255))
    assert frame.command_age == cc.AGE_UNKNOWN
    assert cc.decode_frame(*cc.encode_state_fd(3, 0, 0, 0, 9, 0, 4), is_fd=True).command_age == 4
    with pytest.raises(ValueError, match=r"command_age = 256: must be an int in \[0, 255\]"):
        cc.encode_heartbeat(1, 0, "idle", "torque", 256)
    for cycle, applied in ((0, None), (1, 0), (10, 9), (10, 7), (5, None)):
        assert cc.applied_cycle_of(cycle, cc.command_age(cycle, applied)) == applied
    assert cc.command_age(1000, 0) == 254  # capped: still "held", the cycle is approximate
    assert cc.applied_cycle_of(3, 254) is None


def test_heartbeat_capabilities_clear_errors_bytes():
    assert cc.encode_heartbeat(1, 5, "idle", "torque") == (
        1 << 5 | 0x01, struct.pack("<IBBxx", 5, 1, 0))
    assert cc.encode_heartbeat(2, 0, "closed_loop_control", "voltage")[1] == struct.pack(
        "<IBBxx", 0, 8, 2)
    a, b = cc.encode_capabilities(2, kind="current", has_current_servo=True,
                                  torque_constant=None, max_command=5.0, watchdog_s=0.05,
                                  current_bandwidth_hz=2000.0)
    assert a == (2 << 5 | 0x04, struct.pack("<BBHf", 1, 0b01, 50, 0.0))
    assert b == (2 << 5 | 0x05, struct.pack("<ff", 5.0, 2000.0))
    a, b = cc.encode_capabilities(1, kind="voltage", has_current_servo=False,
                                  torque_constant=0.8, max_command=24.0, watchdog_s=0.1)
    assert a[1] == struct.pack("<BBHf", 2, 0b10, 100, 0.8)
    assert b[1] == struct.pack("<ff", 24.0, 0.0)
    assert cc.encode_clear_errors(5) == (5 << 5 | 0x18, b"\x00")


def test_cantools_decodes_what_the_codec_encodes():
    db = cc.database()
    arb, data = cc.encode_command(2, "torque", 1.5, 7)
    assert db.decode_message(arb, data) == {"Input_Torque": 1.5, "Cycle": 7}
    arb, data = cc.encode_heartbeat(3, FAULT_WATCHDOG, "idle", "current")
    decoded = db.decode_message(arb, data)
    assert decoded["Fault_Watchdog"] == 1 and decoded["Drive_State"] == "IDLE"
    assert decoded["Drive_Kind"] == "CURRENT"


# ----------------------------------------------------------------------------- round trips

ROUND_TRIPS = [
    (cc.encode_sync(123), cc.SyncFrame(cycle=123)),
    (cc.encode_encoder_estimates(1, 0.1, -0.2), cc.EncoderEstimatesFrame(1, f32(0.1), f32(-0.2))),
    (cc.encode_current(8, -3.5, 2.25), cc.CurrentFrame(8, -3.5, 2.25)),
    (cc.encode_command(4, "current", 0.3, 99), cc.CommandFrame(4, "current", f32(0.3), 99)),
    (cc.encode_command(5, "voltage", -12.0, 0), cc.CommandFrame(5, "voltage", -12.0, 0)),
    (cc.encode_heartbeat(7, 7, "closed_loop_control", "torque"),
     cc.HeartbeatFrame(7, 7, "closed_loop_control", "torque")),
    (cc.encode_clear_errors(3), cc.ClearErrorsFrame(3)),
]


@pytest.mark.parametrize(("encoded", "expected"), ROUND_TRIPS)
def test_round_trip(encoded, expected):
    assert cc.decode_frame(*encoded) == expected


def test_fd_round_trips_and_every_node():
    for node in range(1, 9):
        arb, data = cc.encode_state_fd(node, 1.0, -1.0, 0.5, 2**31 + node, fault=2)
        assert len(data) == 20
        assert cc.decode_frame(arb, data, is_fd=True) == cc.StateFrame(
            node, 1.0, -1.0, 0.5, 2**31 + node, 2)
        arb, data = cc.encode_command_fd(node, "torque", -0.75, node)
        assert len(data) == 12
        assert cc.decode_frame(arb, data, is_fd=True) == cc.CommandFrame(
            node, "torque", -0.75, node, fd=True)
        arb, data = cc.encode_command(node, "torque", 1.0, node)
        assert cc.decode_frame(arb, data).node_id == node


def test_capabilities_round_trip_and_merge():
    a, b = cc.encode_capabilities(3, kind="torque", has_current_servo=True, torque_constant=2.5,
                                  max_command=40.0, watchdog_s=0.02, current_bandwidth_hz=1500.0)
    fa, fb = cc.decode_frame(*a), cc.decode_frame(*b)
    assert fa == cc.CapabilitiesAFrame(3, "torque", True, 2.5, 0.02)
    assert fb == cc.CapabilitiesBFrame(3, 40.0, 1500.0)
    assert cc.merge_capabilities(fa, fb) == {
        "kind": "torque", "has_current_servo": True, "torque_constant_known": True,
        "torque_constant": 2.5, "command_unit": "N m", "max_command": 40.0,
        "watchdog_s": 0.02, "current_bandwidth_hz": 1500.0}
    a, b = cc.encode_capabilities(3, kind="voltage", has_current_servo=False,
                                  torque_constant=None, max_command=24.0, watchdog_s=0.05)
    merged = cc.merge_capabilities(cc.decode_frame(*a), cc.decode_frame(*b))
    assert merged["torque_constant"] is None and merged["torque_constant_known"] is False
    assert merged["current_bandwidth_hz"] is None and merged["command_unit"] == "V"
    with pytest.raises(ValueError):
        cc.merge_capabilities(cc.decode_frame(*a), cc.CapabilitiesBFrame(4, 1.0, None))


def test_capabilities_from_the_drive_dataclass():
    from contract.messages import DriveCapabilities

    caps = DriveCapabilities(joint="j1", kind="current", has_current_servo=True,
                             torque_constant_known=False, torque_constant=None,
                             command_unit="A", max_command=10.0, watchdog_s=0.05,
                             current_bandwidth_hz=2000.0)
    a, b = cc.encode_drive_capabilities(1, caps)
    merged = cc.merge_capabilities(cc.decode_frame(*a), cc.decode_frame(*b))
    assert merged == {k: v for k, v in caps.as_dict().items() if k != "joint"}


def test_frames_are_frozen():
    frame = cc.decode_frame(*cc.encode_sync(1))
    with pytest.raises(dataclasses.FrozenInstanceError):
        frame.cycle = 2


# ----------------------------------------------------------------------------- encoder errors


@pytest.mark.parametrize("call", [
    lambda: cc.encode_command(0, "torque", 1.0, 0),          # broadcast node
    lambda: cc.encode_command(9, "torque", 1.0, 0),          # not declared in the DBC
    lambda: cc.encode_command(1, "position", 1.0, 0),
    lambda: cc.encode_command(1, "torque", math.nan, 0),
    lambda: cc.encode_command(1, "torque", math.inf, 0),
    lambda: cc.encode_command(1, "torque", 1e39, 0),          # beyond float32
    lambda: cc.encode_command(1, "torque", 1.0, -1),
    lambda: cc.encode_command(1, "torque", 1.0, 1.5),
    lambda: cc.encode_sync(-1),
    lambda: cc.encode_heartbeat(1, 8, "idle", "torque"),     # undefined fault bit
    lambda: cc.encode_heartbeat(1, 0, "armed", "torque"),
    lambda: cc.encode_state_fd(1, 0.0, 0.0, math.nan, 0),
    lambda: cc.encode_capabilities(1, kind="torque", has_current_servo=True, torque_constant=1.0,
                                   max_command=1.0, watchdog_s=0.0),
    lambda: cc.encode_capabilities(1, kind="torque", has_current_servo=True, torque_constant=1.0,
                                   max_command=0.0, watchdog_s=0.05),
    lambda: cc.encode_capabilities(1, kind="torque", has_current_servo=True, torque_constant=1.0,
                                   max_command=1.0, watchdog_s=0.05, current_bandwidth_hz=-1.0),
])
def test_encoders_refuse_what_cannot_be_sent(call):
    with pytest.raises(ValueError) as info:
        call()
    assert "\n" not in str(info.value)


# ----------------------------------------------------------------------------- rejections


def test_reject_unknown_id():
    reject(cc.REASON_UNKNOWN_ID, 0x7FF, bytes(8))
    reject(cc.REASON_UNKNOWN_ID, 9 << 5 | 0x0E, struct.pack("<fI", 1.0, 0))  # node 9
    reject(cc.REASON_UNKNOWN_ID, 1 << 5 | 0x02, b"")  # ODrive Estop: not in this protocol
    reject(cc.REASON_UNKNOWN_ID, 0x001, bytes(8))  # node 0 carries only SYNC
    assert "0x7FF" in reject(cc.REASON_UNKNOWN_ID, 0x7FF, b"")


def test_reject_wrong_length():
    arb, data = cc.encode_command(2, "torque", 1.5, 7)
    msg = reject(cc.REASON_WRONG_LENGTH, arb, data[:7])
    assert "8" in msg and "7" in msg
    reject(cc.REASON_WRONG_LENGTH, arb, data + b"\x00")
    reject(cc.REASON_WRONG_LENGTH, 0x000, b"\x01\x00\x00")
    arb, data = cc.encode_state_fd(1, 0.0, 0.0, 0.0, 0)
    reject(cc.REASON_WRONG_LENGTH, arb, data + bytes(4), is_fd=True)


def test_reject_wrong_format():
    arb, data = cc.encode_state_fd(1, 0.0, 0.0, 0.0, 0)
    reject(cc.REASON_WRONG_FORMAT, arb, data, is_fd=False)
    arb, data = cc.encode_command(1, "torque", 0.0, 0)
    reject(cc.REASON_WRONG_FORMAT, arb, data, is_fd=True)


@pytest.mark.parametrize("bad", [NAN, INF, struct.pack("<f", -math.inf)])
def test_reject_non_finite(bad):
    arb, _ = cc.encode_command(1, "torque", 0.0, 0)
    assert "Input_Torque" in reject(cc.REASON_NON_FINITE, arb, bad + struct.pack("<I", 0))
    arb, _ = cc.encode_encoder_estimates(1, 0.0, 0.0)
    reject(cc.REASON_NON_FINITE, arb, struct.pack("<f", 0.0) + bad)
    arb, data = cc.encode_state_fd(2, 0.0, 0.0, 0.0, 0)
    reject(cc.REASON_NON_FINITE, arb, data[:8] + bad + data[12:], is_fd=True)
    arb, data = cc.encode_capabilities(1, kind="torque", has_current_servo=True,
                                       torque_constant=None, max_command=1.0,
                                       watchdog_s=0.05)[0]
    # a non-finite float is refused even where the flag says "ignore the value"
    reject(cc.REASON_NON_FINITE, arb, data[:4] + bad)


def test_reject_out_of_range_enum_and_integer():
    arb, _ = cc.encode_heartbeat(1, 0, "idle", "torque")
    assert "Drive_Kind" in reject(cc.REASON_OUT_OF_RANGE, arb, struct.pack("<IBBxx", 0, 1, 3))
    assert "Drive_State" in reject(cc.REASON_OUT_OF_RANGE, arb, struct.pack("<IBBxx", 0, 2, 0))
    arb, data = cc.encode_command_fd(1, "torque", 1.0, 0)
    reject(cc.REASON_OUT_OF_RANGE, arb, data[:8] + b"\x07" + data[9:], is_fd=True)
    arb, data = cc.encode_capabilities(1, kind="torque", has_current_servo=True,
                                       torque_constant=1.0, max_command=1.0, watchdog_s=0.05)[0]
    assert "Watchdog_Ms" in reject(cc.REASON_OUT_OF_RANGE, arb,
                                   data[:2] + b"\x00\x00" + data[4:])


def test_reserved_fault_bits_are_ignored():
    arb, _ = cc.encode_heartbeat(1, 0, "idle", "torque")
    frame = cc.decode_frame(arb, struct.pack("<IBBxx", 0xFFFFFFF9, 1, 0))
    assert frame.fault == FAULT_WATCHDOG


# ----------------------------------------------------------------------------- receiver checks


def test_check_command_accepts_the_expected_command():
    frame = cc.decode_frame(*cc.encode_command(2, "torque", 1.5, 7))
    assert cc.check_command(frame, expected_node=2, expected_cycle=7,
                            expected_mode="torque") is frame
    assert cc.check_command(frame, 2, None) is frame  # realtime: any cycle


@pytest.mark.parametrize(("frame_cycle", "expected", "reason"), [
    (6, 7, cc.REASON_STALE_CYCLE),
    (8, 7, cc.REASON_FUTURE_CYCLE),
    (0, 2**32 - 1, cc.REASON_FUTURE_CYCLE),  # wrapped: 1 ahead
    (2**32 - 1, 0, cc.REASON_STALE_CYCLE),   # wrapped: 1 behind
    (2**32 - 1, 2**32 + 2**32 - 1, None),    # the plant's unbounded counter, modulo 2^32
])
def test_check_command_cycle(frame_cycle, expected, reason):
    frame = cc.CommandFrame(1, "torque", 0.0, frame_cycle)
    if reason is None:
        assert cc.check_command(frame, 1, expected) is frame
        return
    with pytest.raises(CanFrameError) as info:
        cc.check_command(frame, 1, expected)
    assert info.value.reason == reason


def test_check_command_node_mode_kind():
    frame = cc.decode_frame(*cc.encode_command(2, "current", 1.0, 7))
    for kwargs, reason in [
        ({"expected_node": 3, "expected_cycle": 7}, cc.REASON_WRONG_NODE),
        ({"expected_node": 2, "expected_cycle": 7, "expected_mode": "voltage"},
         cc.REASON_WRONG_MODE),
    ]:
        with pytest.raises(CanFrameError) as info:
            cc.check_command(frame, **kwargs)
        assert info.value.reason == reason and "\n" not in str(info.value)
    with pytest.raises(CanFrameError) as info:
        cc.check_command(cc.decode_frame(*cc.encode_sync(7)), 2, 7)
    assert info.value.reason == cc.REASON_WRONG_KIND


def test_check_frame_state_and_sync():
    sync = cc.decode_frame(*cc.encode_sync(10))
    assert cc.check_frame(sync, expected_node=4, expected_cycle=10) is sync  # broadcast
    state = cc.decode_frame(*cc.encode_state_fd(4, 0.0, 0.0, 0.0, 9), is_fd=True)
    with pytest.raises(CanFrameError) as info:
        cc.check_frame(state, 4, 10)
    assert info.value.reason == cc.REASON_STALE_CYCLE
    enc = cc.decode_frame(*cc.encode_encoder_estimates(4, 0.0, 0.0))
    assert cc.check_frame(enc, 4, 10) is enc  # no cycle field: only the node is checked


# ----------------------------------------------------------------------------- speed


def test_encode_decode_time_per_frame():
    n = 2000
    arb, data = cc.encode_command(2, "torque", 1.5, 7)
    t0 = time.perf_counter()
    for i in range(n):
        cc.encode_command(2, "torque", 1.5, i)
    t1 = time.perf_counter()
    for _ in range(n):
        cc.decode_frame(arb, data)
    t2 = time.perf_counter()
    enc_us, dec_us = (t1 - t0) / n * 1e6, (t2 - t1) / n * 1e6
    print(f"encode {enc_us:.1f} us/frame, decode {dec_us:.1f} us/frame")
    # budget 30 us each; asserted with slack for a loaded 2-core CI machine
    assert enc_us < 100 and dec_us < 100


# ----------------------------------------------------------------------------- fuzzing

KNOWN_IDS = sorted(cc.protocol().entries)
SPECIALS = [NAN, INF, struct.pack("<f", -math.inf), struct.pack("<I", 0x7FC00001)]
FUZZ_FRAMES = 10_500
FUZZ_BATCH = 50
FUZZ = settings(deadline=None, database=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def make_frame(rnd) -> tuple[int, bytes, bool]:
    """(id, data, is_fd) from a random source: ids mostly declared, lengths often right,
    float slots sometimes NaN or Inf."""
    pick = rnd.random()
    arb = (rnd.choice(KNOWN_IDS) if pick < 0.7 else rnd.randrange(0x800) if pick < 0.9
           else rnd.randrange(0x20000000))
    entry = cc.protocol().entries.get(arb)
    if entry is not None and rnd.random() < 0.75:
        fd, n = entry.message.is_fd, entry.message.length
    else:
        fd = rnd.random() < 0.5
        n = rnd.choice(FD_LENGTHS if fd else range(9))
    data = bytearray(rnd.getrandbits(8 * n).to_bytes(n, "little") if n else b"")
    if n >= 4 and rnd.random() < 0.2:
        at = rnd.randrange(n // 4) * 4
        data[at:at + 4] = rnd.choice(SPECIALS)
    return arb, bytes(data), fd


def decode_checked(arb: int, data: bytes, fd: bool) -> bool:
    """Decode; only CanFrameError may escape (swallowed here); True if it decoded."""
    try:
        frame = cc.decode_frame(arb, data, fd)
    except CanFrameError as exc:
        assert exc.reason in cc.REASONS
        assert "\n" not in str(exc)
        return False
    for value in dataclasses.astuple(frame):
        if isinstance(value, float):
            assert math.isfinite(value)
    return True


def test_fuzz_10k_random_frames():
    seen = {"frames": 0, "decoded": 0}

    @settings(FUZZ, max_examples=FUZZ_FRAMES // FUZZ_BATCH)
    @given(st.integers(0, 2**64 - 1))
    def run(seed):
        rnd = random.Random(seed)  # hypothesis picks (and reports) the seed of each batch
        for _ in range(FUZZ_BATCH):
            seen["frames"] += 1
            seen["decoded"] += decode_checked(*make_frame(rnd))

    run()
    assert seen["frames"] >= 10_000
    assert seen["decoded"] >= 1_000  # the valid paths are exercised too


@settings(FUZZ, max_examples=300)
@given(st.one_of(st.sampled_from(KNOWN_IDS), st.integers(0, 0x1FFFFFFF)),
       st.sampled_from(FD_LENGTHS).flatmap(lambda n: st.binary(min_size=n, max_size=n)),
       st.booleans())
def test_fuzz_structured(arb, data, fd):
    decode_checked(arb, data, fd)
