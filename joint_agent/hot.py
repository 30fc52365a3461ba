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
kernel from there, not written here.

The result is the full path's to the bit (``hot_test.py``): the same reference and basis
values, the same compiled law, the same payload bytes.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from itertools import chain
from typing import Any

import numba
import numpy as np

from contract.messages import command_payload, state_payload

from .kernel import step_at
from .kernel_layout import HOT_NONFINITE, HOT_SLOW, MODE_CODES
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


@numba.njit(cache=True, nogil=True)
def _word(work, at):
    """The little-endian int64 at byte ``at`` of the work buffer (its head's words: read
    byte by byte, no view of the buffer made per call)."""
    x = np.int64(0)
    for i in range(8):
        x |= np.int64(work[at + i]) << (8 * i)
    return x


@numba.njit(cache=True, nogil=True)
def _end(work, at_ends, k):
    """The end of run ``k`` in the runs (their ends are little-endian 16-bit words)."""
    return np.int64(work[at_ends + 2 * k]) | (np.int64(work[at_ends + 2 * k + 1]) << 8)


@numba.njit(cache=True, nogil=True)
def _run_end(buf, pos, work, at_tpl, at_ends, k):
    """Position after run ``k`` of the runs (at ``at_tpl`` of ``work``) matched at ``pos`` of
    ``buf``, or -1."""
    a = 0 if k == 0 else _end(work, at_ends, k - 1)
    n = _end(work, at_ends, k) - a
    if pos + n > len(buf):
        return -1
    t = at_tpl + a
    for i in range(n):
        if buf[pos + i] != work[t + i]:
            return -1
    return pos + n


@numba.njit(cache=True, nogil=True)
def _uint(buf, pos):
    """A msgpack unsigned int below 2**63 at ``pos``: (value, next position), or (0, -1)."""
    if pos >= len(buf):
        return 0, -1
    b = buf[pos]
    if b < 0x80:
        return np.int64(b), pos + 1
    n = 1 if b == 0xCC else (2 if b == 0xCD else (4 if b == 0xCE else (8 if b == 0xCF else 0)))
    if n == 0 or pos + 1 + n > len(buf) or (n == 8 and buf[pos + 1] >= 0x80):
        return 0, -1
    x = np.int64(0)
    for i in range(n):
        x = (x << 8) | np.int64(buf[pos + 1 + i])
    return x, pos + 1 + n


@numba.njit(cache=True, nogil=True)
def _f64(buf, pos, work, fw, at_scratch):
    """The big-endian float64 at ``pos`` (the host is little-endian: bytes reversed into the
    scratch float at byte ``at_scratch`` of ``work``, read through ``fw``, its float64s)."""
    for i in range(8):
        work[at_scratch + 7 - i] = buf[pos + i]
    return fw[at_scratch >> 3]


@numba.njit(cache=True, nogil=True)
def _put_uint(out, pos, x):
    """Write ``x`` (>= 0) in msgpack's smallest unsigned form; the next position."""
    if x < 0x80:
        out[pos] = x
        return pos + 1
    if x < 0x100:
        out[pos] = 0xCC
        n = 1
    elif x < 0x10000:
        out[pos] = 0xCD
        n = 2
    elif x < 0x100000000:
        out[pos] = 0xCE
        n = 4
    else:
        out[pos] = 0xCF
        n = 8
    for i in range(n):
        out[pos + n - i] = (x >> (8 * i)) & 0xFF
    return pos + 1 + n


# The cycle's parts, inlined by numba into ``hot_step`` (its IR, before LLVM): one function as
# before, with the same reads, checks and writes in the same order. The parts return
# positions (``hot_step`` reads the floats) and use the payload before they branch: an array
# used in an inlined part's branches keeps a reference count that LLVM does not prune (some
# 0.05 us a cycle; ``hot_step`` has the 10 of its own arguments, as before).
_part = numba.njit(cache=True, nogil=True, inline="always")


@_part
def _float_at(buf, pos, work, at_tpl, at_ends, k):
    """The position of the float64 after run ``k`` at ``pos``, or -1."""
    n = len(buf)  # (buf's last use before the branch: no reference count left to LLVM)
    pos = _run_end(buf, pos, work, at_tpl, at_ends, k)
    return -1 if pos < 0 or pos + 8 > n else pos


@_part
def _current_field(buf, pos, work, at_tpl, at_ends, voltage):
    """The ``current`` key and its value: (position of its float64, or 0 if nil: no current
    sensor, not taken in voltage mode; next position), or (0, -1). ``buf`` is not empty (its
    head matched)."""
    n = len(buf)
    pos = _run_end(buf, pos, work, at_tpl, at_ends, 4)
    # buf's last use before the branches (no reference count left to LLVM); in bounds: pos -1
    # reads the last byte, not used
    b = buf[min(pos, n - 1)]
    if pos < 0 or pos >= n:
        return 0, -1
    if b == 0xC0:  # nil: no current sensor
        return 0, (-1 if voltage else pos + 1)
    if b == 0xCB and pos + 9 <= n:
        return pos + 1, pos + 9
    return 0, -1


