"""Property-based: malformed messages reaching the plant's and the agent's hot-path handlers
are counted and dropped, never applied, never raise (10,000 cases; 1,000 in the unit run,
``-m "not system"``: conftest.py). Each drawn case goes to both handlers: a new command
collector of the plant gets the events, a new agent state handler gets their payloads
(drawing a case is most of a case's time: one draw serves both properties)."""

from __future__ import annotations

import math
import os
from collections import Counter
from pathlib import Path

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from apac.build import build_agent_core, build_drives, build_plant
from apac.config import load_config
from contract.messages import DriveCapabilities
from contract.ports import AgentPortBase
from joint_agent.agent import AgentStats, StateHandler
from plant_sim.server import BusStats, CommandCollector

CFG = load_config(Path(__file__).resolve().parents[1] / "configs" / "two_link.toml")
# 10,000 cases, or what the run sets (conftest.py: the unit run)
SETTINGS = settings(max_examples=int(os.environ.get("APAC_FUZZ_EXAMPLES", "10000")),
                    deadline=None, database=None,
                    suppress_health_check=list(HealthCheck))

scalars = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
                    st.binary(max_size=8))
KEYS = ["v", "cycle", "mode", "value", "t", "q", "qdot", "current", "fault", "extra"]
maps = st.dictionaries(st.sampled_from(KEYS), st.one_of(
    scalars, st.sampled_from(["torque", "current", "voltage", "speed"]),
    st.sampled_from([0, 1, 2, 3])), max_size=8)
payloads = st.one_of(st.binary(max_size=64), maps.map(msgpack.packb))

# one plant (its model takes milliseconds to build), with new drives for every case (built as
# the plant's were): the collector changes nothing of the plant but its drives
PLANT = build_plant(CFG)
# what joint1's drive advertises (the agent's mode is chosen from it)
CAPS = DriveCapabilities(joint="joint1", kind="torque", has_current_servo=True,
                         torque_constant_known=True, torque_constant=1.0,
                         command_unit="N m", max_command=1e6, watchdog_s=0.05,
                         current_bandwidth_hz=2000.0)


class _Port(AgentPortBase):
    """A stand-in agent port: the commands sent, decoded (the port default's path)."""

    def __init__(self):
        self.sent = []
        self.dropped = Counter()

    def send_command(self, msg):
        self.sent.append(msg)


def _plant_collector_applies_only_valid_commands(events) -> None:
    plant = PLANT
    plant.drives[:] = build_drives(CFG)
    stats = BusStats()
    col = CommandCollector(plant, stats, 2)
    col.open(3, [True, True])
    for k, payload in events:
        col(k, payload)
    for d in plant.drives:
        assert math.isfinite(d.command_value)
        assert d.command_mode in (None, "torque", "current")  # what a torque drive accepts
    applied = sum(col.got)
    assert applied + sum(stats.dropped.values()) == len(events)


def _agent_handler_acts_only_on_valid_states(events) -> None:
    core = build_agent_core(CFG, CFG.joints[0], "apac", CAPS)
    port, stats = _Port(), AgentStats(dropped=Counter())
    handler = StateHandler(core, port, "torque", stats)
    for payload in events:
        handler(payload)
    assert handler.error is None
    assert all(math.isfinite(m.value) for m in port.sent)
    assert len(port.sent) + sum(stats.dropped.values()) == len(events)


@pytest.mark.fuzz
@SETTINGS
@given(st.lists(st.tuples(st.integers(0, 1), payloads), min_size=1, max_size=4))
def test_plant_and_agent_handlers_act_only_on_valid_messages(events):
    """The plant's collector: every drive's command finite and in a mode a torque drive
    takes, every event applied or counted as dropped. The agent's handler (the same payloads,
    as states): no error, every command it sends finite, every state answered or dropped."""
    _plant_collector_applies_only_valid_commands(events)
    _agent_handler_acts_only_on_valid_states([payload for _, payload in events])
