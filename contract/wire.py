"""The msgpack form of the messages (schema v1) and its fast path.

A payload is a msgpack map whose keys are a message's field names plus ``"v": 1``
(``docs/DESIGN.md`` section 4). Here: the strict unpacking of a payload (:func:`_unpack`,
with the one-line :class:`MessageError`), the fast checks of a state's and a command's fields,
and the hot-path codecs that build and read the cycle's state and command payloads as plain
tuples, byte for byte what ``msgpack.packb`` writes for the message's map. The message
dataclasses that validate every field are in :mod:`contract.messages`.
"""

from __future__ import annotations

import struct
from typing import Any

import msgpack

from .errors import InputError
from .vocabulary import FAULT_MASK, MODES

__all__ = [
    "SCHEMA_VERSION",
    "MessageError",
    "StateFields",
    "CommandFields",
    "state_payload",
    "state_payloads",
    "command_payload",
    "expected_command_value",
    "command_head",
]

SCHEMA_VERSION = 1
"""Value of the ``"v"`` key of every payload of this module."""

StateFields = tuple[int, float, float, float, float | None, int, int | None]
"""``(cycle, t, q, qdot, current, fault, applied_cycle)`` of a :class:`StateMsg`."""

CommandFields = tuple[int, str, float]
"""``(cycle, mode, value)`` of a :class:`CommandMsg`."""

_U64 = 1 << 64  # msgpack integers: [-2**63, 2**64)
_MISSING = object()


class MessageError(InputError):
    """A payload or a field value that does not follow the message schema.

    The message is a single line naming the message type, the field and the allowed
    values, e.g. ``CommandMsg.mode: got 'speed' (str), allowed 'torque' | 'current' |
    'voltage'``.
    """


def _show(x: Any) -> str:
    """One-line, bounded ``repr`` of a received value for error messages."""
    r = repr(x)
    if len(r) > 60:
        r = r[:57] + "..."
    return r.replace("\n", "\\n").replace("\r", "\\r")


def _fail(msg: str, field: str, got: Any, allowed: str) -> MessageError:
    return MessageError(
        f"{msg}.{field}: got {_show(got)} ({type(got).__name__}), allowed {allowed}"
    )



def _unpack(name: str, data: Any) -> dict:
    """Unpack a payload into a ``dict`` with a correct schema version."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        if not hasattr(type(data), "__bytes__"):  # e.g. zenoh.ZBytes has __bytes__
            raise MessageError(f"{name}: payload is a {type(data).__name__}, expected bytes")
        try:
            data = bytes(data)
        except Exception as e:
            raise MessageError(
                f"{name}: payload cannot be read as bytes ({type(e).__name__})"
            ) from None
    try:
        d = msgpack.unpackb(data)
    except Exception as e:  # ExtraData, FormatError, StackError, ValueError, ...
        text = str(e).splitlines()[0][:80] if str(e).strip() else ""
        why = f"{type(e).__name__}: {text}" if text else type(e).__name__
        raise MessageError(f"{name}: payload is not valid msgpack ({why})") from None
    if type(d) is not dict:
        raise MessageError(f"{name}: payload is a msgpack {type(d).__name__}, expected a map")
    v = d.get("v", _MISSING)
    if type(v) is not int or v != SCHEMA_VERSION:
        if v is _MISSING:
            raise MessageError(f"{name}.v: missing, allowed {SCHEMA_VERSION} (schema version)")
        raise _fail(name, "v", v, f"{SCHEMA_VERSION} (schema version)")
    return d


def _key_error(name: str, d: dict, keys: frozenset[str]) -> MessageError:
    expected = ", ".join(sorted(keys))
    missing = keys.difference(d)
    if missing:
        what = ", ".join(sorted(missing))
        return MessageError(f"{name}: missing key(s) {what}; expected keys: {expected}")
    extra = sorted(_show(k) for k in d if k not in keys)
    return MessageError(f"{name}: unexpected key(s) {', '.join(extra)}; expected keys: {expected}")



_unpackb = msgpack.unpackb
_F64_STRUCT = struct.Struct(">d")
_f64 = _F64_STRUCT.pack
_unpack_f64 = _F64_STRUCT.unpack_from
_u8 = struct.Struct(">BB").pack
_u16 = struct.Struct(">BH").pack
_u32 = struct.Struct(">BI").pack
_u64 = struct.Struct(">BQ").pack
_FIXINT = tuple(bytes((i,)) for i in range(128))


def _uint(x: int) -> bytes:
    """msgpack's own (smallest) form of an int in [0, 2**64), as ``msgpack.packb`` writes it."""
    if x < 128:
        return _FIXINT[x]
    if x < 0x100:
        return _u8(0xCC, x)
    if x < 0x10000:
        return _u16(0xCD, x)
    if x < 0x100000000:
        return _u32(0xCE, x)
    return _u64(0xCF, x)


