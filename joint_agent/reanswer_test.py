"""A lockstep agent paused while the plant waits for its command: after the pause it may
answer its last cycle once more (``agent._reannounce``, the plant's re-sent state), and that
answer is the same command, bytes for bytes, with the law stepped once: the run after the
pause is the clean run to the bit."""

from __future__ import annotations

import math
from collections import Counter

import pytest

from contract.messages import state_payload
from joint_agent import agent as agent_module
from joint_agent.agent import AgentStats, StateHandler
from joint_agent.core import JointAgentCore
from joint_agent.law import APACGains, APACJointController
from joint_agent.trajectory import CosineReference

TC = 0.00025
CYCLES = 400
PAUSED_AT = 200  # the cycle whose state the plant sends again


class _Port:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def send_command_payload(self, payload: bytes) -> None:
        self.sent.append(payload)

    def send_command(self, msg) -> None:
        self.sent.append(msg.encode())


def _states() -> list[bytes]:
    """An open loop: the measured joint lags its reference a little (the same in every run)."""
    out = []
    for c in range(CYCLES):
        t = c * TC
        q = math.radians(40) * (1 - math.cos(t - 0.01)) + 1e-4 * math.sin(37 * t)
        out.append(state_payload(c, t, q, math.radians(40) * math.sin(t), 0.0, 0,
                                 c - 1 if c else None))
    return out


def _run(monkeypatch, hot: bool, pause: str | None) -> tuple[list[bytes], dict, AgentStats]:
    now = [100.0]
    monkeypatch.setattr(agent_module.time, "monotonic", lambda: now[0])
    law = APACJointController(APACGains(horizon_s=3.0), "torque", TC, torque_constant=1.0)
    core = JointAgentCore("j", law, CosineReference(math.radians(40), 1.0), TC)
    core.enable_recovery(0.5)  # as every agent process: _reannounce is on
    port, stats = _Port(), AgentStats(dropped=Counter())
    h = StateHandler(core, port, "torque", stats, hot=hot, timed=False)
    if hot and h._hot is None:
        pytest.skip("no compiled law here")
    states = _states()
    for c, payload in enumerate(states):
        if c == PAUSED_AT and pause == "before":  # paused before it handled the state
            now[0] += 1.5
            agent_module._reannounce(h, 0.0)
        now[0] += TC
        h(payload)
        if c == PAUSED_AT and pause == "after":  # paused after the command was put, before
            now[0] += 1.5  # the bus carried it: the plant waits and sends the state again
            agent_module._reannounce(h, 0.0)
        if c == PAUSED_AT and pause is not None:
            for _ in range(3):  # the copies the plant sent while it waited
                h(payload)
    return port.sent, core.controller.export_state(), stats


@pytest.mark.parametrize("hot", [True, False])
@pytest.mark.parametrize("pause", ["before", "after"])
def test_a_paused_agent_answers_its_last_cycle_again_without_stepping_twice(monkeypatch, hot,
                                                                           pause):
    clean, clean_state, _ = _run(monkeypatch, hot, None)
    sent, state, stats = _run(monkeypatch, hot, pause)
    assert stats.reannounced == 1
    if pause == "after":  # the last command once more, the same bytes; the copies after it
        assert sent[PAUSED_AT + 1] == sent[PAUSED_AT]  # are stale
        del sent[PAUSED_AT + 1]
    assert sent == clean  # every command the clean run's, to the bit
    assert state == clean_state  # and the adaptive state
