"""The 32-bit SYNC cycle counter of the CAN path, unwrapped to the run's full cycle count.

The plant sends ``Cycle = c mod 2^32`` in every SYNC; an agent keeps the full count by adding
:func:`bus.can.apac.codec.cycle_offset` (the signed distance modulo 2^32, in ``[-2^31, 2^31)``) of
each SYNC to the last one (``CanAgentPort._on_sync``). Checked here on the pure function
around 0, 2^31 and 2^32, and on live ports over python-can's ``virtual`` bus (one process, no
network): the states an agent delivers carry the full cycle across the 2^32 wrap, its
commands are accepted by the plant there, and SYNCs 2^31 cycles away are refused as stale or
future.
"""

from __future__ import annotations

import uuid

import can
import pytest

from apac.build import build_plant
from bus.can import settings as cs
from bus.can.apac import codec as cc
from bus.can.apac import port as ct
from bus.can.guard import REASON_CYCLE_JUMP
from contract.messages import CommandMsg, StateMsg

from .port_test import wait_until

M = 2**32
H = 2**31


@pytest.mark.parametrize("cycle,expected,offset", [
    (5, 5, 0),
    (6, 5, 1),
    (4, 5, -1),
    (0, M - 1, 1),                  # across the 2^32 wrap, forwards
    (M - 1, 0, -1),                 # and backwards
    (3, M - 2, 5),
    (H - 1, 0, H - 1),              # the largest forward distance
    (H, 0, -H),                     # 2^31 away: counted as behind (the range is [-2^31, 2^31))
    (H + 1, 0, -(H - 1)),
    (H, H - 1, 1),                  # across 2^31 itself: nothing special there
    (H - 1, H, -1),
    (0, H, -H),
    (7, 3 * M + 2, 5),              # the plant's unbounded counter: compared modulo 2^32
    ((3 * M + 2 + H - 1) % M, 3 * M + 2, H - 1),
    ((3 * M + 2 + H) % M, 3 * M + 2, -H),
])
def test_cycle_offset_is_the_signed_distance_modulo_2_32(cycle, expected, offset):
    assert cc.cycle_offset(cycle, expected) == offset
    assert expected + cc.cycle_offset(cycle, expected) == expected + offset
    assert (expected + offset) % M == cycle  # the unwrapped cycle is the one sent


def virtual_settings(cfg, channel: str) -> cs.CanSettings:
    return cs.with_overrides(cfg.transport.can, "virtual", channel, allow_overload=True)








@pytest.mark.timeout(60)
def test_agent_and_plant_keep_the_full_cycle_across_the_2_32_wrap(cfg, ports):
    """The plant publishes joint 1's states of cycles 2^32 - 3 .. 2^32 + 3 (SYNC carries
    2^32 - 3 .. 2^32 - 1, 0 .. 3); the agent delivers them with the full cycle (and
    ``t = c Tc``), answers each, and the plant takes every answer as the command of that
    full cycle."""
    channel = f"w{uuid.uuid4().hex[:10]}"
    settings = virtual_settings(cfg, channel)
    caps = [d.capabilities for d in build_plant(cfg).drives]
    plant = ports(ct.CanPlantPort(settings, cfg.joint_names, cfg.control_period_s, caps))
    agent = ports(ct.CanAgentPort(settings, cfg.joints[0].name, 0, cfg.control_period_s))
    plant.modes[:] = ["torque", "torque"]  # as announced by Agent_Ready
    states, commands = [], []

    def on_state(payload):
        st = StateMsg.decode(payload)
        states.append(st)
        agent.send_command(CommandMsg(st.cycle, "torque", 0.5))

    agent.on_state(on_state)
    plant.on_command(lambda k, p: commands.append((k, CommandMsg.decode(p).cycle)))
    cycles = list(range(M - 3, M + 4))
    Tc = cfg.control_period_s
    for c in cycles:
        plant.publish_state(0, StateMsg(c, c * Tc, 0.25, -0.5, 1.0, 0, c - 1))
        wait_until(lambda c=c: commands and commands[-1][1] == c, f"the command of cycle {c}")
    got = [s.cycle for s in states]
    assert got == cycles, f"agent cycles {got} != {cycles}"
    assert [s.t for s in states] == [c * Tc for c in cycles]
    assert [s.applied_cycle for s in states] == [c - 1 for c in cycles]  # age 0: unwrapped too
    assert commands == [(0, c) for c in cycles]
    assert agent.dropped == {} and plant.dropped == {}


@pytest.mark.timeout(60)
def test_agent_refuses_syncs_2_31_away_and_accepts_the_largest_allowed_gap(cfg, ports):
    """Driven by raw SYNC and Get_Encoder_Estimates frames: the agent starts at SYNC 2^32 - 2,
    crosses the wrap to full cycle C = 2^32 + 5, then gets SYNCs ``C + 2^31`` (distance -2^31:
    stale), ``C + 2^31 - 1`` (+2^31 - 1: beyond the allowed gap, future), ``C - 1`` (stale),
    ``C`` (duplicate); then, 665 periods later on the port's clock (an allowance of
    2 + 1.5 * 665 = 1000 cycles, ``bus.can.guard.CycleGate``), ``C + 1001`` (beyond it:
    ``cycle_jump``), ``C + 1000`` (accepted: the state that follows has that full cycle) and
    ``C + 1001 + 2^32 * 5`` (one ahead, modulo 2^32)."""
    channel = f"w{uuid.uuid4().hex[:10]}"
    agent = ports(ct.CanAgentPort(virtual_settings(cfg, channel), cfg.joints[0].name, 0,
                                  cfg.control_period_s))
    seen = []
    agent.on_state(lambda payload: seen.append(StateMsg.decode(payload)))
    clock = [0.0]
    agent.now = lambda: clock[0]
    bus = ports(can.Bus(interface="virtual", channel=channel))
    sent = 0

    def send(encoded):
        nonlocal sent
        arb, data = encoded
        bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False))
        sent += 1
        wait_until(lambda: agent.frames_accepted + sum(agent.dropped.values()) == sent,
                   f"frame {sent} handled by the agent")

    def sync_and_state(cycle):
        send(cc.encode_sync(cycle))
        send(cc.encode_encoder_estimates(1, 0.125, 0.0))
        return seen[-1].cycle

    assert [sync_and_state(c) for c in range(M - 2, M + 6)] == list(range(M - 2, M + 6))
    C = M + 5
    for far in (C + H, C + H - 1, C - 1, C):
        send(cc.encode_sync(far))
    assert dict(agent.dropped) == {cc.REASON_STALE_CYCLE: 2, REASON_CYCLE_JUMP: 1,
                                   ct.REASON_DUPLICATE: 1}, dict(agent.dropped)
    gap = 1000
    clock[0] += 665 * cfg.control_period_s
    send(cc.encode_sync(C + gap + 1))
    assert agent.dropped[REASON_CYCLE_JUMP] == 2
    assert sync_and_state(C + gap) == C + gap
    assert sync_and_state(C + gap + 1 + 5 * M) == C + gap + 1  # encode_sync sends it mod 2^32
    assert [s.t for s in seen[-2:]] == [(C + gap) * cfg.control_period_s,
                                        (C + gap + 1) * cfg.control_period_s]
    assert agent.frames_accepted == agent.frames_received - 5
