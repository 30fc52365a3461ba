"""The usual cycle of one APAC joint agent in one compiled call: state payload in, command
payload out.

Why: on a host where a joint agent sleeps between states (every agent process, and more so
with several per CPU), the code of each cycle runs cold. Measured after a 0.5 ms sleep on
a 2-vCPU host, a ``msgpack.unpackb`` of the state costs 10.7 us (0.7 us warm),
its decode and checks 20 us, and the command's encoding 9.5 us; a call into compiled code
through its typed entry point costs 0.5 us. So the agent's usual cycle (the next cycle, the
drive healthy and its last command applied, no rejoin) reads the state's bytes, checks them,
steps the law (:func:`joint_agent.kernel.step_at`, the arithmetic of ``apac_step``) and
writes the command's bytes in one call, :func:`hot_step`; what the cycle needs from the
reference and the basis is computed for the next cycle right after the command is out,
off the cycle's path (:meth:`HotCycle.prepare`).

Anything else (another byte layout, a fault, a held command, a rejoin, a cycle that is not
the prepared one, a voltage-mode state without its current) is refused by the call without a
change of state, and the agent takes its full path (``joint_agent.agent.StateHandler``),
which says what is wrong. The layout read is the one ``contract.messages`` writes (a
msgpack map with the keys in field order: ``state_payload``); the key bytes are given to the
kernel from there, not written here. The state's constant bytes (its head, the keys with the
value slots masked, the tail) are compared 8 bytes at a time, its floats read as big-endian
words, and the command is written as words of its head and mode run with only the cycle and
the value in between: the same bytes taken and written as a byte-by-byte reading of the runs
(``hot_test.py``: every one-byte change of a usual payload).

The result is the full path's to the bit (``hot_test.py``): the same reference and basis
values, the same compiled law, the same payload bytes.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from itertools import chain
from typing import Any

import numba
import numpy as np
from numba import types

from contract.buffers import pointer_at
from contract.messages import command_payload, state_payload

from .kernel import step_at
from .kernel_layout import HOT_NONFINITE, HOT_SLOW, MODE_CODES, N_PARAMS
from .law import APACJointController
from .reference_rows import block_sampler


def _segments() -> tuple[np.ndarray, np.ndarray]:
    """The constant byte runs of the state and command payloads, from ``contract.messages``'
    own encoders: the state's head (map header, ``v``, the ``cycle`` key), its keys
    ``t``, ``q``, ``qdot`` (each with the float64 marker), ``current``, ``fault`` and
    ``applied_cycle``; the command's head and, per mode code, its ``mode``/``value`` run."""
    state = state_payload(0, 0.0, 0.0, 0.0, None, 0, None)
    # the state's runs, split at the variable parts (0 ints, 8-byte floats, nil)
    head = state[:state.index(b"\xa1t") - 1]
    assert head.endswith(b"\xa5cycle") and state[len(head)] == 0
    rest = state[len(head) + 1:]
    runs = [head]
    for key in (b"\xa1t\xcb", b"\xa1q\xcb", b"\xa4qdot\xcb"):
        assert rest.startswith(key)
        runs.append(key)
        rest = rest[len(key) + 8:]
    for key in (b"\xa7current", b"\xa5fault", b"\xadapplied_cycle"):
        assert rest.startswith(key)
        runs.append(key)
        rest = rest[len(key) + 1:]
    assert rest == b""
    cmd = command_payload(0, "torque", 0.0)
    runs.append(cmd[:-len(b"\xa4mode\xa6torque\xa5value\xcb") - 8 - 1])
    for mode in ("torque", "current", "voltage"):  # the order of kernel_layout.MODE_CODES
        c = command_payload(0, mode, 0.0)
        runs.append(c[len(runs[7]) + 1:-8])
    ends = np.cumsum([len(r) for r in runs]).astype(np.int64)
    return np.frombuffer(b"".join(runs), dtype=np.uint8).copy(), ends


