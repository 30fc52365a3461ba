"""Tests of ``bus/can/guard.py``: the cycles an agent takes from the bus, and commands beyond
float32 (pure functions, no bus)."""

from __future__ import annotations

import math
import struct

import pytest

from bus.can.errors import CanFrameError
from bus.can.guard import FLOAT32_MAX, REASON_CYCLE_JUMP, CycleGate, within_float32

TC = 2.0 ** -10  # (binary-exact: the allowance's arithmetic has no rounding here)


def reason(gate: CycleGate, cycle32: int, now: float) -> str:
    with pytest.raises(CanFrameError) as exc:
        gate.admit(cycle32, now)
    return exc.value.reason


def test_the_first_cycle_is_taken_then_only_the_next_ones_within_the_allowance():
    gate = CycleGate(TC)
    assert gate.admit(200, 0.0) == 200
    assert gate.admit(201, 0.0) == 201
    # at the same instant: two cycles ahead at most (the agent's max_step: 2 + 1.5 per Tc)
    assert reason(gate, 204, 0.0) == REASON_CYCLE_JUMP
    assert reason(gate, 201 + 500, 0.0) == REASON_CYCLE_JUMP  # a forged SYNC far ahead
    assert reason(gate, 201, 0.0) == "duplicate"
    assert reason(gate, 150, 0.0) == "stale_cycle"
    assert gate.cycle == 201  # none of them moved it
    assert gate.admit(203, 0.0) == 203


def test_the_allowance_grows_with_the_wall_clock_as_the_agents_does():
    gate = CycleGate(TC)
    gate.admit(10, 0.0)
    # 100 periods of silence (a paused agent, a lockstep plant held): 2 + 150 cycles
    assert gate.allowance(100 * TC) == 152
    assert reason(gate, 10 + 153, 100 * TC) == REASON_CYCLE_JUMP
    assert gate.admit(10 + 152, 100 * TC) == 162
    # measured from the cycle before as well: an old cycle handled late, then the current one
    gate = CycleGate(TC)
    gate.admit(0, 0.0)
    gate.admit(1, 50 * TC)  # handled 50 periods late
    assert gate.allowance(50 * TC) == 0 - 1 + 2 + 75  # since the one before: 76 cycles
    assert gate.admit(70, 50 * TC) == 70


def test_cycles_wrap_modulo_2_32():
    gate = CycleGate(TC)
    m = 1 << 32
    assert gate.admit(m - 1, 0.0) == m - 1
    assert gate.admit(0, 0.0) == m  # one ahead across the wrap: the full count goes on
    assert gate.admit(2, 0.0) == m + 2
    assert reason(gate, (m + 2 + (1 << 31)) % m, 0.0) == "stale_cycle"  # -2^31: behind


def test_a_command_beyond_float32_is_sent_as_its_extreme():
    assert within_float32(1e39) == (FLOAT32_MAX, True)
    assert within_float32(-1e300) == (-FLOAT32_MAX, True)
    assert within_float32(2.5) == (2.5, False)
    assert within_float32(FLOAT32_MAX) == (FLOAT32_MAX, False)
    assert struct.unpack("<f", struct.pack("<f", FLOAT32_MAX))[0] == FLOAT32_MAX
    value, cut = within_float32(math.inf)  # refused by the encoders, as before
    assert math.isinf(value) and not cut
