"""The MCAP of a run, opened with the ``mcap`` reader: the metadata record, the units in the
schema, and the Foxglove-ready channels (joint states, frame transforms from forward
kinematics, the URDF), beside the unchanged ``/apac/joints`` channel."""

from __future__ import annotations

import json
import math
import tomllib

import numpy as np
import pytest
from mcap.reader import make_reader

from apac.config import load_config
from apac.runtime.inproc import run_inproc
from apac.telemetry import read_mcap_cycles
from tests.conftest import CONFIGS


@pytest.fixture(scope="module")
def two_link_mcap(tmp_path_factory):
    out = tmp_path_factory.mktemp("mcap")
    cfg = load_config(CONFIGS / "two_link.toml", duration_s=0.05)
    run_inproc(cfg, "apac", out, progress=False, warn=lambda _: None)
    with open(out / "telemetry.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = list(reader.iter_attachments())
        messages: dict[str, list] = {}
        schemas = {}
        for schema, channel, message in reader.iter_messages():
            messages.setdefault(channel.topic, []).append(json.loads(message.data))
            schemas[channel.topic] = schema
    return {"out": out, "cfg": cfg, "summary": summary, "metadata": metadata,
            "attachments": attachments, "messages": messages, "schemas": schemas}


def test_metadata_holds_the_config_versions_commit_and_seed(two_link_mcap):
    meta = two_link_mcap["metadata"]["apac.run"]
    assert meta["robot"] == "two_link" and json.loads(meta["joints"]) == ["joint1", "joint2"]
    assert tomllib.loads(meta["config_toml"])["controller"]["K"] == 100.0
    loaded = json.loads(meta["config_loaded"])
    assert loaded["duration_s"] == 0.05 and loaded["joints"][0]["apac"]["K"] == 100.0
    versions = json.loads(meta["versions"])
    assert {"apac-bus", "python", "pin", "eclipse-zenoh", "mcap"} <= set(versions)
    assert meta["git_commit"] == "unknown" or len(meta["git_commit"].split("-")[0]) == 40
    assert meta["seed"] == "1" and json.loads(meta["modes"]) == ["torque", "torque"]


def test_the_joints_schema_states_units(two_link_mcap):
    schema = json.loads(two_link_mcap["schemas"]["/apac/joints"].data)
    props = schema["properties"]
    assert (props["q"]["unit"], props["qdot"]["unit"], props["current"]["unit"]) \
        == ("rad", "rad/s", "A")
    assert props["command"]["unit"] == ["N m", "N m"] and props["t"]["unit"] == "s"


def test_foxglove_channels_joint_states_transforms_and_urdf(two_link_mcap):
    m, schemas, cfg = two_link_mcap["messages"], two_link_mcap["schemas"], two_link_mcap["cfg"]
    assert schemas["/tf"].name == "foxglove.FrameTransforms"
    assert schemas["/joint_states"].name == "sensor_msgs/msg/JointState"
    assert schemas["/robot_description"].name == "std_msgs/msg/String"
    cycles = read_mcap_cycles(two_link_mcap["out"] / "telemetry.mcap")
    assert len(cycles) == cfg.cycles == len(m["/joint_states"]) == len(m["/apac/joints"])
    js = m["/joint_states"][-1]
    last = cycles[-1]
    assert js["name"] == ["joint1", "joint2"]
    assert js["position"] == last["q"] and js["velocity"] == last["qdot"]
    h = [j.actuator.joint_torque_constant for j in cfg.joints]
    assert js["effort"] == pytest.approx([h[k] * last["current"][k] for k in range(2)])
    # /tf every 10 ms: the link poses of the planar arm, l = 0.75 m, axes along +z
    every = round(0.01 / cfg.control_period_s)
    assert len(m["/tf"]) == math.ceil(cfg.cycles / every)
    tf = m["/tf"][-1]
    c = cycles[(len(m["/tf"]) - 1) * every]
    assert tf["transforms"][0]["timestamp"]["nsec"] == round(c["t"] * 1e9)
    poses = {x["child_frame_id"]: x for x in tf["transforms"]}
    assert set(poses) == {"link1", "link2"}
    assert {x["parent_frame_id"] for x in tf["transforms"]} == {"base"}
    q1, q2 = c["q"]
    p2 = poses["link2"]["translation"]
    assert (p2["x"], p2["y"], p2["z"]) == pytest.approx((0.75 * math.cos(q1),
                                                         0.75 * math.sin(q1), 0.0), abs=1e-12)
    r = poses["link2"]["rotation"]  # a rotation of q1 + q2 about z
    assert (r["z"], r["w"]) == pytest.approx((math.sin((q1 + q2) / 2),
                                              math.cos((q1 + q2) / 2)), abs=1e-12)
    assert np.hypot(r["x"], r["y"]) < 1e-12
    urdf = (CONFIGS / "two_link.urdf").read_text()
    assert m["/robot_description"] == [{"data": urdf}]
    (att,) = two_link_mcap["attachments"]
    assert att.name == "two_link.urdf" and att.media_type == "application/xml"
    assert att.data.decode() == urdf