def _words(part: bytes, mask: bytes) -> list[tuple[int, int, int]]:
    """The 8-byte word checks of a constant part of the state (``mask``: 0xFF where its byte
    is constant, 0 on a value's bytes): (offset, little-endian word, mask word) at 0, 8, ...
    and, for a last partial word, one ending at the part's end (overlapping the one before)."""
    assert len(part) == len(mask) >= 8
    offsets = list(range(0, len(part) - 7, 8))
    if len(part) % 8:
        offsets.append(len(part) - 8)

    def word(b: bytes, at: int) -> int:
        return int.from_bytes(b[at:at + 8], "little", signed=True)

    return [(at, word(part, at), word(mask, at)) for at in offsets]


# the work buffer's uint8s at its address (an int): hot_step's argument (contract.buffers)
_pointer = pointer_at(types.uint8)


@numba.njit(cache=True)
def _ld(a, at):
    """The little-endian uint64 at byte ``at`` of ``a`` (bytes or uint8s): its byte reads
    have unsigned indices (no wraparound), so LLVM makes them one unaligned load."""
    p = np.uint64(at)
    x = np.uint64(0)
    for i in range(8):
        x |= np.uint64(a[p + np.uint64(i)]) << np.uint64(8 * i)
    return x


@numba.njit(cache=True)
def _ld_be(a, at):
    """The big-endian uint64 at byte ``at`` of ``a`` (one load and a byte swap)."""
    p = np.uint64(at)
    x = np.uint64(0)
    for i in range(8):
        x = (x << np.uint64(8)) | np.uint64(a[p + np.uint64(i)])
    return x


@numba.njit(cache=True)
def _st(a, at, x):
    """Store the uint64 ``x`` little-endian at byte ``at`` of ``a`` (one unaligned store)."""
    p = np.uint64(at)
    for i in range(8):
        a[p + np.uint64(i)] = (x >> np.uint64(8 * i)) & np.uint64(0xFF)


@numba.njit(cache=True)
def _st_be(a, at, x):
    """Store the uint64 ``x`` big-endian at byte ``at`` of ``a`` (a byte swap and a store)."""
    p = np.uint64(at)
    for i in range(8):
        a[p + np.uint64(i)] = (x >> np.uint64(56 - 8 * i)) & np.uint64(0xFF)


@numba.njit(cache=True)
def _word(work, at):
    """The int64 at byte ``at`` of the work buffer (its head's words)."""
    return np.int64(_ld(work, at))


# The parts that branch, inlined by numba into ``hot_step`` (its IR, before LLVM, which left
# them as calls: each call passes the payload and the work buffer as their fields, and took
# their reference counts): one function, with the same reads, checks and writes in the same
# order. The word reads (``_ld`` and the like) are small enough for LLVM to inline.
_part = numba.njit(cache=True, inline="always")


@_part
def _matches(buf, pos, work, at, k0, k1):
    """True if word checks ``k0`` to ``k1`` of the table at byte ``at`` of ``work`` (each
    offset, word, mask: :func:`_words`) hold for ``buf`` at ``pos`` (the caller has checked
    that the words lie in ``buf``)."""
    diff = np.uint64(0)
    for k in range(k0, k1):
        e = at + 24 * k
        diff |= (_ld(buf, pos + _word(work, e)) ^ _ld(work, e + 8)) & _ld(work, e + 16)
    return diff == 0


@_part
def _uint(buf, pos):
    """A msgpack unsigned int below 2**63 at ``pos`` (>= 0): (value, next position), or
    (0, -1)."""
    if pos >= len(buf):
        return 0, -1
    p = np.uint64(pos)
    b = buf[p]
    if b < 0x80:
        return np.int64(b), pos + 1
    n = 1 if b == 0xCC else (2 if b == 0xCD else (4 if b == 0xCE else (8 if b == 0xCF else 0)))
    if n == 0 or pos + 1 + n > len(buf) or (n == 8 and buf[p + np.uint64(1)] >= 0x80):
        return 0, -1
    x = np.int64(0)
    for i in range(n):
        x = (x << 8) | np.int64(buf[p + np.uint64(1 + i)])
    return x, pos + 1 + n


