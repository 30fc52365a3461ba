"""The check-agent judge on recorded events: a clean lockstep and real-time record meets every
requirement, and each fault, alone, fails its own requirement (apac/agent_requirements.py)."""

from __future__ import annotations

import msgpack
import pytest

from contract.messages import CommandMsg, ControlMsg, ReadyMsg, StateMsg

from .agent_requirements import (
    REQUIREMENTS,
    AgentExit,
    CheckFacts,
    Event,
    all_met,
    judge,
    stop_time,
)

TOKEN, OTHER = b"\x01" * 16, b"\x02" * 16
TC = 0.01


def facts(clock="lockstep"):
    return CheckFacts("joint2", TOKEN, {"joint1": OTHER, "joint2": TOKEN}, "torque", clock, TC,
                      0.8 * TC if clock == "realtime" else None)


def record(cycles=20, latency=0.001, mode="torque", token=TOKEN, ready=True, twice=(),
           skip=(), foreign=False, late_stop=False):
    """A run as the observer sees it: a ready, then per cycle joint 2's state and its
    command (``latency`` s later), joint 1's command with joint 1's token, and the stop."""
    ev = []
    if ready:
        ev.append(Event(0.0, "ready", "joint2", ReadyMsg("joint2", "torque", 42).encode(),
                        token))
    ev.append(Event(0.05, "control", "", ControlMsg("start").encode()))
    t = 0.1
    for c in range(cycles):
        t = 0.1 + c * TC
        ev.append(Event(t, "state", "joint2", StateMsg(c, c * TC, 0.1, 0.0, 0.0).encode()))
        ev.append(Event(t + 0.0002, "cmd", "joint1", CommandMsg(c, "torque", 1.0).encode(),
                        OTHER))
        if c in skip:
            continue
        for _ in range(2 if c in twice else 1):
            ev.append(Event(t + latency, "cmd", "joint2", CommandMsg(c, mode, 0.5).encode(),
                            token))
        if foreign:
            ev.append(Event(t + latency, "cmd", "joint1", CommandMsg(c, mode, 9.0).encode(),
                            token))
    stop = t + 0.02
    ev.append(Event(stop, "control", "", ControlMsg("stop", "run complete").encode()))
    if late_stop:
        ev.append(Event(stop + 1.0, "cmd", "joint2", CommandMsg(cycles, mode, 0.5).encode(),
                        token))
    return ev, AgentExit(stop, stop + 0.05, 0)


def statuses(reqs):
    return {r.name: r.status for r in reqs}


def failed(reqs):
    return {r.name for r in reqs if r.status == "failed"}


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_a_clean_record_meets_every_requirement(clock):
    ev, ex = record()
    reqs = judge(ev, facts(clock), ex)
    assert [r.name for r in reqs] == list(REQUIREMENTS)
    assert all_met(reqs), [(r.name, r.status, r.detail) for r in reqs]
    assert statuses(reqs)["deadline"] == ("not applicable" if clock == "lockstep" else "met")
    assert "20 commands for 20 cycles" in reqs[1].detail


def test_no_ready_fails_ready_and_leaves_the_cycle_rules_unjudged():
    ev, ex = record(cycles=0, ready=False)
    reqs = judge(ev, facts(), ex)
    assert failed(reqs) == {"ready"}
    assert statuses(reqs)["one_command_per_cycle"] == "not judged" and not all_met(reqs)


def test_a_malformed_ready_is_no_ready():
    ev, ex = record()
    ev[0] = Event(0.0, "ready", "joint2", msgpack.packb({"v": 1, "joint": "joint2"}), TOKEN)
    assert failed(judge(ev, facts(), ex)) == {"ready"}


def test_a_ready_in_a_mode_the_drive_does_not_serve_fails_ready():
    ev, ex = record()
    ev[0] = Event(0.0, "ready", "joint2", ReadyMsg("joint2", "voltage", 42).encode(), TOKEN)
    reqs = judge(ev, facts(), ex)
    assert "ready" in failed(reqs)


def test_two_commands_for_one_state_fail_one_command_per_cycle():
    ev, ex = record(twice={3, 7})
    reqs = judge(ev, facts(), ex)
    assert failed(reqs) == {"one_command_per_cycle"}
    assert "2 beyond one per state" in reqs[1].detail


def test_a_state_sent_again_may_be_answered_again():
    ev, ex = record()
    again = next(e for e in ev if e.kind == "state" and e.payload == StateMsg(
        5, 5 * TC, 0.1, 0.0, 0.0).encode())
    ev += [Event(again.t + 0.5, "state", "joint2", again.payload),
           Event(again.t + 0.501, "cmd", "joint2", CommandMsg(5, "torque", 0.5).encode(),
                 TOKEN)]
    ev.sort(key=lambda e: e.t)
    assert all_met(judge(ev, facts(), ex))