@_part
def _healthy_tail(buf, pos, work, at_tpl, at_ends, cycle):
    """True if the payload ends at ``pos`` with ``fault`` 0 and ``applied_cycle`` nil or the
    cycle before ``cycle`` (else a fault or a held command: the full path)."""
    pos = _run_end(buf, pos, work, at_tpl, at_ends, 5)
    if pos < 0 or pos >= len(buf) or buf[pos] != 0:  # a fault: the full path
        return False
    pos = _run_end(buf, pos + 1, work, at_tpl, at_ends, 6)
    if pos < 0 or pos >= len(buf):
        return False
    if buf[pos] == 0xC0:  # applied cycle not reported
        return pos + 1 == len(buf)
    applied, pos = _uint(buf, pos)
    return pos >= 0 and applied == cycle - 1 and pos == len(buf)


@_part
def _write_command(work, at_out, at_tpl, at_ends, cycle, mode, value, fw, at_scratch):
    """The command payload into ``work`` at ``at_out`` (head, cycle, the mode's run,
    float64): its length."""
    a = _end(work, at_ends, 6)
    n = _end(work, at_ends, 7) - a
    for i in range(n):
        work[at_out + i] = work[at_tpl + a + i]
    pos = _put_uint(work, at_out + n, cycle)
    a = _end(work, at_ends, 7 + mode)
    n = _end(work, at_ends, 8 + mode) - a
    for i in range(n):
        work[pos + i] = work[at_tpl + a + i]
    pos += n
    fw[at_scratch >> 3] = value
    for i in range(8):
        work[pos + i] = work[at_scratch + 7 - i]
    return pos + 8 - at_out


# The work buffer of one agent's compiled cycle (``_work``): everything ``hot_step`` needs
# that is not the state, the law's arrays or the cycle's reference, in one uint8 array (one
# argument to unbox per call instead of five: each array costs the call about as much as the
# arithmetic of a cycle). Its head is int64 words: the offsets of its parts, the mode, then
# the cycles the prepared block holds (``HotCycle.prepare``: the first, how many), the law's
# beta and its number of gains (the layout of its vector, ``APACJointController._arrays``).
# The offsets and sizes are data, not compiled constants: a cached kernel cannot go stale
# when a layout changes.
(_W_ENDS, _W_TPL, _W_OUT, _W_SCRATCH, _W_BLOCK, _W_MODE, _W_VOLTAGE, _W_FIRST, _W_COUNT,
 _W_BETA, _W_PARAMS, _W_HEAD) = range(12)
OUT_BYTES = 64
"""The command payload's room in the work buffer (a command is at most 47 bytes)."""


