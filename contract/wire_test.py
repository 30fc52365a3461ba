"""Tests of :mod:`contract.wire`: the hot-path codecs write ``msgpack.packb``'s bytes and read
what the message decoders read, and refuse what they refuse, with the same one-line error."""

from __future__ import annotations

import math
import struct

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from contract.messages import (
    MODES,
    CommandMsg,
    MessageError,
    StateMsg,
    decode_command_fields,
    decode_state_fields,
)
from contract.messages_test import FUZZ_EXAMPLES, REJECTIONS
from contract.wire import (
    command_head,
    command_heads,
    command_payload,
    expected_command_value,
    state_payload,
    state_payloads,
)

_INT_EDGES = [0, 1, 127, 128, 255, 256, 65535, 65536, 2**32 - 1, 2**32, 2**64 - 1]


@pytest.mark.parametrize("c", _INT_EDGES)
def test_hot_path_encoders_write_packb_bytes(c: int) -> None:
    """StateMsg / CommandMsg.encode write what msgpack.packb writes for their map, for
    every int width and for None, -0.0 and the smallest subnormal."""
    for cur, app in ((None, None), (-0.0, c), (5e-324, 0)):
        s = StateMsg(c, 0.25, -0.0, 1e300, cur, 5, app)
        want = msgpack.packb({"v": 1, "cycle": c, "t": 0.25, "q": -0.0, "qdot": 1e300,
                              "current": cur, "fault": 5, "applied_cycle": app})
        assert s.encode() == want
        back = StateMsg.decode(want)
        assert back == s and math.copysign(1.0, back.q) == -1.0
    for mode in ("torque", "current", "voltage"):
        m = CommandMsg(c, mode, -1.5e-7)
        want = msgpack.packb({"v": 1, "cycle": c, "mode": mode, "value": -1.5e-7})
        assert m.encode() == want
        assert CommandMsg.decode(want) == m


@pytest.mark.parametrize("payload", [
    {"v": 1, "cycle": True, "mode": "torque", "value": 1.0},
    {"v": True, "cycle": 1, "mode": "torque", "value": 1.0},
    {"v": 1, "cycle": 1, "mode": "torque", "value": float("nan")},
    {"v": 1, "cycle": 1, "mode": "speed", "value": 1.0},
    {"v": 1, "cycle": 1, "mode": "torque", "value": 1.0, "x": 2},
    {"v": 1, "cycle": 1, "mode": "torque", "valu": 1.0},
])
def test_command_fast_path_refuses_what_the_full_decoder_refuses(payload: dict) -> None:
    with pytest.raises(MessageError):
        CommandMsg.decode(msgpack.packb(payload))


def test_command_fast_path_converts_int_value_like_the_full_decoder() -> None:
    m = CommandMsg.decode(msgpack.packb({"v": 1, "cycle": 3, "mode": "torque", "value": 2}))
    assert type(m.value) is float and m.value == 2.0


@pytest.mark.parametrize("c", _INT_EDGES)
def test_field_codecs_equal_the_message_codecs(c: int) -> None:
    """state_payload / command_payload write the bytes of the messages' encode, and
    decode_state_fields / decode_command_fields read back the messages' fields (the hot
    paths of the plant and the agents, without message objects)."""
    for cur, app in ((None, None), (-0.0, c), (5e-324, 0)):
        fields = (c, 0.25, -0.0, 1e300, cur, 5, app)
        data = StateMsg(*fields).encode()
        assert state_payload(*fields) == data
        back = decode_state_fields(data)
        assert back == fields and math.copysign(1.0, back[2]) == -1.0
        assert [type(x) for x in back] == [type(x) for x in fields]
    for mode in ("torque", "current", "voltage"):
        data = CommandMsg(c, mode, -1.5e-7).encode()
        assert command_payload(c, mode, -1.5e-7) == data
        assert decode_command_fields(data) == (c, mode, -1.5e-7)


def test_field_decoders_refuse_and_convert_as_the_message_decoders() -> None:
    """What the message decoders refuse, the field decoders refuse with the same one-line
    error; what they convert (an int for a float, an absent optional key), the same."""
    for cls, decode in ((StateMsg, decode_state_fields), (CommandMsg, decode_command_fields)):
        for bad in (b"", b"\xc1", msgpack.packb([1, 2]), bytearray(b"\x80"),
                    *(msgpack.packb(p) for c2, p, _ in REJECTIONS if c2 is cls)):
            with pytest.raises(MessageError) as want:
                cls.decode(bad)
            with pytest.raises(MessageError) as got:
                decode(bad)
            assert str(got.value) == str(want.value)
    d = msgpack.unpackb(StateMsg(3, 1.0, 2.0, 3.0, 0.5, 0, 2).encode())
    del d["current"], d["applied_cycle"]
    d["q"] = 2
    assert decode_state_fields(msgpack.packb(d)) == (3, 1.0, 2.0, 3.0, None, 0, None)
    assert type(decode_state_fields(msgpack.packb(d))[2]) is float
    assert decode_command_fields(memoryview(CommandMsg(4, "current", 1.0).encode())) == (
        4, "current", 1.0)


