"""The Foxglove channels' schemas are Foxglove's own: the same fields as foxglove-sdk's
``JointStates``, ``FrameTransforms`` and ``FrameTransform`` (read from the SDK's own schema
descriptors), and every message of a run is valid against them (``jsonschema``) and is taken
by the SDK's own message types."""

from __future__ import annotations

import json

import pytest

from apac.config import load_config
from apac.runtime.inproc import run_inproc
from apac.telemetry import FRAME_TRANSFORMS_SCHEMA, JOINT_STATES_SCHEMA
from tests.conftest import CONFIGS

foxglove = pytest.importorskip("foxglove")
jsonschema = pytest.importorskip("jsonschema")


def _fields(buf: bytes) -> list[tuple[int, int, object]]:
    """A protobuf message's ``(field number, wire type, value)``: varints as int,
    length-delimited as bytes (enough for a ``FileDescriptorSet``)."""
    out, k = [], 0
    while k < len(buf):
        key, k = _varint(buf, k)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, k = _varint(buf, k)
        elif wire == 2:
            n, k = _varint(buf, k)
            value, k = buf[k:k + n], k + n
        elif wire == 1:
            value, k = buf[k:k + 8], k + 8
        elif wire == 5:
            value, k = buf[k:k + 4], k + 4
        else:  # pragma: no cover - groups are not in a descriptor
            raise ValueError(f"wire type {wire}")
        out.append((number, wire, value))
    return out


def _varint(buf: bytes, k: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        b = buf[k]
        k += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, k


def _messages(descriptor_set: bytes) -> dict[str, list[tuple[str, int, int, str]]]:
    """Every message type of a ``FileDescriptorSet``: its fields ``(name, label, type,
    type name)`` by full name."""
    out = {}
    for number, _w, file in _fields(descriptor_set):
        if number != 1:
            continue
        parts = _fields(file)  # type: ignore[arg-type]
        package = next((v.decode() for n, _w, v in parts if n == 2), "")  # type: ignore
        for n, _w, message in parts:
            if n != 4:
                continue
            m = _fields(message)  # type: ignore[arg-type]
            name = next(v.decode() for k, _w, v in m if k == 1)  # type: ignore[union-attr]
            fields = []
            for k, _w, field in m:
                if k != 2:
                    continue
                f = {fk: fv for fk, _fw, fv in _fields(field)}  # type: ignore[arg-type]
                fields.append((f[1].decode(), f.get(4, 1), f[5],  # type: ignore[union-attr]
                               f.get(6, b"").decode().lstrip(".")))  # type: ignore
            out[f"{package}.{name}"] = fields
    return out


_SCALARS = {1: "number", 2: "number", 9: "string", 8: "boolean", 3: "integer", 5: "integer"}


def _official_shape(types: dict, name: str) -> object:
    """The JSON shape of a foxglove protobuf message (Foxglove's JSON encoding: a
    ``google.protobuf.Timestamp`` is ``{sec, nsec}``)."""
    if name == "google.protobuf.Timestamp":
        return {"sec": "integer", "nsec": "integer"}
    shape: dict[str, object] = {}
    for field, label, kind, type_name in types[name]:
        one = _official_shape(types, type_name) if kind == 11 else _SCALARS[kind]
        shape[field] = [one] if label == 3 else one
    return shape


def _shape(schema: dict) -> object:
    """The same shape of a JSON schema."""
    if schema["type"] == "object":
        return {k: _shape(v) for k, v in schema["properties"].items()}
    if schema["type"] == "array":
        return [_shape(schema["items"])]
    return schema["type"]


@pytest.mark.parametrize(("ours", "theirs"), [(JOINT_STATES_SCHEMA, "JointStates"),
                                              (FRAME_TRANSFORMS_SCHEMA, "FrameTransforms")])
def test_the_schemas_are_foxglove_sdks_own(ours, theirs):
    """Field for field the message of foxglove-sdk (its own schema, as the SDK hands it to
    a viewer), under the same name."""
    kind = getattr(foxglove.messages, theirs)
    schema = kind.get_schema()
    assert ours["title"] == schema.name == f"foxglove.{theirs}"
    types = _messages(schema.data)
    assert _shape(ours) == _official_shape(types, schema.name)
    item = ours["properties"][{"JointStates": "joints",
                               "FrameTransforms": "transforms"}[theirs]]["items"]
    assert item["title"] in types  # foxglove.JointState, foxglove.FrameTransform
    jsonschema.Draft7Validator.check_schema(ours)


@pytest.fixture(scope="module")
def biped_run(tmp_path_factory):
    """A short biped run (moving and fixed joints), every message by topic, with the
    schema the file holds."""
    from mcap.reader import make_reader

    out = tmp_path_factory.mktemp("biped")
    cfg = load_config(CONFIGS / "biped6.toml", duration_s=0.03)
    run_inproc(cfg, "apac", out, progress=False, warn=lambda _: None)
    topics: dict[str, tuple[dict, list]] = {}
    with open(out / "telemetry.mcap", "rb") as f:
        for schema, channel, message in make_reader(f, validate_crcs=True).iter_messages():
            entry = topics.setdefault(channel.topic, (json.loads(schema.data), []))
            entry[1].append(json.loads(message.data))
    return topics


def test_every_message_is_valid_against_its_schema(biped_run):
    assert {"/joint_states", "/tf", "/tf_static"} <= set(biped_run)
    for topic, (schema, messages) in biped_run.items():
        validator = jsonschema.Draft7Validator(schema)
        for m in messages:
            validator.validate(m)
        if topic in ("/joint_states", "/tf", "/tf_static"):
            assert schema == (JOINT_STATES_SCHEMA if topic == "/joint_states"
                              else FRAME_TRANSFORMS_SCHEMA), topic


def test_the_sdks_message_types_take_the_messages(biped_run):
    """Built as foxglove-sdk's own messages (an unknown field would be refused) and
    encoded."""
    fm = foxglove.messages

    def stamp(t):
        return fm.Timestamp(t["sec"], t["nsec"])

    for m in biped_run["/joint_states"][1][:50]:
        fm.JointStates(timestamp=stamp(m["timestamp"]),
                       joints=[fm.JointState(**j) for j in m["joints"]]).encode()
    for topic in ("/tf", "/tf_static"):
        for m in biped_run[topic][1]:
            fm.FrameTransforms(transforms=[fm.FrameTransform(
                timestamp=stamp(x["timestamp"]), parent_frame_id=x["parent_frame_id"],
                child_frame_id=x["child_frame_id"],
                translation=fm.Vector3(**x["translation"]),
                rotation=fm.Quaternion(**x["rotation"])) for x in m["transforms"]]).encode()
