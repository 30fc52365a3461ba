"""The telemetry's topics, JSON schemas and units: ``/apac/joints`` (``apac.JointsCycle``,
each property with its unit) and the Foxglove-ready channels beside it (joint states, frame
transforms, the URDF, live gain changes)."""

from __future__ import annotations

import json
from typing import Any

TOPIC = "/apac/joints"
SCHEMA_NAME = "apac.JointsCycle"
JOINT_STATES_TOPIC = "/joint_states"
TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"
URDF_TOPIC = "/robot_description"
PARAMS_TOPIC = "/apac/params"
PARAMS_SCHEMA: dict[str, Any] = {"title": "apac.ParamChange", "type": "object", "properties": {
    "cycle": {"type": "integer", "unit": "1",
              "description": "applied before this cycle's command"},
    "joint": {"type": "string"}, "name": {"type": "string", "enum": ["K", "Lambda"]},
    "value": {"type": "number", "unit": "1/s (Lambda) or the law's K unit"}}}
"""``/apac/params``: a live gain change (``apac run --live``), logged with its cycle."""
METADATA_NAME = "apac.run"
TF_PERIOD_S = 0.01
"""``/tf`` is written at most every ``TF_PERIOD_S`` of simulated time (the 3D panel's frame
rate; every cycle would multiply the file's size)."""

UNITS = {"cycle": "1", "t": "s", "q": "rad", "qdot": "rad/s", "current": "A", "q_d": "rad",
         "error": "rad", "fault": "bits (contract.vocabulary.Fault)"}
"""Unit of each ``/apac/joints`` property (``command``: each joint's ``command_unit``)."""


def _schema(n: int, command_units: list[str] | None = None) -> bytes:
    def arr(name: str, item: str = "number") -> dict:
        d: dict[str, Any] = {"type": "array", "items": {"type": item}, "minItems": n,
                             "maxItems": n}
        if name == "command":
            if command_units is not None:
                d["unit"] = list(command_units)
                d["description"] = "command per joint [" + ", ".join(command_units) + "]"
        else:
            d["unit"] = UNITS[name]
            d["description"] = f"{name} per joint [{UNITS[name]}]"
        return d

    return json.dumps({
        "title": SCHEMA_NAME, "type": "object",
        "properties": {"cycle": {"type": "integer", "unit": "1"},
                       "t": {"type": "number", "unit": "s", "description": "time [s]"},
                       "joints": {"type": "array", "items": {"type": "string"}},
                       "q": arr("q"), "qdot": arr("qdot"), "current": arr("current"),
                       "q_d": arr("q_d"), "error": arr("error"), "command": arr("command"),
                       "fault": arr("fault", "integer")},
        "required": ["cycle", "t", "q", "qdot", "current", "q_d", "error", "command", "fault"],
    }).encode()


_TIME = {"type": "object", "title": "time", "properties": {
    "sec": {"type": "integer", "minimum": 0},
    "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}
JOINT_STATES_SCHEMA: dict[str, Any] = {  # foxglove.JointStates, JSON encoding
    "title": "foxglove.JointStates", "type": "object",
    "properties": {
        "timestamp": _TIME,
        "joints": {"type": "array", "items": {
            "title": "foxglove.JointState", "type": "object",
            "properties": {"name": {"type": "string"},
                           "position": {"type": "number", "unit": "rad (m: prismatic)"},
                           "velocity": {"type": "number", "unit": "rad/s (m/s: prismatic)"},
                           "acceleration": {"type": "number"},
                           "effort": {"type": "number",
                                      "unit": "N m (N: prismatic), h i the motor's"}},
            "required": ["name"]}}},
    "required": ["timestamp", "joints"]}
"""``/joint_states``: Foxglove's own ``foxglove.JointStates`` (a joint's ``name``,
``position``, ``velocity``, ``effort``; no ``acceleration`` written)."""
JOINT_STATE_SCHEMA = JOINT_STATES_SCHEMA  # the name it had
_VEC = {"title": "foxglove.Vector3", "type": "object",
        "properties": {a: {"type": "number"} for a in "xyz"}, "required": list("xyz")}
_QUAT = {"title": "foxglove.Quaternion", "type": "object",
         "properties": {a: {"type": "number"} for a in "xyzw"}, "required": list("xyzw")}
FRAME_TRANSFORMS_SCHEMA: dict[str, Any] = {  # foxglove.FrameTransforms, JSON encoding
    "title": "foxglove.FrameTransforms", "type": "object",
    "properties": {"transforms": {"type": "array", "items": {
        "title": "foxglove.FrameTransform", "type": "object",
        "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"},
                       "child_frame_id": {"type": "string"},
                       "translation": {**_VEC, "unit": "m"}, "rotation": _QUAT},
        "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation",
                     "rotation"]}}},
    "required": ["transforms"]}
"""``/tf`` and ``/tf_static``: each URDF joint's parent link -> child link transform."""
STRING_SCHEMA = {"title": "std_msgs/msg/String", "type": "object",
                 "properties": {"data": {"type": "string"}}}
LATCHED = {"latching": "1"}
"""The metadata of a channel written once for the whole file (``/tf_static``,
``/robot_description``): the MCAP ROS 1 profile's latched topic."""
LOG_TIMES = ("wall", "sim")
"""``[telemetry] log_time``: ``wall``, a message's log time is the run's start on the wall
clock plus its simulated time (a viewer shows the run's date); ``sim``, the simulated time
alone (from 0)."""


def joint_states(names: list[str], position: list[float], velocity: list[float],
                 effort: list[float], stamp: dict) -> dict:
    """A ``foxglove.JointStates`` message."""
    return {"timestamp": stamp, "joints": [
        {"name": n, "position": p, "velocity": v, "effort": e}
        for n, p, v, e in zip(names, position, velocity, effort)]}


def _stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}
