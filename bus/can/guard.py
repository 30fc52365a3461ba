"""What a CAN receiver takes from the bus, and what a sender can put on it (no I/O).

CAN has no sender authentication: any node can send any identifier. The ports therefore
check what they can against what the run expects (docs/DESIGN.md section 4, "What CAN can
and cannot protect"):

- :class:`CycleGate`: an agent takes a cycle from the bus (the apac SYNC, the vendor run
  tick) only within the allowance its controller grants a state
  (``joint_agent.agent.JointAgent.max_step``): the next cycles, plus 1.5 per control period
  of wall time since the last accepted cycle (or the one before it, whichever allows more).
  A forged cycle far ahead is counted (``cycle_jump``) and dropped, so it never moves the
  agent's clock past the plant's.
- :func:`within_float32`: a finite command beyond float32 is sent as the float32 extreme of
  its sign. Every drive saturates a command at its ``max_command`` (far below float32's
  range), so the drive applies what it would apply to the float64 value on the in-process
  and Zenoh paths: a diverging law still reaches the plant and the run ends ``diverged``
  there, as on the other transports, instead of an agent that never answers.
"""

from __future__ import annotations

import math

from .errors import CanFrameError

__all__ = ["FLOAT32_MAX", "REASON_CYCLE_JUMP", "CycleGate", "within_float32"]

FLOAT32_MAX = 3.4028234663852886e38
"""The largest finite float32."""

REASON_CYCLE_JUMP = "cycle_jump"
"""A cycle from the bus beyond the agent's allowance (the agent's own counter's name)."""

CYCLE_MODULUS = 1 << 32


def within_float32(value: float) -> tuple[float, bool]:
    """``value`` as a float32 frame can carry it: a finite value beyond float32 becomes the
    float32 extreme of its sign (True: it was cut). NaN and inf are returned as they are (the
    encoders refuse them; an agent never sends them)."""
    if math.isfinite(value) and abs(value) > FLOAT32_MAX:
        return (FLOAT32_MAX if value > 0 else -FLOAT32_MAX), True
    return value, False


class CycleGate:
    """The cycle an agent's port follows, from the 32-bit cycle numbers the bus carries.

    Parameters
    ----------
    control_period_s : float
        Tc: the allowance grows by 1.5 cycles per Tc of wall time.

    Attributes
    ----------
    cycle : int or None
        The last accepted cycle (full count), None before the first.
    """

    def __init__(self, control_period_s: float) -> None:
        self.tc = control_period_s
        self.cycle: int | None = None
        self.time = 0.0
        self.previous_cycle: int | None = None
        self.previous_time = 0.0

    def allowance(self, now: float) -> int:
        """How far the cycle may move forward at ``now`` (``JointAgent.max_step``'s rule)."""
        assert self.cycle is not None
        since_last = 2 + math.ceil(1.5 * (now - self.time) / self.tc)
        if self.previous_cycle is None:
            return since_last
        since_previous = self.previous_cycle - self.cycle + 2 + math.ceil(
            1.5 * (now - self.previous_time) / self.tc)
        return max(since_last, since_previous)

    def offset(self, cycle32: int) -> int:
        """Signed distance of ``cycle32`` from the last accepted cycle, modulo 2^32."""
        assert self.cycle is not None
        delta = (cycle32 - self.cycle) % CYCLE_MODULUS
        return delta - CYCLE_MODULUS if delta >= CYCLE_MODULUS // 2 else delta

    def admit(self, cycle32: int, now: float, what: str = "SYNC") -> int:
        """Take ``cycle32`` (the bus's cycle mod 2^32) at ``now``: the full cycle.

        Raises
        ------
        CanFrameError
            ``stale_cycle`` (behind), ``duplicate`` (the same cycle again), ``cycle_jump``
            (beyond the allowance).
        """
        if self.cycle is None:
            full = cycle32
        else:
            off = self.offset(cycle32)
            if off <= 0:
                raise CanFrameError("stale_cycle" if off < 0 else "duplicate",
                                    f"{what} {cycle32} after {what} {self.cycle}")
            allowed = self.allowance(now)
            if off > allowed:
                raise CanFrameError(REASON_CYCLE_JUMP, f"{what} {cycle32} is {off} cycles after "
                                                       f"{what} {self.cycle} (allowed {allowed})")
            full = self.cycle + off
        self.previous_cycle, self.previous_time = self.cycle, self.time
        self.cycle, self.time = full, now
        return full
