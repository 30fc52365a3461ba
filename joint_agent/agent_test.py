"""The agent's state handler: what it accepts, steps and sends (a stand-in core and port)."""

from __future__ import annotations

import math
from collections import Counter

import pytest

from contract.messages import StateMsg, state_payload
from contract.ports import AgentPortBase
from joint_agent import agent as agent_module
from joint_agent.agent import AgentStats, StateHandler
from joint_agent.core import JointAgentCore as Core
from joint_agent.law import APACGains, APACJointController
from joint_agent.trajectory import CosineReference

TC = 2.0**-10  # exact in binary: wall times add without rounding


class _Core:
    control_period_s = TC
    rejoin_pending = False

    def compiled_step(self) -> None:  # its own step: the full path
        return None

    def __init__(self) -> None:
        self.cycles: list[int] = []

    def step(self, cycle, q, qdot, current, fault, applied_cycle) -> float:
        self.cycles.append(cycle)
        return 0.5


class _Port(AgentPortBase):
    def __init__(self) -> None:
        self.sent: list = []

    def send_command(self, msg) -> None:
        self.sent.append(msg)


@pytest.fixture
def clock(monkeypatch):
    now = [100.0]
    monkeypatch.setattr(agent_module.time, "monotonic", lambda: now[0])
    return now


def _state(c: int) -> bytes:
    return StateMsg(c, c * TC, 0.1, 0.0, 0.0, 0, c - 1 if c else None).encode()


def test_a_first_state_past_the_agents_cycles_is_dropped_and_the_real_one_served():
    """The schema's cycle goes to 2**64 - 1; a state at or past ``MAX_CYCLE`` (the law's
    arithmetic holds cycles in int64s) is counted ``cycle_out_of_range`` and dropped, even as
    the agent's first state, where no last cycle bounds the jump: the real law is not stepped
    there (it would fail and stop the agent) and the plant's state is answered after."""
    law = APACJointController(APACGains(horizon_s=3.0), "torque", TC, torque_constant=1.0)
    core = Core("j", law, CosineReference(math.radians(40), 1.0), TC)
    port, stats = _Port(), AgentStats(dropped=Counter())
    h = StateHandler(core, port, "torque", stats)
    for c in (2**64 - 1, 2**63, agent_module.MAX_CYCLE):
        h(StateMsg(c, c * TC, 0.1, 0.0, 0.0, 0, c - 1).encode())
    assert stats.dropped == {"cycle_out_of_range": 3} and not port.sent and h.error is None
    h(_state(0))
    assert [m.cycle for m in port.sent] == [0] and h.error is None


def test_a_forged_far_future_state_is_dropped_and_the_run_goes_on(clock):
    core, port, stats = _Core(), _Port(), AgentStats(dropped=Counter())
    h = StateHandler(core, port, "torque", stats)
    for c in range(5):
        clock[0] += TC
        h(_state(c))
    h(_state(500))  # forged: 500 cycles ahead, no time passed
    assert stats.dropped == {"cycle_jump": 1}
    clock[0] += TC
    h(_state(5))  # the plant's real next state is served
    assert core.cycles == [0, 1, 2, 3, 4, 5] and [m.cycle for m in port.sent] == core.cycles


def test_a_late_state_and_a_lost_one_do_not_lock_the_agent_out(clock):
    """State 10 arrives 3 periods late, 11 is lost, 12 arrives on time: the agent may drop a
    few, but it must accept the plant's states again within a few cycles (with an allowance
    that grew only as fast as the plant's clock it would have dropped every state after)."""
    core, port, stats = _Core(), _Port(), AgentStats(dropped=Counter())
    h = StateHandler(core, port, "torque", stats)
    for c in range(10):
        clock[0] += TC
        h(_state(c))
    clock[0] += 4 * TC  # state 10 is late by 3 periods
    h(_state(10))
    for c in range(13, 40):  # 11 and 12 were lost; the plant goes on at one cycle a period
        clock[0] += TC
        h(_state(c))
    assert core.cycles[-1] == 39
    assert stats.dropped.get("cycle_jump", 0) <= 3


def test_after_a_stall_the_plants_current_state_follows_an_old_one(clock):
    """The agent stalls for 30 periods: the first state it then handles is the old state 10,
    and the plant's current state 40 follows at once (a moteus servo answers the query of
    state 10's command with its latest sample). Dropping 40 would leave a moteus client with
    no state to answer; the plant's clock allows it: 40 periods since state 0 was on time."""
    core, port, stats = _Core(), _Port(), AgentStats(dropped=Counter())
    h = StateHandler(core, port, "torque", stats)
    for c in range(10):
        clock[0] += TC
        h(_state(c))
    clock[0] += 31 * TC  # the stall: state 10 was due 30 periods ago
    h(_state(10))
    clock[0] += TC / 8
    h(_state(40))
    assert core.cycles[-2:] == [10, 40] and not stats.dropped
    # but no further than the plant's clock: 45 would be 4 cycles ahead of it
    clock[0] += TC / 8
    h(_state(45))
    assert stats.dropped == {"cycle_jump": 1}
    clock[0] += TC
    h(_state(42))
    assert core.cycles[-1] == 42


def test_a_replying_handler_returns_the_command_a_sending_one_sends_and_keeps_q_d():
    """``reply=True`` (the in-process port): the usual cycle's command is the handler's
    return value, the same bytes a sending handler sends, cycle by cycle; a cycle off the
    usual path (a repeat, a fault) returns None and its command, if any, is sent; the q_d
    list holds each cycle's ``reference_position`` at its index, on both paths."""
    tc = 0.00025

    def core() -> Core:
        law = APACJointController(APACGains(horizon_s=3.0), "torque", tc, torque_constant=1.0)
        return Core("j", law, CosineReference(math.radians(40), 1.0), tc)

    class Sink:
        def __init__(self) -> None:
            self.sent: list[bytes] = []

        def send_command_payload(self, payload: bytes) -> None:
            self.sent.append(payload)

    sending, sink = core(), Sink()
    s = StateHandler(sending, sink, "torque", AgentStats(), timed=False, one_thread=True)
    replying, outbox = core(), Sink()
    q_d = [7.0, 0.0]
    r = StateHandler(replying, outbox, "torque", AgentStats(), timed=False, one_thread=True,
                     send=outbox.sent.append, reply=True, q_d=q_d, index=1)
    replies: list[bytes | None] = []
    q = 0.0
    for c in range(300):
        payload = state_payload(c, c * tc, q, 0.0, None, 1 if 100 <= c < 103 else 0,
                                c - 1 if c else None)
        s.handler(payload)
        replies.append(r.handler(payload))
        assert q_d == [7.0, replying.reference_position] and q_d[1] == \
            sending.reference_position
        if c % 50 == 7:  # a repeat: stale, nothing sent nor returned
            assert r.handler(payload) is None
        q += 1e-4
    returned = [x for x in replies if x is not None]
    assert len(returned) > 250 and len(outbox.sent) >= 3  # both paths taken
    by_cycle = iter(sink.sent)
    sent = outbox.sent.copy()
    merged = [x if x is not None else sent.pop(0) for x in replies]
    assert merged == list(by_cycle) and not sent
    with pytest.raises(ValueError, match="reply"):
        StateHandler(core(), sink, "torque", AgentStats(), reply=True)
