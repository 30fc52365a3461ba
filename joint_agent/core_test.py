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


def test_recovery_is_off_by_default_a_latch_then_changes_nothing():
    c = core()
    c.step(0, 0.01, 0.1, 0.0)
    c.step(1, 2.0, 0.0, 0.0, fault=1)
    c.step(2, 2.0, 0.0, 0.0, fault=0)
    assert c.rejoin is None and not c.rearm_wanted and c.recoveries == 0


def test_recovery_after_a_latch_rearms_and_rejoins_from_the_measured_state_frozen():
    c = core()
    c.enable_recovery(0.3, max_rate=5.0, max_acceleration=50.0)
    for k in range(10):
        c.step(k, 0.0, 0.0, 0.0)
    learned = c.controller.export_state()
    c.step(10, -2.0, -1.0, 0.0, fault=1)  # the drive latched (the agent was paused): limp
    assert c.rearm_wanted and c.rejoin is None
    assert c.controller.export_state() == learned  # frozen while faulted
    u = c.step(11, -2.0, -1.0, 0.0, fault=0)  # re-armed: rejoin from the fallen state
    assert not c.rearm_wanted and c.recoveries == 1 and c.rejoin is not None
    assert c.controller.last_sliding_variable == pytest.approx(0.0, abs=1e-12)
    assert abs(u) < 10.0  # the command of a zero error, not of a 2 rad fall
    # the offset (-2 rad) is too far for 0.3 s within 5 rad/s and 50 rad/s^2: it lasts longer
    T = c.rejoin.T
    assert T > 0.3
    peaks = [c.rejoin.sample(c.rejoin.t0 + T * i / 200) for i in range(200)]
    assert max(abs(h[1]) for h in peaks) <= 5.0 and max(abs(h[2]) for h in peaks) <= 50.0
    for k in range(12, 12 + int(T / TC) - 2):  # the adaptation stays frozen along the rejoin
        c.step(k, -2.0, -1.0, 0.0)
    assert c.controller.export_state() == learned
    for k in range(12 + int(T / TC) - 2, 12 + int(T / TC) + 10):
        c.step(k, 0.0, 0.0, 0.0)
    assert c.rejoin is None and c.controller.export_state() != learned


def test_a_stop_by_policy_is_never_rearmed_by_the_agent():
    c = core()
    c.enable_recovery(0.3)
    c.step(0, 0.0, 0.0, 0.0, fault=4)  # FAULT_STOPPED
    assert not c.rearm_wanted and c._rejoin_request is None


def test_recovery_rejoin_starts_again_while_the_drive_has_not_applied_the_agents_commands():
    c = core()
    c.enable_recovery(0.3, max_rate=10.0, max_acceleration=100.0)
    c.step(10, -1.0, 0.0, 0.0, fault=1, applied_cycle=5)
    c.step(11, -1.0, 0.0, 0.0, fault=0, applied_cycle=5)  # re-armed: rejoin from here
    first = c.rejoin
    assert first.t0 == 11 * TC
    c.step(60, -1.2, -3.0, 0.0, fault=0, applied_cycle=5)  # late commands: the joint fell on
    assert c.rejoin is not first and c.rejoin.t0 == 60 * TC
    assert c.controller.last_sliding_variable == pytest.approx(0.0, abs=1e-12)
    c.step(61, -1.2, -3.0, 0.0, fault=0, applied_cycle=60)  # applied: engaged from now on
    engaged = c.rejoin
    c.step(63, -1.2, -3.0, 0.0, fault=0, applied_cycle=61)  # a held command later: kept
    assert c.rejoin is engaged


def test_rejoin_pending_follows_the_request_and_the_rejoin_under_way():
    c = core()
    assert not c.rejoin_pending
    c.request_rejoin(0.2)
    assert c.rejoin_pending and c.rejoin is None
    c.step(0, 0.3, 0.0, 0.0)  # the first armed step starts the rejoin: request taken
    assert c._rejoin_request is None and c.rejoin is not None and c.rejoin_pending
    for k in range(1, int(0.2 / TC) + 3):  # the rejoin runs out
        c.step(k, 0.0, 0.0, 0.0)
    assert c.rejoin is None and not c.rejoin_pending