def _key(name: str) -> bytes:
    return msgpack.packb(name)


# the hot-path encoders below write the very bytes msgpack.packb writes for the message's map
# (keys in field order, ints in their smallest form, floats as float64): the cycle's state and
# command are encoded every cycle, and a packb of a dict costs a Packer and a dict each time
_STATE_HEAD = b"\x88" + _key("v") + _uint(SCHEMA_VERSION) + _key("cycle")
_STATE_T = _key("t") + b"\xcb"
_STATE_Q = _key("q") + b"\xcb"
_STATE_QDOT = _key("qdot") + b"\xcb"
_STATE_CURRENT = _key("current")
_STATE_FAULT = _key("fault")
_STATE_APPLIED = _key("applied_cycle")
_NIL = b"\xc0"
_F64 = b"\xcb"
_COMMAND_HEAD = b"\x84" + _key("v") + _uint(SCHEMA_VERSION) + _key("cycle")
_COMMAND_MODE = {m: _key("mode") + _key(m) + _key("value") + b"\xcb" for m in MODES}


def _state_fields_ok(c: Any, t: Any, q: Any, qd: Any, i: Any, f: Any, a: Any) -> bool:
    """The fast check of a state's fields (one expression): every field already of its exact
    type and in range. False sends the caller to the full validation, which converts ints to
    floats and names the field that is wrong."""
    return (
        type(c) is int
        and type(t) is float
        and type(q) is float
        and type(qd) is float
        and type(f) is int
        and 0 <= c < _U64
        and t >= 0.0
        and t - t == 0.0
        and q - q == 0.0
        and qd - qd == 0.0
        and 0 <= f <= FAULT_MASK
        and (i is None or (type(i) is float and i - i == 0.0))
        and (a is None or (type(a) is int and 0 <= a < _U64))
    )


def _command_fields_ok(c: Any, m: Any, x: Any) -> bool:
    """The fast check of a command's fields, as :func:`_state_fields_ok`."""
    return (
        type(c) is int
        and type(x) is float
        and type(m) is str
        and 0 <= c < _U64
        and x - x == 0.0
        and m in MODES
    )


def _fast_state(data: Any) -> StateFields | None:
    """The fields of a bytes payload of a full, well-typed state map (the usual payload), or
    None for anything else (the full decoder then says what is wrong)."""
    if type(data) is bytes:
        try:
            d = _unpackb(data)
            if type(d) is dict and len(d) == 8:
                v, c, t, q, qd = d["v"], d["cycle"], d["t"], d["q"], d["qdot"]
                i, f, a = d["current"], d["fault"], d["applied_cycle"]
                if type(v) is int and v == SCHEMA_VERSION \
                        and _state_fields_ok(c, t, q, qd, i, f, a):
                    return c, t, q, qd, i, f, a
        except Exception:  # noqa: BLE001, S110 - None: the full decoder says what is wrong
            pass
    return None


def _fast_command(data: Any) -> CommandFields | None:
    """The fields of a bytes payload of a well-typed command map, or None (as
    :func:`_fast_state`)."""
    if type(data) is bytes:
        try:
            d = _unpackb(data)
            if type(d) is dict and len(d) == 4:
                v, c, m, x = d["v"], d["cycle"], d["mode"], d["value"]
                if type(v) is int and v == SCHEMA_VERSION and _command_fields_ok(c, m, x):
                    return c, m, x
        except Exception:  # noqa: BLE001, S110 - None: the full decoder says what is wrong
            pass
    return None



# The cycle's state and command as plain tuples: the payload of each cycle built and read
# without a message object (a plant cycle encodes N states and decodes N commands, an agent
# the reverse; on a host where the processes take turns on the CPUs, every object and call
# of that path is paid cold). The same bytes and the same checks as the message classes
# (contract/wire_test.py).


