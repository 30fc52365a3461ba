"""The agent core: time from the cycle, adaptation frozen while the drive is faulted, rejoin."""

import math

import pytest

from joint_agent.core import JointAgentCore, Rejoin
from joint_agent.law import APACGains, APACJointController
from joint_agent.trajectory import CosineReference

TC = 0.00025


def core():
    law = APACJointController(APACGains(horizon_s=2.0), "torque", TC)
    return JointAgentCore("j", law, CosineReference(0.5), TC)


def test_adaptation_is_frozen_while_the_drive_reports_a_fault():
    c = core()
    c.step(0, 0.01, 0.1, 0.0)
    before = c.controller.export_state()
    for k in range(1, 50):
        c.step(k, 0.2, 3.0, 0.0, fault=1)
    assert c.controller.export_state() == before
    c.step(50, 0.2, 3.0, 0.0, fault=0)
    assert c.controller.export_state() != before


def test_adaptation_skips_a_step_whose_previous_command_the_drive_held():
    c = core()
    c.step(0, 0.01, 0.1, 0.0, applied_cycle=None)  # no command yet: not reported, adapts
    after_0 = c.controller.export_state()
    assert after_0 != core().controller.export_state()
    c.step(1, 0.02, 0.2, 0.0, applied_cycle=0)  # cycle 0's command was applied: adapts
    after_1 = c.controller.export_state()
    assert after_1 != after_0 and c.held_steps == 0
    u = c.step(2, 0.03, 0.3, 0.0, applied_cycle=0)  # cycle 1's was late, 0's held: frozen
    assert c.controller.export_state() == after_1 and c.held_steps == 1
    # the command itself is still the law's (same as an adapting twin's, before its update)
    twin = core()
    for k, (q, qd) in enumerate([(0.01, 0.1), (0.02, 0.2), (0.03, 0.3)]):
        v = twin.step(k, q, qd, 0.0)
    assert u == v


def test_rejoin_quintic_boundary_conditions():
    r = Rejoin(1.0, 0.2, 3.0, 0.3)
    assert r.sample(1.0) == pytest.approx((0.2, 3.0, 0.0))
    end = r.sample(1.3 - 1e-9)
    assert end == pytest.approx((0.0, 0.0, 0.0), abs=1e-3)
    assert r.sample(1.3) is None


def test_rejoin_starts_at_the_first_armed_step_with_zero_sliding_variable():
    c = core()
    c.request_rejoin(0.3)
    c.step(100, 0.3, 2.0, 0.0, fault=1)  # still faulted: no rejoin yet
    assert c.rejoin is None
    c.step(101, 0.3, 2.0, 0.0, fault=0)
    assert c.rejoin is not None and c.rejoin.t0 == 101 * TC
    assert c.controller.last_sliding_variable == pytest.approx(0.0, abs=1e-12)
    assert math.isfinite(c.controller.last_desired_torque)