def _work(tpl: np.ndarray, ends: np.ndarray, mode_code: int, voltage: bool, beta: int,
          n_params: int) -> np.ndarray:
    """The work buffer (see above): the head, the runs' ends (16-bit words), the runs, the
    command's room, an 8-byte scratch float and the block of :data:`BLOCK` prepared cycles
    (float64 rows of ``3 + beta``), each part but the ends and runs at a multiple of 8
    bytes (the whole is float64s to ``hot_step``)."""
    def up(n: int) -> int:
        return -(-n // 8) * 8

    assert int(ends[-1]) < 1 << 16
    at_ends = 8 * _W_HEAD
    at_tpl = at_ends + 2 * len(ends)
    at_out = up(at_tpl + len(tpl))
    at_scratch = at_out + OUT_BYTES
    at_block = at_scratch + 8
    work = np.zeros(at_block + 8 * BLOCK * (3 + beta), dtype=np.uint8)
    head = work[:at_ends].view(np.int64)
    head[[_W_ENDS, _W_TPL, _W_OUT, _W_SCRATCH, _W_BLOCK, _W_MODE, _W_VOLTAGE, _W_BETA,
          _W_PARAMS]] = (at_ends, at_tpl, at_out, at_scratch, at_block, mode_code,
                         int(voltage), beta, n_params)
    work[at_ends:at_tpl].view("<u2")[:] = ends
    work[at_tpl:at_tpl + len(tpl)] = tpl
    return work


# (not nogil: the call is shorter than the GIL's release and re-take, some 60 ns a call)
@numba.njit(cache=True)
def hot_step(work, law, buf, cycle):
    """The usual cycle: read the state payload ``buf``, step the law, write the command.

    Parameters
    ----------
    work : ndarray of uint8
        The work buffer (:func:`_work`): the constant byte runs of the payloads
        (:func:`_segments`), the mode code (``kernel_layout.MODE_CODES``) of the command's
        run, whether a state without its current is refused (voltage mode), the room the
        command payload is written to (``HotCycle.out``) and the block of prepared cycles
        (``HotCycle.prepare``, shape (BLOCK, 3 + beta)): row ``cycle - first`` is the
        reference ``q_d, qdot_d, qddot_d`` at the cycle's time, then its basis row; the
        head says which cycles are held (the first, how many).
    law : ndarray
        The law's vector: ``W`` (4 rows of beta), ``params``, ``state``
        (:func:`joint_agent.kernel.apac_step`; ``APACJointController._arrays``).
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
    # the head's words read byte by byte and one float64 view of the whole buffer: a view
    # made in the call costs about as much as an argument unboxed
    row = cycle - _word(work, 8 * _W_FIRST)
    if row < 0 or row >= _word(work, 8 * _W_COUNT):  # not prepared (the caller prepares it)
        return HOT_SLOW
    at_ends = _word(work, 8 * _W_ENDS)
    at_tpl = _word(work, 8 * _W_TPL)
    at_scratch = _word(work, 8 * _W_SCRATCH)
    fw = work.view(np.float64)
    pos = _run_end(buf, 0, work, at_tpl, at_ends, 0)
    if pos < 0:
        return HOT_SLOW
    c, pos = _uint(buf, pos)
    if pos < 0 or c != cycle:
        return HOT_SLOW
    pos = _float_at(buf, pos, work, at_tpl, at_ends, 1)
    if pos < 0:
        return HOT_SLOW
    t = _f64(buf, pos, work, fw, at_scratch)
    pos = _float_at(buf, pos + 8, work, at_tpl, at_ends, 2)
    if pos < 0:
        return HOT_SLOW
    q = _f64(buf, pos, work, fw, at_scratch)
    pos = _float_at(buf, pos + 8, work, at_tpl, at_ends, 3)
    if pos < 0:
        return HOT_SLOW
    qdot = _f64(buf, pos, work, fw, at_scratch)
    at, pos = _current_field(buf, pos + 8, work, at_tpl, at_ends,
                             _word(work, 8 * _W_VOLTAGE) != 0)
    if pos < 0:
        return HOT_SLOW
    current = _f64(buf, at, work, fw, at_scratch) if at else 0.0  # 0: not read (nil)
    if not (current - current == 0.0
            and _healthy_tail(buf, pos, work, at_tpl, at_ends, cycle)):
        return HOT_SLOW
    if not (t >= 0.0 and t - t == 0.0 and q - q == 0.0 and qdot - qdot == 0.0):
        return HOT_SLOW
    beta = _word(work, 8 * _W_BETA)
    n_params = _word(work, 8 * _W_PARAMS)
    b = (_word(work, 8 * _W_BLOCK) >> 3) + row * (3 + beta)  # the row, in float64s
    # the law's step where its arrays lie: W, params, state in the law's vector, phi in the row
    value = step_at(law, 0, beta, fw, b + 3, law, 4 * beta, law, 4 * beta + n_params, q, qdot,
                    fw[b], fw[b + 1], fw[b + 2], current, True)
    if not value - value == 0.0:
        return HOT_NONFINITE
    return _write_command(work, _word(work, 8 * _W_OUT), at_tpl, at_ends, cycle,
                          _word(work, 8 * _W_MODE), value, fw, at_scratch)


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
        period, or the host is big-endian.
    """

    def __init__(self, core: Any) -> None:
        global _TPL_ENDS
        ctl = core.controller
        if not hasattr(ctl, "_params") or sys.byteorder != "little" \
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
        self.work = _work(self.tpl, self.ends, self.mode_code, self.voltage, beta,
                          len(ctl._params))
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
        self.block = self.work[at:].view(np.float64).reshape(BLOCK, 3 + beta)
        self.q_ds: list[float] = [0.0] * BLOCK  # the block's q_d, as floats
        # the reference the block's rows are sampled from, and its compiled rows (None:
        # sampled in Python; reference_rows.block_sampler)
        self._reference: Any = None
        self._fill: Callable[[np.ndarray, int, int], None] | None = None
        # the arguments that never change bound once (the law's arrays are changed in place,
        # never replaced: APACJointController; the block is refilled in place):
        # call(payload, cycle) is the compiled cycle
        law = ctl._arrays
        assert ctl._W.base is law and ctl._params.base is law and ctl._state.base is law
        self.call = functools.partial(_entry_point(), self.work, law)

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
        return self.call(payload, self.cycle)


def _entry_point() -> Any:
    """:func:`hot_step` compiled for its one signature, called without the dispatcher's type
    matching (as ``joint_agent.kernel.step_entry_point``)."""
    f8, i8, u1 = numba.float64, numba.int64, numba.uint8
    vec = numba.types.Array(f8, 1, "C")
    sig = (numba.types.Array(u1, 1, "C"), vec, numba.types.Bytes(u1, 1, "C", readonly=True),
           i8)
    return hot_step.compile(sig)  # numba's public compile: the signature's entry point