def state_payload(cycle: int, t: float, q: float, qdot: float, current: float | None,
                  fault: int, applied_cycle: int | None) -> bytes:
    """The payload of ``StateMsg(cycle, t, q, qdot, current, fault, applied_cycle)``, for
    fields already valid (the plant's own: see :class:`StateMsg` for their ranges).

    Returns
    -------
    bytes
        ``msgpack.packb`` of the message's map, byte for byte (keys in field order, ints in
        their smallest form, floats as float64), without a dict and a Packer per call.
    """
    return b"".join((
        _STATE_HEAD, _uint(cycle),
        _STATE_T, _f64(t), _STATE_Q, _f64(q), _STATE_QDOT, _f64(qdot),
        _STATE_CURRENT, _NIL if current is None else _F64 + _f64(current),
        _STATE_FAULT, _uint(fault),
        _STATE_APPLIED, _NIL if applied_cycle is None else _uint(applied_cycle),
    ))


# state_payloads: a cycle's states share their head (the cycle, t, the key of q) and, in the
# usual cycle, their tail (the fault and the applied cycle); what is left per joint is one
# Struct.pack of q, qdot, current between them (one Struct per layout, built once)
_STATE_CURRENT_F = _STATE_CURRENT + _F64
_STATE_CURRENT_NIL = _STATE_CURRENT + _NIL
_STATE_LAYOUTS: dict[tuple[int, int], tuple[Any, Any]] = {}


def _head_pack(marker: int | None, fmt: str) -> tuple[Any, bytes, int]:
    """The pack of a state's head (up to q's float64 marker) for a cycle in one of msgpack's
    int forms (``marker`` None: a fixint), as (pack, first bytes, byte before the cycle):
    ``pack(first, byte, cycle, key_t, t, key_q)``."""
    head, byte = (_STATE_HEAD[:-1], _STATE_HEAD[-1]) if marker is None else (_STATE_HEAD, marker)
    st = struct.Struct(f">{len(head)}sB{fmt}{len(_STATE_T)}sd{len(_STATE_Q)}s")
    return st.pack, head, byte


# by the number of the bounds 128, 2**8, 2**16, 2**32 the cycle reaches
_STATE_HEADS = (_head_pack(None, "B"), _head_pack(0xCC, "B"), _head_pack(0xCD, "H"),
                _head_pack(0xCE, "I"), _head_pack(0xCF, "Q"))


def _state_layout(head: int, tail: int) -> tuple[Any, Any]:
    """The packs of a state whose head is ``head`` bytes and tail ``tail`` bytes: with a
    current ``pack(head, q, key_qdot, qdot, key_current, current, tail)``, without
    ``pack(head, q, key_qdot, qdot, key_current_nil_tail)``."""
    key = (head, tail)
    packs = _STATE_LAYOUTS.get(key)
    if packs is None:
        qd, cur = len(_STATE_QDOT), len(_STATE_CURRENT_F)
        packs = _STATE_LAYOUTS[key] = (
            struct.Struct(f">{head}sd{qd}sd{cur}sd{tail}s").pack,
            struct.Struct(f">{head}sd{qd}sd{tail + len(_STATE_CURRENT_NIL)}s").pack)
    return packs


_STATE_TAIL_0 = _STATE_FAULT + _FIXINT[0] + _STATE_APPLIED  # fault 0, then the applied cycle


def _state_tail(fault: int, applied_cycle: int | None) -> bytes:
    if fault == 0 and applied_cycle is not None:
        return _STATE_TAIL_0 + _uint(applied_cycle)
    return b"".join((_STATE_FAULT, _uint(fault), _STATE_APPLIED,
                     _NIL if applied_cycle is None else _uint(applied_cycle)))


def _usual_packs(cycle_form: int, applied_form: int) -> tuple[Any, ...]:
    """The packs of a usual cycle's states (fault 0, a current and an applied cycle) for a
    cycle and an applied cycle in msgpack's int forms ``cycle_form`` and ``applied_form``
    (indices of :data:`_INT_FORMS`), as (pack, head, byte, tail, byte, head pack, tail pack,
    joint pack): a whole payload ``pack(head, byte, cycle, key_t, t, key_q, q, key_qdot,
    qdot, key_current, current, tail, byte, applied)``; or the cycle's head ``head_pack(head,
    byte, cycle, key_t, t, key_q)`` and tail ``tail_pack(tail, byte, applied)``, shared by
    its joints, and each joint's payload ``joint_pack(head, q, key_qdot, qdot, key_current,
    current, tail)``."""
    parts = []
    for run, form in ((_STATE_HEAD, cycle_form), (_STATE_TAIL_0, applied_form)):
        marker, fmt = _INT_FORMS[form]
        run, byte = (run[:-1], run[-1]) if marker is None else (run, marker)
        parts.append((struct.Struct(f">{len(run)}sB{fmt}").size, run, byte, fmt))
    (hn, head, hb, cf), (tn, tail, tb, af) = parts
    pack = struct.Struct(f">{len(head)}sB{cf}{len(_STATE_T)}sd{len(_STATE_Q)}sd"
                         f"{len(_STATE_QDOT)}sd{len(_STATE_CURRENT_F)}sd{len(tail)}sB{af}").pack
    head_pack = struct.Struct(f">{len(head)}sB{cf}{len(_STATE_T)}sd{len(_STATE_Q)}s").pack
    tail_pack = struct.Struct(f">{len(tail)}sB{af}").pack
    hn += len(_STATE_T) + 8 + len(_STATE_Q)
    joint_pack = struct.Struct(f">{hn}sd{len(_STATE_QDOT)}sd{len(_STATE_CURRENT_F)}sd"
                               f"{tn}s").pack
    return pack, head, hb, tail, tb, head_pack, tail_pack, joint_pack


