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


def assert_joint_states_are_the_cycle(js, last, cfg):
    """A ``/joint_states`` message: the joints' names, q and q' of the cycle, and their
    effort h i (the torque constant times the current)."""
    assert [j["name"] for j in js["joints"]] == ["joint1", "joint2"]
    assert [j["position"] for j in js["joints"]] == last["q"]
    assert [j["velocity"] for j in js["joints"]] == last["qdot"]
    h = [j.actuator.joint_torque_constant for j in cfg.joints]
    assert [j["effort"] for j in js["joints"]] \
        == pytest.approx([h[k] * last["current"][k] for k in range(2)])


def assert_tf_is_the_two_link_tree(two_link_mcap, cycles):
    """``/tf`` every 10 ms: the URDF's tree, base -> link1 -> link2 (l = 0.75 m, axes along
    +z), stamped with the cycle's log time."""
    m, cfg = two_link_mcap["messages"], two_link_mcap["cfg"]
    every = round(0.01 / cfg.control_period_s)
    assert len(m["/tf"]) == math.ceil(cfg.cycles / every)
    tf = m["/tf"][-1]
    c = cycles[(len(m["/tf"]) - 1) * every]
    t0 = int(two_link_mcap["metadata"]["apac.run"]["log_time_offset_ns"])
    stamp = tf["transforms"][0]["timestamp"]
    assert stamp["sec"] * 10**9 + stamp["nsec"] == t0 + round(c["t"] * 1e9)
    assert [(x["parent_frame_id"], x["child_frame_id"]) for x in tf["transforms"]] \
        == [("base", "link1"), ("link1", "link2")]
    q1, q2 = c["q"]
    for x, (dx, angle) in zip(tf["transforms"], ((0.0, q1), (0.75, q2))):
        p, r = x["translation"], x["rotation"]  # the joint's origin, its rotation about z
        assert (p["x"], p["y"], p["z"]) == pytest.approx((dx, 0.0, 0.0), abs=1e-12)
        assert (r["z"], r["w"]) == pytest.approx((math.sin(angle / 2), math.cos(angle / 2)),
                                                 abs=1e-12)
        assert np.hypot(r["x"], r["y"]) < 1e-12


def test_foxglove_channels_joint_states_transforms_and_urdf(two_link_mcap):
    m, schemas, cfg = two_link_mcap["messages"], two_link_mcap["schemas"], two_link_mcap["cfg"]
    assert schemas["/tf"].name == "foxglove.FrameTransforms"
    assert schemas["/joint_states"].name == "foxglove.JointStates"
    assert schemas["/robot_description"].name == "std_msgs/msg/String"
    assert "/tf_static" not in m  # the two-link arm has no fixed joint
    cycles = read_mcap_cycles(two_link_mcap["out"] / "telemetry.mcap")
    assert len(cycles) == cfg.cycles == len(m["/joint_states"]) == len(m["/apac/joints"])
    assert_joint_states_are_the_cycle(m["/joint_states"][-1], cycles[-1], cfg)
    assert_tf_is_the_two_link_tree(two_link_mcap, cycles)
    urdf = (CONFIGS / "two_link.urdf").read_text()
    assert m["/robot_description"] == [{"data": urdf}]
    (att,) = two_link_mcap["attachments"]
    assert att.name == "two_link.urdf" and att.media_type == "application/xml"
    assert att.data.decode() == urdf


def test_log_times_are_the_runs_wall_clock_and_simulated_time_stays(two_link_mcap):
    """A message's log time is the run's start on the wall clock plus its simulated time (a
    viewer opens the file at the run's date); the simulated time is in ``t``."""
    import time

    meta = two_link_mcap["metadata"]["apac.run"]
    t0 = int(meta["log_time_offset_ns"])
    assert meta["log_time"] == "wall" and abs(time.time_ns() - t0) < 600 * 10**9
    stats = two_link_mcap["summary"].statistics
    assert stats.message_start_time == t0
    cycles = two_link_mcap["messages"]["/apac/joints"]
    assert stats.message_end_time == t0 + round(cycles[-1]["t"] * 1e9)
    assert cycles[0]["t"] == 0.0


def test_compressed_chunks_read_by_the_mcap_reader_with_crcs(two_link_mcap):
    """zstd chunks, the spec's way: the ``mcap`` reader checks every chunk's CRC of its
    uncompressed records."""
    path = two_link_mcap["out"] / "telemetry.mcap"
    summary = two_link_mcap["summary"]
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    assert all(c.compressed_size < c.uncompressed_size for c in summary.chunk_indexes)
    with open(path, "rb") as f:
        n = sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages())
    assert n == summary.statistics.message_count


