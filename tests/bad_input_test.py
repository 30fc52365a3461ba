"""Property-based: malformed messages reaching the plant's and the agent's hot-path handlers
are counted and dropped, never applied, never raise (10,000 cases; 1,000 in the unit run,
``-m "not system"``: conftest.py). Each drawn case goes to both handlers: a new command
collector of the plant gets the events, a new agent state handler gets their payloads
(drawing a case is most of a case's time: one draw serves both properties).

A fifth of the cases are drawn by Hypothesis (which steers to edges and shrinks what fails);
the rest from the same kinds of payload by a seeded generator (:func:`_seeded_events`),
about 0.7 ms a case against Hypothesis's 4 ms."""

from __future__ import annotations

import math
import os
from collections import Counter
from pathlib import Path

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from apac.build import build_agent_core, build_drives, build_plant
from apac.config import load_config
from contract.messages import CommandMsg, DriveCapabilities, StateMsg
from contract.ports import AgentPortBase
from joint_agent.agent import AgentStats, StateHandler
from plant_sim.server import BusStats, CommandCollector

CFG = load_config(Path(__file__).resolve().parents[1] / "configs" / "two_link.toml")
# 10,000 cases, or what the run sets (conftest.py: the unit run)
CASES = int(os.environ.get("APAC_FUZZ_EXAMPLES", "10000"))
DRAWN = max(1, CASES // 5)  # by Hypothesis; the rest seeded
SETTINGS = settings(max_examples=DRAWN,
                    deadline=None, database=None,
                    suppress_health_check=list(HealthCheck))

scalars = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
                    st.binary(max_size=8))
KEYS = ["v", "cycle", "mode", "value", "t", "q", "qdot", "current", "fault", "extra"]
MODES = ["torque", "current", "voltage", "speed"]  # the schema's, and one it does not have
maps = st.dictionaries(st.sampled_from(KEYS), st.one_of(
    scalars, st.sampled_from(MODES),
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


def _plant_collector_applies_only_valid_commands(events) -> int:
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
    # a command the drive refused (counted) still takes its joint's slot of the cycle (got)
    refused = stats.dropped["refused_by_drive"] + stats.dropped["drive_faulted"]
    applied = sum(col.got) - refused
    assert applied + sum(stats.dropped.values()) == len(events)
    return applied


def _agent_handler_acts_only_on_valid_states(events) -> int:
    core = build_agent_core(CFG, CFG.joints[0], "apac", CAPS)
    port, stats = _Port(), AgentStats(dropped=Counter())
    handler = StateHandler(core, port, "torque", stats)
    for payload in events:
        handler(payload)
    assert handler.error is None
    assert all(math.isfinite(m.value) for m in port.sent)
    assert len(port.sent) + sum(stats.dropped.values()) == len(events)
    return len(port.sent)


@pytest.mark.fuzz
@SETTINGS
@given(st.lists(st.tuples(st.integers(0, 1), payloads), min_size=1, max_size=4))
def test_plant_and_agent_handlers_act_only_on_valid_messages(events):
    """The plant's collector: every drive's command finite and in a mode a torque drive
    takes, every event applied or counted as dropped. The agent's handler (the same payloads,
    as states): no error, every command it sends finite, every state answered or dropped."""
    _plant_collector_applies_only_valid_commands(events)
    _agent_handler_acts_only_on_valid_states([payload for _, payload in events])


# what the seeded generator draws a map's values from (the strategies above, with their edges)
_EDGE_INTS = [0, 1, 2, 3, 4, -1, 2**31, 2**32, 2**53, 2**63 - 1, -2**63, 2**64 - 1]
_EDGE_FLOATS = [0.0, -0.0, 1.0, -1.0, 1e308, -1e308, 5e-324, math.inf, -math.inf, math.nan]


def _seeded_value(rng):
    kind = rng.integers(9)
    if kind == 0:
        return None
    if kind == 1:
        return bool(rng.integers(2))
    if kind == 2:
        return _EDGE_INTS[rng.integers(len(_EDGE_INTS))]
    if kind == 3:
        return int(rng.integers(-2**63, 2**63 - 1, dtype=np.int64))
    if kind == 4:
        return _EDGE_FLOATS[rng.integers(len(_EDGE_FLOATS))]
    if kind == 5:
        return float(rng.normal() * 10.0 ** rng.integers(-3, 4))
    if kind == 6:
        return "".join(chr(c) for c in rng.integers(32, 0x2FF, rng.integers(9)))
    if kind == 7:
        return rng.bytes(int(rng.integers(9)))
    return MODES[rng.integers(4)] if rng.integers(2) else int(rng.integers(4))


def _valid_map(rng) -> dict:
    """A command of cycle 3 or a state of it (what the handlers act on), as a map."""
    if rng.integers(2):
        return msgpack.unpackb(CommandMsg(3, MODES[rng.integers(2)], float(rng.normal())).encode())
    return msgpack.unpackb(StateMsg(3, 3 * CFG.control_period_s, float(rng.normal()),
                                    float(rng.normal()), 0.0, 0, 2).encode())


def _seeded_payload(rng) -> bytes:
    """Random bytes (up to 64); a msgpack map of up to 8 of the schema's keys and others; or a
    valid command or state, as it is, with a field changed, added or taken out, or cut short."""
    kind = rng.integers(3)
    if kind == 0:
        return rng.bytes(int(rng.integers(65)))
    if kind == 1:
        keys = rng.choice(KEYS, size=int(rng.integers(9)))
        return msgpack.packb({str(k): _seeded_value(rng) for k in keys})
    valid = _valid_map(rng)
    change = rng.integers(5)
    if change == 1:
        valid[list(valid)[rng.integers(len(valid))]] = _seeded_value(rng)
    elif change == 2:
        valid[str(KEYS[rng.integers(len(KEYS))])] = _seeded_value(rng)
    elif change == 3:
        del valid[list(valid)[rng.integers(len(valid))]]
    payload = msgpack.packb(valid)
    return payload[:rng.integers(len(payload))] if change == 4 else payload


def _seeded_events(rng) -> list[tuple[int, bytes]]:
    return [(int(rng.integers(2)), _seeded_payload(rng)) for _ in range(rng.integers(1, 5))]


@pytest.mark.fuzz
def test_the_handlers_act_only_on_valid_messages_over_seeded_cases():
    """The same two properties over the rest of the cases, from a fixed seed (reproducible:
    a failing case is named by its index). The cases reach both handlers' valid paths too: a
    command applied, a state answered."""
    rng = np.random.default_rng(2026)
    applied = answered = 0
    for case in range(CASES - DRAWN):
        events = _seeded_events(rng)
        try:
            applied += _plant_collector_applies_only_valid_commands(events)
            answered += _agent_handler_acts_only_on_valid_states([p for _, p in events])
        except AssertionError as exc:
            raise AssertionError(f"seeded case {case}: {events!r}: {exc}") from None
    assert applied > 0 and answered > 0, (applied, answered)