SHARED_PARTS_FROM = 4
"""From this many joints on, a usual cycle's head and tail are packed once and each joint's
values between them (callgrind, in-process main thread: two-link 1.0k instructions a cycle
more than a whole pack a joint, the six-joint biped 3.4k fewer)."""

# msgpack's unsigned int forms by the number of the bounds 128, 2**8, 2**16, 2**32 an int
# reaches: (marker, None for a fixint; struct format)
_INT_FORMS = ((None, "B"), (0xCC, "B"), (0xCD, "H"), (0xCE, "I"), (0xCF, "Q"))
# an unsigned int's form by its bit length (0-7: fixint, 8: uint8, 9-16, 17-32, 33-64)
_FORM_OF_BITS = (0,) * 8 + (1,) + (2,) * 8 + (3,) * 16 + (4,) * 32
# the usual packs by the bit lengths of the cycle and the applied cycle (one index each, not
# four comparisons each, per cycle)
_USUAL_PACKS = tuple(tuple(_usual_packs(c, a) for a in range(5)) for c in range(5))
_USUAL_BY_BITS = tuple(tuple(_USUAL_PACKS[_FORM_OF_BITS[c]][_FORM_OF_BITS[a]] for a in range(65))
                       for c in range(65))


def state_payloads(cycle: int, t: float, q: Any, qdot: Any, current: Any, fault: Any,
                   applied_cycle: Any) -> list[bytes]:
    """The payloads of one cycle's states, joint by joint: element k is
    ``state_payload(cycle, t, q[k], qdot[k], current[k], fault[k], applied_cycle[k])``, byte
    for byte (contract/wire_test.py), for fields already valid (the plant's own).

    The usual cycle (no fault, every joint's command of one cycle applied, every current
    measured): one ``Struct.pack`` a joint of the whole payload, or from
    :data:`SHARED_PARTS_FROM` joints on, the head (the cycle, t) and the tail (the applied
    cycle) packed once and one pack a joint of its values between them (a current not
    measured, None, is refused by either pack: no test of its own). Otherwise the parts the
    joints share (the cycle and t; the fault and applied cycle when they are the previous
    joint's) are encoded once; each joint is then one ``Struct.pack``."""
    n = len(q)
    if n and fault.count(0) == n:
        a = applied_cycle[0]
        if a is not None and applied_cycle.count(a) == n:
            pack, h, hb, tail, tb, head_pack, tail_pack, joint_pack = \
                _USUAL_BY_BITS[cycle.bit_length()][a.bit_length()]
            usual = []  # (loops, not comprehensions: their closures would make cells of
            # this function's locals, paid every cycle)
            try:
                if n < SHARED_PARTS_FROM:  # a few joints: a whole payload a pack
                    for k in range(n):
                        usual.append(pack(h, hb, cycle, _STATE_T, t, _STATE_Q, q[k],
                                          _STATE_QDOT, qdot[k], _STATE_CURRENT_F, current[k],
                                          tail, tb, a))
                    return usual
                head = head_pack(h, hb, cycle, _STATE_T, t, _STATE_Q)
                tail = tail_pack(tail, tb, a)
                for k in range(n):
                    usual.append(joint_pack(head, q[k], _STATE_QDOT, qdot[k], _STATE_CURRENT_F,
                                            current[k], tail))
                return usual
            except struct.error:  # a current not measured (None): the general path below
                pass
    pack, first, byte = _STATE_HEADS[(cycle >= 0x80) + (cycle >= 0x100) + (cycle >= 0x10000)
                                     + (cycle >= 0x100000000)]
    head = pack(first, byte, cycle, _STATE_T, t, _STATE_Q)
    out = []
    last_f: Any = None
    last_a: Any = _MISSING
    tail = nil_tail = b""
    pack_cur = pack_nil = None
    tl = -1
    for k in range(len(q)):
        f, a = fault[k], applied_cycle[k]
        if f != last_f or a != last_a:
            last_f, last_a = f, a
            tail = _STATE_TAIL_0 + _uint(a) if f == 0 and a is not None \
                else _state_tail(f, a)
            nil_tail = _STATE_CURRENT_NIL + tail
            if len(tail) != tl:
                tl = len(tail)
                pack_cur, pack_nil = _STATE_LAYOUTS.get((len(head), tl)) \
                    or _state_layout(len(head), tl)
        i = current[k]
        if i is None:
            out.append(pack_nil(head, q[k], _STATE_QDOT, qdot[k], nil_tail))  # type: ignore[misc]
        else:
            out.append(pack_cur(head, q[k], _STATE_QDOT, qdot[k],  # type: ignore[misc]
                                _STATE_CURRENT_F, i, tail))
    return out