@settings(max_examples=FUZZ_EXAMPLES // 5, deadline=None)
@given(st.sampled_from(_INT_EDGES), st.sampled_from(MODES), st.binary(min_size=8, max_size=8),
       st.integers(0, 40), st.integers(0, 255), st.sampled_from(["keep", "flip", "cut", "add"]))
def test_expected_command_value_is_the_full_decoders_value_or_none(
        c: int, mode: str, value_bytes: bytes, at: int, byte: int, how: str) -> None:
    """The plant's one-comparison check of a command (``command_head`` +
    ``expected_command_value``) gives a value only for bytes the full decoder reads as that
    cycle, that mode and that value, to the bit; and it gives it for every such command of
    the usual (smallest-form) encoding with a finite value. Anything else is left to the full
    decoder (None): a flipped byte, a cut or an extra byte, a NaN or an infinity."""
    head = command_head(c, mode)
    data = head + value_bytes
    if how == "flip":
        i = at % len(data)
        data = data[:i] + bytes([byte]) + data[i + 1:]
    elif how == "cut":
        data = data[:len(data) - 1 - at % len(data)]
    elif how == "add":
        data = data + bytes([byte])
    got = expected_command_value(data, head)
    try:
        full = decode_command_fields(data)
    except MessageError:
        full = None
    if got is not None:
        assert full is not None and full[:2] == (c, mode)
        assert struct.pack(">d", full[2]) == struct.pack(">d", got)  # to the bit (-0.0 too)
    elif full is not None and full[:2] == (c, mode) and len(data) == len(head) + 8 \
            and data.startswith(head):
        raise AssertionError(f"the usual command {data!r} was not recognised")
    if how == "keep":
        x = struct.unpack(">d", value_bytes)[0]
        assert (got is not None) == math.isfinite(x)
        assert command_payload(c, mode, x) == data if math.isfinite(x) else True


def test_command_head_is_the_payload_before_its_value() -> None:
    for c in _INT_EDGES:
        for mode in MODES:
            data = command_payload(c, mode, 0.125)
            assert command_head(c, mode) == data[:-8]
            assert expected_command_value(data, command_head(c, mode)) == 0.125
            assert expected_command_value(data, command_head(c ^ 1, mode)) is None


def test_command_heads_are_each_cycles_command_head() -> None:
    """Blocks that start at, before and across each bound of msgpack's int forms (and end at
    the last cycle there is), in every mode."""
    for edge in _INT_EDGES:
        for first in {max(edge - 70, 0), max(edge - 3, 0), edge}:
            n = min(130, 2**64 - first)
            for mode in MODES:
                assert command_heads(first, n, mode) == [command_head(c, mode)
                                                         for c in range(first, first + n)]
    assert command_heads(5, 0, "torque") == []


_UINTS = st.one_of(st.sampled_from(_INT_EDGES), st.integers(0, 2**64 - 1))
_FLOATS = st.floats(allow_nan=False, allow_infinity=False)


@settings(max_examples=300, deadline=None)
@given(c=_UINTS, t=st.floats(min_value=0.0, allow_infinity=False),
       joints=st.lists(st.tuples(_FLOATS, _FLOATS, st.none() | _FLOATS,
                                 st.sampled_from([0, 1, 5, 127, 128, 255, 256]),
                                 st.none() | _UINTS), min_size=0, max_size=8))
def test_state_payloads_are_state_payload_per_joint(c, t, joints) -> None:
    """A cycle's states encoded at once (state_payloads) are each state_payload's bytes:
    every int width, current and applied cycle None or not, joints alike or not."""
    q, qdot, cur, fault, app = (list(x) for x in zip(*joints)) if joints else ([],) * 5
    got = state_payloads(c, t, q, qdot, cur, fault, app)
    assert got == [state_payload(c, t, *j) for j in joints]


@pytest.mark.parametrize("c", _INT_EDGES)
def test_usual_state_payloads_every_width_of_cycle_and_applied_cycle(c: int) -> None:
    """The usual cycle (fault 0, one applied cycle, every current measured), encoded by one
    pack a joint, is state_payload's bytes for every pair of int forms; one joint off the
    usual (a fault, another applied cycle, no current) encodes every joint as before."""
    for a in _INT_EDGES:
        for n in (1, 2, 3, 4, 6):  # both usual packs (SHARED_PARTS_FROM)
            q = [k * 0.5 - 1.0 for k in range(n)]
            qdot = [-1e300 * k for k in range(n)]
            cur = [5e-324 * k - 0.0 for k in range(n)]
            want = [state_payload(c, 0.125, q[k], qdot[k], cur[k], 0, a) for k in range(n)]
            assert state_payloads(c, 0.125, q, qdot, cur, [0] * n, [a] * n) == want
            for fault, app, i in (([0] * (n - 1) + [1], [a] * n, cur),
                                  ([0] * n, [a] * (n - 1) + [None], cur),
                                  ([0] * n, [a] * n, cur[:-1] + [None])):
                assert state_payloads(c, 0.125, q, qdot, i, fault, app) == [
                    state_payload(c, 0.125, q[k], qdot[k], i[k], fault[k], app[k])
                    for k in range(n)]


@pytest.mark.parametrize("c", _INT_EDGES)
def test_state_payloads_every_width_exhaustive(c: int) -> None:
    """Every combination of the tail's widths, in runs of equal and of different joints."""
    tails = [(f, a) for f in (0, 127, 128, 256) for a in (None, 0, 127, 128, 65536, 2**64 - 1)]
    cur = [None if k % 3 == 0 else -0.0 + k for k in range(len(tails))]
    for order in (tails, tails[::-1], [x for x in tails for _ in range(2)]):
        n = len(order)
        q = [k * 0.5 - 1.0 for k in range(n)]
        qdot = [5e-324 * k for k in range(n)]
        curs = (cur * 2)[:n]
        f = [x[0] for x in order]
        a = [x[1] for x in order]
        got = state_payloads(c, 0.125, q, qdot, curs, f, a)
        assert got == [state_payload(c, 0.125, q[k], qdot[k], curs[k], f[k], a[k])
                       for k in range(n)]
