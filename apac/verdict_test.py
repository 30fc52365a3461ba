"""The verdict of a run: each outcome, its reasons and its exit code."""

from __future__ import annotations

import math
import signal

import numpy as np
import pytest

from .verdict import OUTCOMES, exit_code, judge, overrule

TC = 0.001
JOINTS = ["joint1", "joint2"]
BOUND = [math.radians(5.0)] * 2


def _errors(n: int = 1000) -> np.ndarray:
    return np.full((n, 2), math.radians(0.01))


def test_a_sound_run_is_ok_and_exits_0():
    v = judge(_errors(), TC, JOINTS, BOUND, cycles_expected=1000)
    assert (v.outcome, v.reasons, v.exit_code) == ("ok", (), 0)


def test_an_error_past_the_bound_is_tracking_lost_naming_joint_cycle_and_time():
    e = _errors()
    e[450:, 1] = math.radians(262.0)
    v = judge(e, TC, JOINTS, BOUND, cycles_expected=1000)
    assert v.outcome == "tracking_lost" and v.exit_code == 1
    (line,) = v.reasons
    assert line.startswith("joint2: tracking error 262 deg exceeds the bound 5 deg from "
                           "cycle 450 (t = 0.4500 s)")


def test_the_bound_is_per_joint():
    e = _errors()
    e[:, 0] = math.radians(6.0)
    assert judge(e, TC, JOINTS, [math.radians(7.0), BOUND[1]]).outcome == "ok"
    assert judge(e, TC, JOINTS, BOUND).outcome == "tracking_lost"


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_value_anywhere_is_diverged(bad):
    e = _errors()
    qdot = np.zeros((1000, 2))
    qdot[700, 0] = bad
    v = judge(e, TC, JOINTS, BOUND, states=(qdot,))
    assert v.outcome == "diverged" and v.exit_code == 1
    assert v.reasons == ("joint1: non-finite state (NaN or inf) at cycle 700 (t = 0.7000 s)",)


def test_the_plants_divergence_report_is_diverged():
    v = judge(_errors(5), TC, JOINTS, BOUND, cycles_expected=1000,
              diverged="joint1: the plant diverged at cycle 5")
    assert v.outcome == "diverged"  # not aborted, though the run stopped short


FAULT = {"joint": "joint2", "kind": "watchdog", "cycle": 450, "t_s": 0.45}


def test_a_latched_drive_under_continue_that_loses_the_bound_is_faulted():
    e = _errors()
    e[460:, 1] = math.radians(100.0)
    v = judge(e, TC, JOINTS, BOUND, faults=[FAULT], fault_policy="continue")
    assert v.outcome == "faulted"
    assert v.reasons[0] == "joint2: drive fault (watchdog) latched at cycle 450 (t = 0.4500 s)"
    assert v.reasons[1].startswith("joint2: tracking error")


def test_a_latched_drive_under_continue_with_every_bound_held_is_ok_and_said():
    v = judge(_errors(), TC, JOINTS, BOUND, faults=[FAULT], fault_policy="continue")
    assert v.outcome == "ok" and len(v.reasons) == 1 and "every bound held" in v.reasons[0]


def test_a_latched_drive_under_stop_is_faulted():
    v = judge(_errors(460), TC, JOINTS, BOUND, faults=[FAULT], fault_policy="stop",
              stopped_by_policy={"joint": "joint2", "t_s": 0.46}, cycles_expected=1000)
    assert v.outcome == "faulted"  # stopped short by the policy: not "aborted"


def test_a_run_that_ends_short_is_aborted():
    v = judge(_errors(300), TC, JOINTS, BOUND, cycles_expected=1000)
    assert v.outcome == "aborted" and "cycle 300 (t = 0.3000 s)" in v.reasons[0]


def test_abort_and_interrupt_come_first():
    e = _errors()
    e[:, 0] = math.nan
    v = judge(e, TC, JOINTS, BOUND, aborted=["plant (pid 7): killed by signal 9"])
    assert v.outcome == "aborted" and v.reasons[0] == "plant (pid 7): killed by signal 9"
    v = judge(e, TC, JOINTS, BOUND, interrupted_by=int(signal.SIGINT))
    assert v.outcome == "interrupted" and v.exit_code == 130


def test_the_supervisor_overrules_the_plants_interrupt_with_what_it_saw():
    plant = {"outcome": "interrupted", "reasons": ["interrupted by signal 2 at cycle 9"]}
    v = overrule(plant, aborted=["agent joint2 (pid 9): killed by signal 9 (SIGKILL)"])
    assert v.outcome == "aborted" and v.reasons == (
        "agent joint2 (pid 9): killed by signal 9 (SIGKILL)",)
    assert overrule({"outcome": "ok", "reasons": []}).outcome == "ok"


def test_exit_codes():
    assert [exit_code(o) for o in OUTCOMES] == [0, 1, 1, 1, 1, 130]


def test_an_error_equal_to_the_bound_holds_it():
    """The bound is exceeded only by an error above it: exactly at the bound is ok, the next
    float above it is tracking_lost (``[acceptance] max_error_deg``: must not exceed)."""
    e = _errors()
    e[300, 1] = BOUND[1]
    assert judge(e, TC, JOINTS, BOUND, cycles_expected=1000).outcome == "ok"
    e[300, 1] = -BOUND[1]
    assert judge(e, TC, JOINTS, BOUND, cycles_expected=1000).outcome == "ok"
    e[300, 1] = np.nextafter(BOUND[1], np.inf)
    v = judge(e, TC, JOINTS, BOUND, cycles_expected=1000)
    assert v.outcome == "tracking_lost" and "from cycle 300 " in v.reasons[0]


def test_a_can_drives_state_change_ends_the_run_faulted_not_aborted():
    fault = {"joint": "joint2", "kind": "drive_state", "cycle": 100, "t_s": 0.1,
             "what": "Estop (node 2) during the run"}
    v = judge(_errors(100), TC, JOINTS, BOUND, cycles_expected=1000, faults=[fault])
    assert v.outcome == "faulted" and v.exit_code == 1
    assert v.reasons == ("joint2: drive state changed at cycle 100 (t = 0.1000 s): Estop "
                         "(node 2) during the run; the run was stopped",)