def command_payload(cycle: int, mode: str, value: float) -> bytes:
    """The payload of ``CommandMsg(cycle, mode, value)``, for fields already valid (a cycle
    the agent accepted, its own mode, a finite value).

    Returns
    -------
    bytes
        ``msgpack.packb`` of the message's map, byte for byte.

    Raises
    ------
    KeyError
        ``mode`` is not one of :data:`MODES`.
    """
    return _COMMAND_HEAD + _uint(cycle) + _COMMAND_MODE[mode] + _f64(value)


def command_head(cycle: int, mode: str) -> bytes:
    """The bytes of ``command_payload(cycle, mode, value)`` before its value: the 8 bytes
    after them are the value's big-endian float64, and nothing follows.

    A payload that is this head and 8 more bytes of a finite float64 decodes, by
    :func:`decode_command_fields`, to ``(cycle, mode, that value)`` exactly: a receiver that
    knows which cycle and mode it expects checks a command with one comparison of bytes
    (:func:`expected_command_value`), and leaves every other payload to the full decoder.

    Raises
    ------
    KeyError
        ``mode`` is not one of :data:`MODES`.
    """
    return _COMMAND_HEAD + _uint(cycle) + _COMMAND_MODE[mode]


# command_heads: per msgpack int form of the cycle (a fixint, then 0xCC, 0xCD, 0xCE, 0xCF),
# the first cycle past it, its marker byte (None: a fixint) and its Struct format
_UINT_FORMS = ((0x80, None, "B"), (0x100, 0xCC, "B"), (0x10000, 0xCD, "H"),
               (0x100000000, 0xCE, "I"), (1 << 64, 0xCF, "Q"))


def command_heads(first: int, n: int, mode: str) -> list[bytes]:
    """``[command_head(c, mode) for c in range(first, first + n)]``, byte for byte, with one
    ``Struct.pack`` per cycle (no call of a Python function per cycle): the plant's collector
    makes the heads of a block of cycles at once.

    Raises
    ------
    KeyError
        ``mode`` is not one of :data:`MODES`.
    """
    tail = _COMMAND_MODE[mode]
    out: list[bytes] = []
    c, end = first, first + n
    for bound, marker, fmt in _UINT_FORMS:
        if c >= end:
            break
        if c >= bound:
            continue
        stop = min(end, bound)
        if marker is None:
            pack = struct.Struct(f">{len(_COMMAND_HEAD)}s{fmt}{len(tail)}s").pack
            out += [pack(_COMMAND_HEAD, x, tail) for x in range(c, stop)]
        else:
            pack = struct.Struct(f">{len(_COMMAND_HEAD)}sB{fmt}{len(tail)}s").pack
            out += [pack(_COMMAND_HEAD, marker, x, tail) for x in range(c, stop)]
        c = stop
    return out


def expected_command_value(data: bytes, head: bytes) -> float | None:
    """The value of a command payload that is ``head`` (:func:`command_head`) and a finite
    float64, or None for any other payload (then :func:`decode_command_fields` decides)."""
    n = len(head)
    if len(data) == n + 8 and data.startswith(head):
        value: float = _unpack_f64(data, n)[0]
        if value - value == 0.0:  # finite (NaN and infinities are the full decoder's errors)
            return value
    return None