@pytest.mark.parametrize("urdf", ["two_link.urdf", "biped6.urdf", "arm3.urdf"])
def test_tf_is_the_urdfs_tree(urdf):
    """``/tf`` and ``/tf_static`` hold one transform per URDF joint, its parent link ->
    child link (the fixed joints on ``/tf_static``), and composing them gives Pinocchio's
    pose of every link."""
    import xml.etree.ElementTree as ET

    import pinocchio as pin

    from apac.telemetry import Kinematics

    root = ET.parse(CONFIGS / urdf).getroot()
    joints = [(j.get("type"), j.find("parent").get("link"), j.find("child").get("link"))
              for j in root.iter("joint")]
    k = Kinematics(CONFIGS / urdf)
    q = np.linspace(0.1, 0.7, k.model.nq)
    moving, static = k.moving_transforms(q, 5), k.static_transforms(0)
    pairs = {(x["parent_frame_id"], x["child_frame_id"]) for x in moving}
    fixed = {(x["parent_frame_id"], x["child_frame_id"]) for x in static}
    assert pairs == {(p, c) for t, p, c in joints if t != "fixed"}
    assert fixed == {(p, c) for t, p, c in joints if t == "fixed"}
    poses = {k.root: pin.SE3.Identity()}
    edges = moving + static
    while len(poses) <= len(edges):
        for x in edges:
            if x["parent_frame_id"] in poses and x["child_frame_id"] not in poses:
                t, r = x["translation"], x["rotation"]
                m = pin.SE3(pin.Quaternion(r["w"], r["x"], r["y"], r["z"]).matrix(),
                            np.array([t["x"], t["y"], t["z"]]))
                poses[x["child_frame_id"]] = poses[x["parent_frame_id"]] * m
    data = k.model.createData()
    pin.framesForwardKinematics(k.model, data, q)
    for name, pose in poses.items():
        want = data.oMf[k.model.getFrameId(name, pin.FrameType.BODY)]
        assert np.allclose(pose.homogeneous, want.homogeneous, atol=1e-12), name


def test_biped_fixed_joints_are_written_once_latched(tmp_path):
    cfg = load_config(CONFIGS / "biped6.toml", duration_s=0.02)
    run_inproc(cfg, "apac", tmp_path, progress=False, warn=lambda _: None)
    with open(tmp_path / "telemetry.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        channels = {c.topic: c for c in reader.get_summary().channels.values()}
        static = [json.loads(m.data) for _s, _c, m in reader.iter_messages(
            topics=["/tf_static"])]
    assert channels["/tf_static"].metadata == {"latching": "1"}
    assert len(static) == 1
    assert {x["child_frame_id"] for x in static[0]["transforms"]} \
        == {"stance_heel", "stance_toe", "head", "swing_heel", "swing_toe"}


@pytest.mark.system  # starts apac run (over Zenoh: the plant and agent processes)
@pytest.mark.timeout(180)
@pytest.mark.parametrize("transport", ["inproc", "zenoh"])
def test_log_time_sim_on_the_command_line(tmp_path, transport):
    """``apac run --log-time sim``: zero-based log times, in process and from the plant
    process of a Zenoh run; the simulated time is the same either way."""
    import subprocess

    from tests.conftest import ROOT, apac_cmd

    out = tmp_path / "run"
    p = subprocess.run(apac_cmd("run", CONFIGS / "two_link.toml", "--transport", transport,
                                "--duration", "0.05", "--log-time", "sim", "--out", out,
                                "--no-plots", "--no-progress"),
                       capture_output=True, text=True, timeout=150, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    with open(out / "telemetry.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        stats = reader.get_summary().statistics
        meta = {m.name: m.metadata for m in reader.iter_metadata()}["apac.run"]
    assert (meta["log_time"], meta["log_time_offset_ns"]) == ("sim", "0")
    assert stats.message_start_time == 0
    assert stats.message_end_time == round(read_mcap_cycles(out / "telemetry.mcap")[-1]["t"]
                                           * 1e9)


def test_log_time_out_of_its_choices_is_one_line(tmp_path):
    from apac.config import ConfigError
    from tests.conftest import config_variant

    bad = config_variant(tmp_path, "two_link.toml", append='\n[telemetry]\nlog_time = "utc"\n')
    with pytest.raises(ConfigError, match="telemetry.log_time") as err:
        load_config(bad)
    assert "\n" not in str(err.value)