@numba.njit(cache=True)
def _f64(buf, pos, work, fw, at_scratch):
    """The big-endian float64 at ``pos`` (its bits into the scratch float at byte
    ``at_scratch`` of ``work``, read through ``fw``, its float64s)."""
    _st(work, at_scratch, _ld_be(buf, pos))
    return fw[at_scratch >> 3]


@_part
def _put_uint(out, pos, x):
    """Write ``x`` (>= 0) in msgpack's smallest unsigned form; the next position."""
    p = np.uint64(pos)
    if x < 0x80:
        out[p] = x
        return pos + 1
    if x < 0x100:
        out[p] = 0xCC
        n = 1
    elif x < 0x10000:
        out[p] = 0xCD
        n = 2
    elif x < 0x100000000:
        out[p] = 0xCE
        n = 4
    else:
        out[p] = 0xCF
        n = 8
    for i in range(n):
        out[p + np.uint64(n - i)] = (x >> (8 * i)) & 0xFF
    return pos + 1 + n


@_part
def _write_command(work, at_out, cycle, value, fw, at_scratch):
    """The command payload into ``work`` at ``at_out``: the head's two words, the cycle, the
    mode's run (three words) and the float64; its length. The words' padding past a part
    is overwritten by the next part or lies past the payload's end, in the room
    (:data:`OUT_BYTES`)."""
    _st(work, at_out, _ld(work, 8 * _W_CMD))
    _st(work, at_out + 8, _ld(work, 8 * _W_CMD + 8))
    pos = _put_uint(work, at_out + _word(work, 8 * _W_CMD_HEAD), cycle)
    for i in range(3):
        _st(work, pos + 8 * i, _ld(work, 8 * (_W_RUN + i)))
    pos += _word(work, 8 * _W_RUN_LEN)
    fw[at_scratch >> 3] = value
    _st_be(work, pos, _ld(work, at_scratch))
    return pos + 8 - at_out


# The work buffer of one agent's compiled cycle (``_work``): everything ``hot_step`` needs
# that is not the state or the cycle's number, in one uint8 array: one argument to unbox per
# call (each array unboxed costs the call a MemInfo made and freed, about 600 instructions),
# the law's vector in it too (``APACJointController.move_law_into``). Its head is int64
# words: the offsets of its parts, the mode, then
# the cycles the prepared block holds (``HotCycle.prepare``: the first, how many), the law's
# beta and its number of gains (the layout of its vector, ``APACJointController._arrays``);
# the state's layout (the shortest usual payload's length, the word checks' table and where
# its parts end, the values' offsets: ``_layout``); the command's head (two words, its
# length), the mode's run (three words, its length) and where the law's vector lies (after
# the block: ``APACJointController``'s layout, W, params, state). The offsets, sizes and bytes are
# data, not compiled constants: a cached kernel cannot go stale when a layout changes.
(_W_TABLE, _W_OUT, _W_SCRATCH, _W_BLOCK, _W_MODE, _W_VOLTAGE, _W_FIRST, _W_COUNT,
 _W_BETA, _W_PARAMS, _W_SHORTEST, _W_K_HEAD, _W_K_KEYS, _W_K_TAIL, _W_AT_T, _W_AT_Q,
 _W_AT_QDOT, _W_AT_MARK, _W_MIN_REST, _W_AT_CYCLE, _W_AT_APPLIED, _W_CMD_HEAD,
 _W_RUN_LEN) = range(23)
_W_CMD = 23  # the command's head: two words
_W_RUN = 25  # the mode's run: three words
_W_LAW = 28  # where the law's vector lies (its float64s: W, params, state)
_W_SIZE = 29  # the work buffer's size in bytes (hot_step reads it through its address)
_W_HEAD = 30
OUT_BYTES = 64
"""The command payload's room in the work buffer (a command is at most 47 bytes, and its
last word written ends before byte 48)."""