def test_unanswered_cycles_fail_in_lockstep_and_not_in_real_time_when_few():
    ev, ex = record(skip={19})  # the last cycle: the run stalled there
    assert failed(judge(ev, facts("lockstep"), ex)) == {"one_command_per_cycle"}
    ev, ex = record(cycles=100, skip={4, 9, 33})  # 3 %: more than the observer may miss
    assert failed(judge(ev, facts("lockstep"), ex)) == {"one_command_per_cycle"}
    assert all_met(judge(ev, facts("realtime"), ex))
    ev, ex = record(cycles=100, skip={4, 9})  # 2 %: a sample or two lost to the observer
    assert all_met(judge(ev, facts("lockstep"), ex))
    ev, ex = record(skip=set(range(15)))
    assert "one_command_per_cycle" in failed(judge(ev, facts("realtime"), ex))


def test_a_state_lost_to_the_observer_leaves_its_command_answered_once():
    ev, ex = record()
    lost = StateMsg(6, 6 * TC, 0.1, 0.0, 0.0).encode()
    ev = [e for e in ev if e.payload != lost]
    assert all_met(judge(ev, facts(), ex))


def test_a_command_for_a_cycle_never_published_fails():
    ev, ex = record()
    ev.insert(-1, Event(0.5, "cmd", "joint2", CommandMsg(99, "torque", 0.5).encode(), TOKEN))
    reqs = judge(ev, facts(), ex)
    assert failed(reqs) == {"one_command_per_cycle"} and "1 for a cycle never" in reqs[1].detail


def test_a_malformed_command_fails_one_command_per_cycle():
    ev, ex = record()
    ev.insert(-1, Event(0.5, "cmd", "joint2", msgpack.packb({"v": 1, "cycle": 3,
                                                            "mode": "torque",
                                                            "value": float("nan")}), TOKEN))
    assert failed(judge(ev, facts(), ex)) == {"one_command_per_cycle"}


def test_another_mode_than_the_ready_announced_fails_mode_and_unit():
    for mode in ("voltage", "current"):  # not servable; servable but not the ready's mode
        ev, ex = record(mode=mode)
        reqs = judge(ev, facts(), ex)
        assert failed(reqs) == {"mode_and_unit"}, mode


def test_puts_without_the_token_fail_token():
    ev, ex = record(token=None)
    reqs = judge(ev, facts(), ex)
    assert failed(reqs) == {"token"} and "0 of 21 messages" in reqs[3].detail
    ev, ex = record(token=b"\x03" * 16)
    assert failed(judge(ev, facts(), ex)) == {"token"}


def test_late_commands_fail_the_deadline_in_real_time_only():
    ev, ex = record(latency=0.009)  # 9 ms after the state; the window is 8 ms
    assert failed(judge(ev, facts("realtime"), ex)) == {"deadline"}
    assert all_met(judge(ev, facts("lockstep"), ex))
    ev, ex = record(latency=0.001)
    late = [i for i, e in enumerate(ev) if e.kind == "cmd" and e.joint == "joint2"][:2]
    for i in late:  # two late of twenty: within the tolerance of 10 %
        ev[i] = Event(ev[i].t + 0.02, *(ev[i].kind, ev[i].joint, ev[i].payload,
                                        ev[i].attachment))
    assert all_met(judge(ev, facts("realtime"), ex))


def test_an_agent_that_stays_or_leaves_early_or_talks_after_the_stop_fails_leaving():
    ev, ex = record()
    stop = stop_time(ev)
    assert stop == ex.stop_t
    assert failed(judge(ev, facts(), AgentExit(stop, None, None))) == {"leaves_at_stop"}
    assert failed(judge(ev, facts(), AgentExit(stop, stop + 6.0, 0))) == {"leaves_at_stop"}
    assert failed(judge(ev, facts(), AgentExit(stop, stop - 2.0, 1))) == {"leaves_at_stop"}
    ev, ex = record(late_stop=True)
    reqs = judge(ev, facts(), ex)
    assert "leaves_at_stop" in failed(reqs)
    assert statuses(judge(ev, facts(), AgentExit(None, None, None)))["leaves_at_stop"] == \
        "not judged"


def test_a_put_on_another_joints_key_fails_own_joint_only():
    ev, ex = record(foreign=True)
    reqs = judge(ev, facts(), ex)
    assert failed(reqs) == {"own_joint_only"} and "joint1/cmd x20" in reqs[-1].detail
