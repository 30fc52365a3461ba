"""The live parameters' names and the replay schedule (apac.live; no server needed)."""

from __future__ import annotations

import json

import pytest

from apac.live import LiveError, load_param_schedule, parse_param_name

JOINTS = ["joint1", "joint2"]


def test_param_names_are_joint_slash_gain():
    assert parse_param_name("joint2/Lambda", JOINTS) == (1, "Lambda")
    assert parse_param_name("joint1/K", JOINTS) == (0, "K")
    for bad in ("joint3/K", "joint1/rho", "K", "joint1/", "/K"):
        assert parse_param_name(bad, JOINTS) is None


def test_schedule_groups_changes_by_cycle_in_order(tmp_path):
    p = tmp_path / "metrics.json"
    p.write_text(json.dumps({"param_changes": [
        {"cycle": 10, "joint": "joint1", "name": "K", "value": 200.0},
        {"cycle": 10, "joint": "joint2", "name": "Lambda", "value": 50},
        {"cycle": 99, "joint": "joint1", "name": "K", "value": 150.0}]}))
    assert load_param_schedule(p, JOINTS, 100) == {
        10: [(0, "K", 200.0), (1, "Lambda", 50.0)], 99: [(0, "K", 150.0)]}
    assert load_param_schedule(p, JOINTS, 100)[10][1][2].__class__ is float


@pytest.mark.parametrize("entry", [
    {"cycle": 100, "joint": "joint1", "name": "K", "value": 1.0},  # past the run
    {"cycle": -1, "joint": "joint1", "name": "K", "value": 1.0},
    {"cycle": 1, "joint": "joint9", "name": "K", "value": 1.0},
    {"cycle": 1, "joint": "joint1", "name": "rho", "value": 1.0},
    {"cycle": 1, "joint": "joint1", "name": "K", "value": 0.0},
    {"cycle": 1, "joint": "joint1", "name": "K", "value": float("nan")},
    {"cycle": 1.5, "joint": "joint1", "name": "K", "value": 1.0},
    {"cycle": 1, "joint": "joint1", "name": "K"},
])
def test_a_bad_schedule_entry_is_one_line(tmp_path, entry):
    p = tmp_path / "m.json"
    p.write_text(json.dumps([entry]))
    with pytest.raises(LiveError) as e:
        load_param_schedule(p, JOINTS, 100)
    assert "param_changes[0]" in str(e.value) and "\n" not in str(e.value)


def test_an_unreadable_schedule_is_one_line(tmp_path):
    with pytest.raises(LiveError, match="cannot read it as JSON"):
        load_param_schedule(tmp_path / "missing.json", JOINTS, 100)