def _layout(tpl: np.ndarray, ends: np.ndarray) -> tuple[dict[int, int], list]:
    """The state's layout for ``hot_step`` from its runs (:func:`_segments`): the head words
    (offsets, sizes) and the word checks of its three constant parts: the head (to the
    cycle's int), the keys from ``t`` to ``current`` (with the value slots masked) and the
    tail (``fault`` 0, the ``applied_cycle`` key)."""
    runs = [tpl[a:b].tobytes() for a, b in zip([0, *ends[:-1].tolist()], ends.tolist())]
    head, key_t, key_q, key_qdot, key_current, key_fault, key_applied = runs[:7]
    value = b"\x00" * 8
    keys = key_t + value + key_q + value + key_qdot + value + key_current
    mask = b"".join(b"\xff" * len(k) + value for k in (key_t, key_q, key_qdot)) \
        + b"\xff" * len(key_current)
    tail = key_fault + b"\x00" + key_applied  # fault 0
    checks = [_words(head, b"\xff" * len(head)), _words(keys, mask),
              _words(tail, b"\xff" * len(tail))]
    at_t = len(key_t)
    at_q = at_t + 8 + len(key_q)
    at_qdot = at_q + 8 + len(key_qdot)
    k = np.cumsum([len(c) for c in checks]).tolist()
    # after the cycle's int: the keys, nil current and tail, nil applied cycle
    min_rest = len(keys) + 1 + len(tail) + 1
    words = {_W_SHORTEST: len(head) + 1 + min_rest, _W_K_HEAD: k[0], _W_K_KEYS: k[1],
             _W_K_TAIL: k[2], _W_AT_T: at_t, _W_AT_Q: at_q, _W_AT_QDOT: at_qdot,
             _W_AT_MARK: len(keys), _W_MIN_REST: min_rest, _W_AT_CYCLE: len(head),
             _W_AT_APPLIED: len(tail)}
    return words, [w for c in checks for w in c]


def _work(tpl: np.ndarray, ends: np.ndarray, mode_code: int, voltage: bool, beta: int,
          n_params: int, law_size: int) -> np.ndarray:
    """The work buffer (see above): the head, the table of word checks (``_layout``), the
    command's room, an 8-byte scratch float, the block of :data:`BLOCK` prepared cycles
    (float64 rows of ``3 + beta``) and the room of the law's vector (``law_size``
    float64s), each part at a multiple of 8 bytes (the whole is float64s to ``hot_step``)."""
    words, table = _layout(tpl, ends)
    at_table = 8 * _W_HEAD
    at_out = at_table + 24 * len(table)
    at_scratch = at_out + OUT_BYTES
    at_block = at_scratch + 8
    at_law = at_block + 8 * BLOCK * (3 + beta)
    work = np.zeros(at_law + 8 * law_size, dtype=np.uint8)
    head = work[:at_table].view(np.int64)
    words.update({_W_TABLE: at_table, _W_OUT: at_out, _W_SCRATCH: at_scratch,
                  _W_BLOCK: at_block, _W_LAW: at_law, _W_MODE: mode_code, _W_VOLTAGE: int(voltage),
                  _W_BETA: beta, _W_PARAMS: n_params, _W_SIZE: at_law + 8 * law_size})
    for k, v in words.items():
        head[k] = v
    work[at_table:at_out].view(np.int64)[:] = [x for check in table for x in check]
    runs = [tpl[a:b].tobytes() for a, b in zip([0, *ends[:-1].tolist()], ends.tolist())]
    cmd_head, run = runs[7], runs[8 + mode_code]
    assert len(cmd_head) <= 16 and len(run) <= 24
    head[_W_CMD_HEAD], head[_W_RUN_LEN] = len(cmd_head), len(run)
    work[8 * _W_CMD:8 * _W_CMD + len(cmd_head)] = np.frombuffer(cmd_head, np.uint8)
    work[8 * _W_RUN:8 * _W_RUN + len(run)] = np.frombuffer(run, np.uint8)
    # the command's last word ends before the room's end (the longest cycle's int: 9 bytes)
    assert len(cmd_head) + 9 + max(24, len(run) + 8) <= OUT_BYTES
    return work


