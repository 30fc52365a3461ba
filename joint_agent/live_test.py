"""LiveGains: a forwarded gain change is applied at exactly its cycle, before that cycle's
command, as the in-process run applies it (the same commands, bit for bit)."""

from __future__ import annotations

import math

import numpy as np

from contract.messages import ParamMsg
from joint_agent.core import JointAgentCore
from joint_agent.law import APACGains, APACJointController
from joint_agent.live import LiveGains
from joint_agent.trajectory import CosineReference

TC = 0.00025


def _core() -> JointAgentCore:
    law = APACJointController(APACGains(horizon_s=1.0), "torque", TC, torque_constant=1.0)
    return JointAgentCore("j1", law, CosineReference(math.radians(40), 1.0), TC)


def _run(step, changes_at=None, cycles=40) -> list[float]:
    """Command of each cycle for a made-up measured state; ``changes_at`` applies gains by
    hand on the core just before a cycle's step (what the in-process run does)."""
    out = []
    for c in range(cycles):
        for name, value in (changes_at or {}).get(c, []):
            step.__self__.controller.set_gains(**{name: value})
        out.append(step(c, 0.01 * math.sin(c), 0.1 * math.cos(c), None))
    return out


def test_a_change_applies_at_its_cycle_as_in_process():
    by_hand = _core()
    ref = _run(by_hand.step, {10: [("K", 300.0)], 25: [("Lambda", 40.0), ("K", 50.0)]})
    core = _core()
    lines: list[str] = []
    live = LiveGains(core, log=lines.append)
    # arrive early and out of cycle order; same-cycle changes keep their order
    live.push(ParamMsg(25, "j1", "Lambda", 40.0))
    live.push(ParamMsg(10, "j1", "K", 300.0))
    live.push(ParamMsg(25, "j1", "K", 50.0))
    got = _run(live.step)
    assert np.array_equal(got, ref)  # bit for bit
    assert live.applied == [(10, "K", 300.0), (25, "Lambda", 40.0), (25, "K", 50.0)]
    assert lines[0] == "apac agent j1: K = 300 from cycle 10 (tagged 10)"
    assert core.controller.gains.K == 50.0 and core.controller.gains.Lambda == 40.0
    assert not live.dropped
    plain = _run(_core().step)
    assert got[:10] == plain[:10] and got[10] != plain[10]
    assert live.name == "j1" and live.mode == "torque" and live.controller is core.controller


def test_a_late_change_is_counted_and_applied_at_the_next_cycle():
    core = _core()
    live = LiveGains(core)
    for c in range(5):
        live.step(c, 0.0, 0.0, None)
    live.push(ParamMsg(3, "j1", "K", 123.0))  # its cycle is past
    assert core.controller.gains.K != 123.0 and not live.dropped
    live.step(5, 0.0, 0.0, None)
    assert live.applied == [(5, "K", 123.0)] and core.controller.gains.K == 123.0
    assert dict(live.dropped) == {"late_param": 1}


def test_a_change_the_law_refuses_is_dropped_and_counted_never_applied():
    core = _core()
    live = LiveGains(core)
    live.push(ParamMsg(1, "j1", "rho", 2.0))  # a name the wire takes, not a live gain of APAC
    live.push(ParamMsg(2, "j1", "K", 150.0))
    for c in range(4):
        live.step(c, 0.0, 0.0, None)
    assert live.applied == [(2, "K", 150.0)] and core.controller.gains.rho == 1.0
    assert dict(live.dropped) == {"refused_param": 1}
