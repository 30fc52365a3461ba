"""The connection file of an outside agent: its document, its mode, its check on reading, and
the ACL rules of an outside joint (bus/zenoh/connection.py, bus/zenoh/secure.py)."""

from __future__ import annotations

import json
import os
import stat

import pytest

from .connection import (
    ConnectionFileError,
    connection_info,
    read_connection_file,
    write_connection_file,
)
from .secure import OBSERVER_USER, agent_user, direct_acl, external_rules, write_direct_configs

DRIVE = {"joint": "joint2", "kind": "torque", "has_current_servo": True,
         "torque_constant_known": True, "torque_constant": 1.0, "command_unit": "N m",
         "max_command": 50.0, "watchdog_s": 0.05, "current_bandwidth_hz": 2000.0}
REF = {"kind": "cosine", "amplitude_rad": 0.785, "frequency_hz": 1.0, "offset_rad": 0.0,
       "phase_rad": 0.0}


def _info(sec, clock="realtime"):
    return connection_info("arm", "joint2", 1, "tcp/127.0.0.1:7447",
                           sec.clients[agent_user("joint2")], sec.tokens["joint2"],
                           clock=clock, control_period_s=0.01, cycles=200,
                           deadline_fraction=0.8, start_timeout_s=60.0, drive=DRIVE,
                           reference=REF)


def test_the_document_holds_the_joints_credentials_token_keys_and_timing(tmp_path):
    sec = write_direct_configs("arm", ["joint1", "joint2"], tmp_path, "tcp/127.0.0.1:7447",
                               external=["joint2"])
    info = _info(sec)
    assert info["apac_connection"] == 1 and info["schema_version"] == 1
    assert info["user"] == "agent-joint2" and info["session_token"] == sec.tokens["joint2"]
    assert info["zenoh_config"]["transport"]["auth"]["usrpwd"]["password"] == info["password"]
    assert info["zenoh_config"]["mode"] == "client"
    assert info["zenoh_config"]["scouting"]["multicast"]["enabled"] is False
    assert info["keys"] == {
        "state": "apac/arm/joint2/state", "cmd": "apac/arm/joint2/cmd",
        "ready": "apac/arm/joint2/ready", "clear_fault": "apac/arm/joint2/clear_fault",
        "info": "apac/arm/joint2/info", "control": "apac/arm/control", "run": "apac/arm/run",
        "liveliness": "apac/arm/joint2/agent/<mode>"}
    assert info["deadline_s"] == pytest.approx(0.008)
    assert _info(sec, "lockstep")["deadline_s"] is None
    # nothing of another joint: not its password, not its token
    text = json.dumps(info)
    assert sec.tokens["joint1"] not in text and "agent-joint1" not in text
    other = sec.clients[agent_user("joint1")]["transport"]["auth"]["usrpwd"]["password"]
    assert other not in text


def test_written_with_mode_0600_and_read_back(tmp_path):
    sec = write_direct_configs("arm", ["joint1", "joint2"], tmp_path / "s", "tcp/127.0.0.1:1")
    p = write_connection_file(tmp_path / "c.json", _info(sec))
    assert stat.S_IMODE(os.stat(p).st_mode) == 0o600
    assert read_connection_file(p) == json.loads(json.dumps(_info(sec)))


def test_reading_a_bad_file_is_one_line_naming_what_is_wrong(tmp_path):
    p = tmp_path / "c.json"
    with pytest.raises(ConnectionFileError, match="cannot be read"):
        read_connection_file(p)
    p.write_text(json.dumps({"apac_connection": 1, "robot": "arm"}))
    with pytest.raises(ConnectionFileError, match="missing schema_version, joint"):
        read_connection_file(p)
    sec = write_direct_configs("arm", ["joint1", "joint2"], tmp_path / "s", "tcp/127.0.0.1:1")
    p.write_text(json.dumps(dict(_info(sec), apac_connection=2)))
    with pytest.raises(ConnectionFileError, match="apac_connection = 2, allowed 1"):
        read_connection_file(p)


def test_the_client_config_of_another_joint_or_a_bad_token_is_refused(tmp_path):
    sec = write_direct_configs("arm", ["joint1", "joint2"], tmp_path, "tcp/127.0.0.1:1")
    with pytest.raises(ConnectionFileError, match="expected 'agent-joint2'"):
        connection_info("arm", "joint2", 1, "tcp/127.0.0.1:1", sec.clients["agent-joint1"],
                        sec.tokens["joint2"], clock="lockstep", control_period_s=0.01,
                        cycles=1, deadline_fraction=0.8, start_timeout_s=1.0, drive=DRIVE,
                        reference=REF)
    with pytest.raises(ConnectionFileError, match="32 lowercase hex"):
        connection_info("arm", "joint2", 1, "tcp/127.0.0.1:1", sec.clients["agent-joint2"],
                        "xyz", clock="lockstep", control_period_s=0.01, cycles=1,
                        deadline_fraction=0.8, start_timeout_s=1.0, drive=DRIVE,
                        reference=REF)


def _rules_of(acl, user):
    ids = next(p["rules"] for p in acl["policies"] if p["id"] == user)
    return [r for r in acl["rules"] if r["id"] in ids]


def test_the_outside_joint_may_reach_other_inputs_only_to_be_counted():
    acl = external_rules(direct_acl("arm", ["joint1", "joint2"]), "arm", ["joint1", "joint2"],
                         ["joint2"], observer=True)
    mine = _rules_of(acl, "agent-joint2")
    puts = {k for r in mine if r["messages"] == ["put"] and r["flows"] == ["ingress"]
            for k in r["key_exprs"]}
    assert puts == {f"apac/arm/{j}/{k}" for j in ("joint1", "joint2")
                    for k in ("cmd", "ready", "clear_fault")}
    subscribes = {k for r in mine if r["messages"] == ["declare_subscriber"]
                  and r["flows"] == ["ingress"] for k in r["key_exprs"]}
    assert not any("joint1" in k for k in subscribes)  # never joint 1's state or param
    queries = {k for r in mine if r["messages"] == ["query"] for k in r["key_exprs"]}
    assert queries == {"apac/arm/joint2/info", "apac/arm/run"}
    # joint 1's agent keeps its own joint only
    assert not any("joint2" in k for r in _rules_of(acl, "agent-joint1")
                   for k in r["key_exprs"])
    # the observer only listens
    seen = _rules_of(acl, OBSERVER_USER)
    assert {m for r in seen for m in r["messages"]} == {"declare_subscriber", "put"}
    assert all(r["flows"] == ["egress"] for r in seen if r["messages"] == ["put"])
    assert "apac/arm/joint1/state" not in {k for r in seen for k in r["key_exprs"]}


def test_an_observer_needs_an_outside_joint(tmp_path):
    sec = write_direct_configs("arm", ["joint1"], tmp_path, "tcp/127.0.0.1:1", observer=True)
    assert OBSERVER_USER not in sec.clients
    assert "observer" not in (tmp_path / "credentials.txt").read_text()