# (not nogil: the call is shorter than the GIL's release and re-take, some 60 ns a call)
@numba.njit(cache=True)
def hot_step(at, buf, cycle):
    """The usual cycle: read the state payload ``buf``, step the law, write the command.

    Parameters
    ----------
    at : int
        The address of the work buffer, an ndarray of uint8 (:func:`_work`, held by its
        :class:`HotCycle`): the state's layout and the word checks of its
        constant parts (:func:`_layout`), the command's head and mode run (the mode code,
        ``kernel_layout.MODE_CODES``), whether a state without its current is refused
        (voltage mode), the room the command payload is written to (``HotCycle.out``) and
        the block of prepared cycles (``HotCycle.prepare``, shape (BLOCK, 3 + beta)): row
        ``cycle - first`` is the reference ``q_d, qdot_d, qddot_d`` at the cycle's time,
        then its basis row; the head says which cycles are held (the first, how many); then
        the law's vector: ``W`` (4 rows of beta), ``params``, ``state``
        (:func:`joint_agent.kernel.apac_step`; ``APACJointController.move_law_into``).
    buf : bytes
        The state payload.
    cycle : int
        The prepared cycle: the only one taken here.

    Returns
    -------
    int
        The command payload's length in ``out``; :data:`HOT_SLOW` (nothing changed) or
        :data:`HOT_NONFINITE` (the law stepped; nothing to send).
    """
    # the work buffer through its address: its head, then the whole (its size in the head)
    head = numba.carray(_pointer(at), 8 * _W_HEAD)
    work = numba.carray(_pointer(at), _word(head, 8 * _W_SIZE))
    row = cycle - _word(work, 8 * _W_FIRST)
    # (unsigned: a row below 0 is above the count) not prepared: the caller prepares it
    if np.uint64(row) >= np.uint64(_word(work, 8 * _W_COUNT)):
        return HOT_SLOW
    # the head (to the cycle's int) and the keys from t to current (the value slots masked),
    # a word at a time, each word read lying in the payload; then current's marker
    n = len(buf)
    at_table = _word(work, 8 * _W_TABLE)
    k_head = _word(work, 8 * _W_K_HEAD)
    if n < _word(work, 8 * _W_SHORTEST) or not _matches(buf, 0, work, at_table, 0, k_head):
        return HOT_SLOW
    c, pos = _uint(buf, _word(work, 8 * _W_AT_CYCLE))
    rest = _word(work, 8 * _W_MIN_REST)  # the shortest usual payload after the cycle's int
    if pos < 0 or c != cycle or pos + rest > n \
            or not _matches(buf, pos, work, at_table, k_head, _word(work, 8 * _W_K_KEYS)):
        return HOT_SLOW
    at_scratch = _word(work, 8 * _W_SCRATCH)
    fw = work.view(np.float64)
    mark = pos + _word(work, 8 * _W_AT_MARK)
    b = buf[np.uint64(mark)]
    if b == 0xCB and pos + rest + 8 <= n:  # a float64 current
        current = _f64(buf, mark + 1, work, fw, at_scratch)
        tail = mark + 9
    elif b == 0xC0 and _word(work, 8 * _W_VOLTAGE) == 0:
        current = 0.0  # nil: no current sensor (not taken in voltage mode)
        tail = mark + 1
    else:
        return HOT_SLOW
    # the tail: fault 0 and the applied cycle's key; the applied cycle nil (not reported) or
    # the cycle before this one (else a held command: the full path), then the payload's end
    if not _matches(buf, tail, work, at_table, _word(work, 8 * _W_K_KEYS),
                    _word(work, 8 * _W_K_TAIL)):
        return HOT_SLOW
    at = tail + _word(work, 8 * _W_AT_APPLIED)
    if buf[np.uint64(at)] == 0xC0:
        end = at + 1
    else:
        applied, end = _uint(buf, at)
        end = end if applied == cycle - 1 else -1
    t = _f64(buf, pos + _word(work, 8 * _W_AT_T), work, fw, at_scratch)
    q = _f64(buf, pos + _word(work, 8 * _W_AT_Q), work, fw, at_scratch)
    qdot = _f64(buf, pos + _word(work, 8 * _W_AT_QDOT), work, fw, at_scratch)
    # finite values (x - x is 0, else nan), t >= 0
    if end != n or not ((t - t) + (q - q) + (qdot - qdot) + (current - current) == 0.0
                        and t >= 0.0):
        return HOT_SLOW
    beta = _word(work, 8 * _W_BETA)
    n_params = _word(work, 8 * _W_PARAMS)
    b = (_word(work, 8 * _W_BLOCK) >> 3) + row * (3 + beta)  # the row, in float64s
    # the law's vector, a slice read from index 0 (read at its offsets in fw instead, the
    # body took some 510 instructions more a call: callgrind)
    law = fw[_word(work, 8 * _W_LAW) >> 3:]
    # the law's step where its arrays lie: W, params, state in the law's vector, phi in the row
    value = step_at(law, 0, beta, fw, b + 3, law, 4 * beta, law, 4 * beta + n_params, q, qdot,
                    fw[b], fw[b + 1], fw[b + 2], current, True)
    if not value - value == 0.0:
        return HOT_NONFINITE
    return _write_command(work, _word(work, 8 * _W_OUT), cycle, value, fw, at_scratch)


_TPL_ENDS: tuple[np.ndarray, np.ndarray] | None = None


BLOCK = 64
"""Cycles prepared at once (``HotCycle.prepare``): the reference sampled for each, the basis
rows copied, off the cycle's path; 64 keep a preparation short (a few tens of us) on an
agent that runs on the wall clock."""


class HotCycle:
    """The usual cycle of one APAC agent (see module doc): the prepared cycles (their
    reference and basis rows), the buffers, and the call.

    Parameters
    ----------
    core : JointAgentCore
        An agent core whose controller is an ``APACJointController``.

    Raises
    ------
    ValueError
        The controller has no compiled law (PD), its basis is not sampled on the core's
        period, the host is big-endian, or the law's vector is another compiled cycle's
        already (``APACJointController.move_law_into``: one compiled cycle a controller).
    """

    def __init__(self, core: Any) -> None:
        global _TPL_ENDS
        ctl = core.controller
        if not isinstance(ctl, APACJointController) or sys.byteorder != "little" \
                or ctl.basis.step_s != core.control_period_s:
            raise ValueError("the hot cycle needs the compiled APAC law, its basis sampled on "
                             "the core's period, on a little-endian host")
        if _TPL_ENDS is None:
            _TPL_ENDS = _segments()
        self.tpl, self.ends = _TPL_ENDS
        self.core = core
        self.controller = ctl
        self.mode_code = int(MODE_CODES[ctl.mode])
        self.voltage = ctl.mode == "voltage"
        beta = ctl.basis.beta
        self.work = _work(self.tpl, self.ends, self.mode_code, self.voltage, beta, N_PARAMS,
                          ctl.law_size)
        self._head = self.work[:8 * _W_HEAD].view(np.int64)
        at = int(self._head[_W_OUT])
        self.out = self.work[at:at + OUT_BYTES]  # the command payload: out[:n]
        self.out_view = memoryview(self.out.data)  # its bytes: out_view[:n].tobytes()
        # out_views[n] is out_view[:n], made once (a slice made per cycle cost about 80 ns):
        # the command's bytes are out_views[n].tobytes()
        self.out_views = [self.out_view[:n] for n in range(OUT_BYTES + 1)]
        self.cycle = -1  # the prepared cycle (none yet)
        # the prepared cycles: block row r is cycle first + r, for first <= cycle < end
        self.first = self.end = 0
        at = int(self._head[_W_BLOCK])
        self.block = self.work[at:at + 8 * BLOCK * (3 + beta)].view(np.float64).reshape(
            BLOCK, 3 + beta)
        self.q_ds: list[float] = [0.0] * BLOCK  # the block's q_d, as floats
        # the reference the block's rows are sampled from, and its compiled rows (None:
        # sampled in Python; reference_rows.block_sampler)
        self._reference: Any = None
        self._fill: Callable[[np.ndarray, int, int], None] | None = None
        # the law's vector, from now on in the work buffer (its arrays are changed in place,
        # never replaced: APACJointController; the block is refilled in place)
        at = int(self._head[_W_LAW])
        ctl.move_law_into(self.work[at:].view(np.float64))
        # the compiled cycle: kernel(at, payload, cycle), called as it is (numba's entry
        # point has no vectorcall: a partial of it would build and join two argument tuples
        # a call, some 250 instructions), ``at`` the work buffer's address (held here)
        self.kernel = _entry_point()
        self.at: int = self.work.ctypes.data

    @classmethod
    def of(cls, core: Any) -> HotCycle | None:
        """``core``'s compiled usual cycle, or None where its controller has no compiled law
        (PD) or the host is big-endian."""
        try:
            return cls(core)
        except ValueError:
            return None

    @property
    def q_d(self) -> float:
        """The reference position of the prepared cycle."""
        return self.q_ds[self.cycle - self.first]

    def prepare(self, cycle: int) -> None:
        """Make ``cycle`` the prepared one (the next, after a command is out: off the path
        from state to command); outside the prepared block, prepare :data:`BLOCK` cycles from
        it: the reference sampled at each cycle's time ``cycle * Tc`` and the basis rows
        there (the values of ``reference.sample`` and ``basis``, to the bit)."""
        if not self.first <= cycle < self.end:
            core = self.core
            Tc = core.control_period_s
            rows = self.controller.basis.rows_from(cycle)[:BLOCK]
            n = len(rows)
            block = self.block
            reference = core.reference
            if reference is not self._reference:  # (a reference replaced: its own rows)
                self._reference = reference
                self._fill = block_sampler(reference, Tc)
            if self._fill is not None:  # the reference's rows, compiled (reference_rows)
                self._fill(block, n, cycle)
            else:
                sample = reference.sample
                refs: list[tuple[float, float, float]] = []
                add = refs.append
                try:
                    for c in range(cycle, cycle + n):
                        add(sample(c * Tc))
                except Exception:  # the cycles before it are prepared; it fails when its
                    if not refs:  # turn comes (raised to the caller as the law's failure)
                        raise
                n = len(refs)
                block[:n, :3] = np.fromiter(chain.from_iterable(refs), np.float64,
                                            3 * n).reshape(n, 3)
            block[:n, 3:] = rows[:n]
            self.q_ds[:n] = block[:n, 0].tolist()
            self.first, self.end = cycle, cycle + n
            self._head[_W_FIRST] = cycle
            self._head[_W_COUNT] = n
        self.cycle = cycle

    def step(self, payload: bytes) -> int:
        """The usual cycle for ``payload`` (module doc): the command's length in
        :attr:`out` (its bytes: ``out_views[n].tobytes()``), or :data:`HOT_SLOW` /
        :data:`HOT_NONFINITE`. The caller checks that the core has no rejoin pending or
        running (``core.rejoin_pending``, ``joint_agent.agent.StateHandler``)."""
        return self.kernel(self.at, payload, self.cycle)


def _entry_point() -> Any:
    """:func:`hot_step` compiled for its one signature, called without the dispatcher's type
    matching (as ``joint_agent.kernel.step_entry_point``)."""
    i8, u1 = numba.int64, numba.uint8
    sig = (i8, numba.types.Bytes(u1, 1, "C", readonly=True), i8)
    return hot_step.compile(sig)  # numba's public compile: the signature's entry point
