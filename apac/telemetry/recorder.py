"""Per-cycle telemetry: in-memory arrays for metrics and plots, streamed to MCAP as the run goes.

MCAP with JSON schemas is what Foxglove and PlotJuggler open. One message per control
cycle on topic ``/apac/joints`` (schema ``apac.JointsCycle``, each property with its unit):
``cycle``, ``t``, and per-joint lists ``q``, ``qdot``, ``current``, ``q_d``, ``error``,
``command``, ``fault``. Floats are written in their shortest round-trip form (orjson), so the
file is exact to the bit.

With :class:`McapExtras` (``apac run``, ``apac plant``), the file also holds what Foxglove's
panels use without any setup:

- a metadata record ``apac.run``: the config file and the config as loaded, the versions,
  the git commit, the fault-injection seed;
- ``/joint_states`` (schema ``sensor_msgs/msg/JointState``: ``name``, ``position`` [rad],
  ``velocity`` [rad/s], ``effort`` [N m] = h i, the motor torque), every cycle;
- ``/tf`` (schema ``foxglove.FrameTransforms``): every URDF link's pose in the root link's
  frame from Pinocchio forward kinematics, at most every 10 ms of simulated time;
- ``/robot_description`` (schema ``std_msgs/msg/String``) and an attachment: the URDF, so the
  3D panel draws the robot moving.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import mmap
import os
import signal
import struct
import time
import zlib
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

from contract.errors import RunError

TOPIC = "/apac/joints"
SCHEMA_NAME = "apac.JointsCycle"
JOINT_STATES_TOPIC = "/joint_states"
TF_TOPIC = "/tf"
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


_NUMBERS = {"type": "array", "items": {"type": "number"}}
_TIME = {"type": "object", "properties": {"sec": {"type": "integer"},
                                          "nsec": {"type": "integer"}}}
JOINT_STATE_SCHEMA = {
    "title": "sensor_msgs/msg/JointState", "type": "object",
    "properties": {
        "header": {"type": "object", "properties": {"stamp": _TIME,
                                                    "frame_id": {"type": "string"}}},
        "name": {"type": "array", "items": {"type": "string"}},
        "position": {**_NUMBERS, "unit": "rad"}, "velocity": {**_NUMBERS, "unit": "rad/s"},
        "effort": {**_NUMBERS, "unit": "N m"}}}
_VEC = {"type": "object", "properties": {a: {"type": "number"} for a in "xyz"}}
FRAME_TRANSFORMS_SCHEMA = {  # foxglove.FrameTransforms, JSON encoding
    "title": "foxglove.FrameTransforms", "type": "object",
    "properties": {"transforms": {"type": "array", "items": {
        "title": "foxglove.FrameTransform", "type": "object",
        "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"},
                       "child_frame_id": {"type": "string"},
                       "translation": {**_VEC, "unit": "m"},
                       "rotation": {"type": "object", "properties": {
                           a: {"type": "number"} for a in "xyzw"}}}}}}}
STRING_SCHEMA = {"title": "std_msgs/msg/String", "type": "object",
                 "properties": {"data": {"type": "string"}}}


def _stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, times
_MESSAGE_FIELDS = 2 + 4 + 8 + 8


class ChunkedWriter:
    """A lean MCAP writer for the recorder's many small messages (uncompressed chunks).

    The file is the one :class:`mcap.writer.Writer` writes (same records, chunks, message
    indexes and summary; read back by ``mcap``'s readers in ``apac/telemetry_test.py``), but a
    message costs one ``struct.pack`` into the chunk buffer instead of the library's record
    builder (3.5 us a message, 30 % of a two-link run's wall time before issue 14). Every
    record but the messages and their indexes is written by ``mcap.records``. Schemas and
    channels go into the data section before any chunk that uses them, so a file a killed run
    left without its summary is still read record by record (``read_mcap_stream``).

    Parameters
    ----------
    stream : binary file
        Open for writing (positions are counted here, not asked of the file).
    chunk_size : int
        A chunk is closed once its records exceed this many bytes.
    """

    def __init__(self, stream: Any, chunk_size: int = 256 * 1024) -> None:
        self._f = stream
        self._pos = 0
        self._chunk_size = int(chunk_size)
        self._chunk = bytearray()
        self._index: dict[int, list[int]] = {}  # channel: [log_time, offset, ...] this chunk
        self._chunk_start = 0
        self._chunk_end = 0
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._counts: dict[int, int] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._messages = 0
        self._start = 0
        self._end = 0

    def _write(self, data: bytes | bytearray) -> None:
        self._f.write(data)
        self._pos += len(data)

    def _record(self, record: McapRecord) -> int:
        """Write one record into the data section; returns its length."""
        b = RecordBuilder()
        record.write(b)
        data = b.end()
        self._write(data)
        return len(data)

    def start(self, profile: str = "", library: str = "apac-bus") -> None:
        """The magic and the header."""
        self._write(MCAP0_MAGIC)
        self._record(Header(profile=profile, library=library))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """A schema record; returns its id (1, 2, ...)."""
        schema = Schema(id=len(self._schemas) + 1, data=data, encoding=encoding, name=name)
        self._schemas.append(schema)
        self._record(schema)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        """A channel record; returns its id (1, 2, ...)."""
        channel = Channel(id=len(self._channels) + 1, topic=topic,
                          message_encoding=message_encoding, metadata={},
                          schema_id=schema_id)
        self._channels.append(channel)
        self._counts[channel.id] = 0
        self._record(channel)
        return channel.id

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record (indexed in the summary)."""
        offset = self._pos
        length = self._record(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str,
                       data: bytes) -> None:
        """An attachment record (indexed in the summary)."""
        offset = self._pos
        length = self._record(Attachment(create_time=create_time, log_time=log_time,
                                         name=name, media_type=media_type, data=data))
        self._attachment_indexes.append(AttachmentIndex(
            offset=offset, length=length, log_time=log_time, create_time=create_time,
            data_size=len(data), name=name, media_type=media_type))

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        """One message into the current chunk (closed past ``chunk_size``)."""
        chunk = self._chunk
        index = self._index.get(channel_id)
        if index is None:
            index = self._index[channel_id] = []
        if not index and not chunk:
            self._chunk_start = self._chunk_end = log_time
        elif log_time < self._chunk_start:
            self._chunk_start = log_time
        elif log_time > self._chunk_end:
            self._chunk_end = log_time
        index.append(log_time)
        index.append(len(chunk))
        self._counts[channel_id] += 1
        chunk += _MESSAGE_HEAD.pack(Opcode.MESSAGE, _MESSAGE_FIELDS + len(data), channel_id,
                                    sequence, log_time, publish_time)
        chunk += data
        if len(chunk) > self._chunk_size:
            self.close_chunk()

    def close_chunk(self) -> None:
        """Write the chunk being filled (if any) and its message indexes."""
        data = bytes(self._chunk)
        if not data:
            return
        messages = sum(len(i) for i in self._index.values()) // 2
        if self._messages == 0:
            self._start, self._end = self._chunk_start, self._chunk_end
        else:
            self._start = min(self._start, self._chunk_start)
            self._end = max(self._end, self._chunk_end)
        self._messages += messages
        start = self._pos
        length = self._record(Chunk(
            message_start_time=self._chunk_start, message_end_time=self._chunk_end,
            uncompressed_size=len(data), uncompressed_crc=zlib.crc32(data), compression="",
            data=data))
        offsets = {}
        index_start = self._pos
        for channel_id, entries in self._index.items():
            if not entries:
                continue
            offsets[channel_id] = self._pos
            n = len(entries)  # (log_time, offset) pairs, flat
            self._write(struct.pack(f"<BQHI{n}Q", Opcode.MESSAGE_INDEX, 2 + 4 + 8 * n,
                                    channel_id, 8 * n, *entries))
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=self._chunk_start, message_end_time=self._chunk_end,
            chunk_start_offset=start, chunk_length=length, message_index_offsets=offsets,
            message_index_length=self._pos - index_start, compression="",
            compressed_size=len(data), uncompressed_size=len(data)))
        self._chunk = bytearray()
        self._index = {}

    def finish(self) -> None:
        """Close the chunk, write the summary, the footer and the closing magic (the
        stream stays open)."""
        self.close_chunk()
        self._record(DataEnd(data_section_crc=0))
        summary_start = self._pos
        b = RecordBuilder()
        offsets = []

        def group(opcode: int, records: list) -> None:
            start = b.count
            for r in records:
                r.write(b)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                         group_length=b.count - start))

        group(Opcode.SCHEMA, self._schemas)
        group(Opcode.CHANNEL, self._channels)
        group(Opcode.STATISTICS, [Statistics(
            attachment_count=len(self._attachment_indexes),
            channel_count=len(self._channels), channel_message_counts=dict(self._counts),
            chunk_count=len(self._chunk_indexes), message_count=self._messages,
            message_end_time=self._end, message_start_time=self._start,
            metadata_count=len(self._metadata_indexes), schema_count=len(self._schemas))])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + b.count
        for o in offsets:
            o.write(b)
        summary = b.end()
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start,
                                     summary_offset_start), zlib.crc32(summary))
        self._write(summary)
        self._record(Footer(summary_start=summary_start,
                            summary_offset_start=summary_offset_start, summary_crc=crc))
        self._write(MCAP0_MAGIC)


class Kinematics:
    """Every URDF link's pose in the root link's frame (Pinocchio forward kinematics).

    Parameters
    ----------
    urdf : path-like
        The robot's URDF; its actuated joints are in the order of the run's joints.
    """

    def __init__(self, urdf: str | Path) -> None:
        import pinocchio as pin

        from plant_sim.model import build_pin_model

        self._pin = pin
        self.model, _ = build_pin_model(Path(urdf))  # checked; continuous joints as revolute
        self.data = self.model.createData()
        bodies = [k for k, f in enumerate(self.model.frames) if f.type == pin.FrameType.BODY]
        self.root = self.model.frames[bodies[0]].name
        self.links = [(k, self.model.frames[k].name) for k in bodies[1:]]

    def transforms(self, q: Any, ns: int) -> list[dict]:
        """The ``foxglove.FrameTransform`` of every link at joint positions ``q``."""
        pin = self._pin
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        stamp = _stamp(ns)
        out = []
        for k, name in self.links:
            m = self.data.oMf[k]
            t = m.translation
            x, y, z, w = pin.Quaternion(m.rotation).coeffs()
            out.append({"timestamp": stamp, "parent_frame_id": self.root,
                        "child_frame_id": name,
                        "translation": {"x": float(t[0]), "y": float(t[1]), "z": float(t[2])},
                        "rotation": {"x": float(x), "y": float(y), "z": float(z),
                                     "w": float(w)}})
        return out


@dataclass
class McapExtras:
    """What a run's MCAP holds beside ``/apac/joints`` (see the module doc).

    Attributes
    ----------
    metadata : dict of str to str
        The ``apac.run`` metadata record.
    command_units : list of str
        Each joint's command unit (the schema's ``command`` unit).
    torque_constants : list of float
        Each joint's h = N K_t [N m/A]: ``/joint_states`` effort = h i.
    urdf_name, urdf_text : str
        The URDF, published on ``/robot_description`` and attached.
    kinematics : Kinematics
    """

    metadata: dict[str, str]
    command_units: list[str]
    torque_constants: list[float]
    urdf_name: str
    urdf_text: str
    kinematics: Kinematics


def _git_commit(where: Path) -> str:
    import subprocess

    try:
        out = subprocess.run(["git", "-C", str(where), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if out.returncode != 0:
        return "unknown"
    dirty = subprocess.run(["git", "-C", str(where), "status", "--porcelain",
                            "--untracked-files=no"], capture_output=True, text=True, timeout=5)
    return out.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")


def versions() -> dict[str, str]:
    """The versions of apac-bus, Python and the libraries a run depends on."""
    import platform
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for dist in ("apac-bus", "numpy", "pin", "eclipse-zenoh", "python-can", "msgpack", "mcap",
                 "orjson"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = "not installed"
    return out


def _jsonable(x: Any) -> Any:
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: _jsonable(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (str, int, float, bool)) or x is None:
        return x
    return str(x)


def mcap_extras(cfg: Any, modes: list[str], controller: str, transport: str,
                clock: str) -> McapExtras:
    """The :class:`McapExtras` of a run of ``cfg`` (an ``apac.config.RunConfig``) whose
    agents command ``modes``."""
    from contract.vocabulary import COMMAND_UNITS

    urdf = Path(cfg.urdf)
    meta = {
        "robot": cfg.robot, "joints": json.dumps(cfg.joint_names),
        "controller": controller, "transport": transport, "clock": clock,
        "modes": json.dumps(list(modes)),
        "config_file": str(cfg.path), "config_toml": Path(cfg.path).read_text(),
        "config_loaded": json.dumps(_jsonable(cfg), sort_keys=True),
        "versions": json.dumps(versions(), sort_keys=True),
        "git_commit": _git_commit(Path(__file__).resolve().parent),
        "seed": str(cfg.transport.faults.seed),
    }
    return McapExtras(
        metadata=meta,
        command_units=[COMMAND_UNITS[m] for m in modes],
        torque_constants=[float(j.actuator.joint_torque_constant) for j in cfg.joints],
        urdf_name=urdf.name, urdf_text=urdf.read_text(), kinematics=Kinematics(urdf))


_PENDING_ROWS = 256
"""Rows :meth:`RunRecorder.record` keeps as tuples of lists before one conversion into its
arrays."""

WRITERS = ("auto", "process", "inline")
"""Where a recorder's MCAP encoding runs: ``process``, a writer process of its own (forked,
fed blocks of rows through shared memory: the recording thread only stores the rows), or
``inline``, the recording thread itself; ``auto``: :func:`writer_for_host`. The same file
whichever."""


def writer_for_host() -> str:
    """``process`` when this process may run on at least 2 CPUs, else ``inline``.

    Measured on 2 cores (issue 14): with the other core free, a writer process takes the
    encoding (8 us a two-link cycle, 20 us a biped cycle) off the loop: the biped's 4 s run
    in 0.67 s instead of 0.84-0.90 s; with the other core taken, the two processes share it
    and the process writer is a few % slower than inline. A choice by the load average
    (tried first) flipped from run to run: the 1-minute average still counts the last run."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cpus = os.cpu_count() or 1
    return "process" if cpus >= 2 else "inline"


WRITER_TIMEOUT_S = 30.0
"""The longest a recorder waits for its writer process to report (a block written, the file
closed) before it kills it: a writer that hangs fails the run instead of hanging it."""


class _Encoder:
    """What a run's MCAP file holds, in its order: the header, the schemas and channels, the
    extras, then the cycles block by block and the gain changes as they come.

    The same bytes whichever process runs it (:class:`RunRecorder`'s ``writer``).

    Parameters
    ----------
    stream : binary file
        Open for writing, empty.
    joint_names : list of str
    control_period_s : float
    extras : McapExtras or None
    create_time_ns : int
        The URDF attachment's creation time.
    """

    def __init__(self, stream: Any, joint_names: list[str], control_period_s: float,
                 extras: McapExtras | None, create_time_ns: int) -> None:
        self._stream = stream
        self.joint_names = list(joint_names)
        self.control_period_s = float(control_period_s)
        self.extras = extras
        self._tf_every = max(1, int(round(TF_PERIOD_S / self.control_period_s)))
        self._params: int | None = None
        w = ChunkedWriter(stream, chunk_size=256 * 1024)
        w.start(profile="", library="apac-bus")
        units = extras.command_units if extras is not None else None
        sid = w.register_schema(SCHEMA_NAME, "jsonschema", _schema(len(joint_names), units))
        self._channel = w.register_channel(TOPIC, "json", sid)
        self._writer = w
        if extras is not None:
            self._start_extras(w, extras, create_time_ns)

    def _start_extras(self, w: ChunkedWriter, x: McapExtras, now: int) -> None:
        def channel(topic: str, schema: dict) -> int:
            sid = w.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
            return w.register_channel(topic, "json", sid)

        w.add_metadata(METADATA_NAME, x.metadata)
        w.add_attachment(now, 0, x.urdf_name, "application/xml", x.urdf_text.encode())
        self._joint_states = channel(JOINT_STATES_TOPIC, JOINT_STATE_SCHEMA)
        self._tf = channel(TF_TOPIC, FRAME_TRANSFORMS_SCHEMA)
        urdf = channel(URDF_TOPIC, STRING_SCHEMA)
        w.add_message(urdf, 0, orjson.dumps({"data": x.urdf_text}), 0)
        self._h = np.asarray(x.torque_constants, dtype=float)

    def cycles(self, start: int, rows: tuple[np.ndarray, ...],
               params: list[tuple[dict, int]] | tuple = ()) -> None:
        """Cycles ``start``, ``start + 1``, ...: ``rows`` = q, qdot, current, command, fault
        and q_d, one row of each array a cycle; ``params``,
        the gain changes ``(change, sequence)`` logged since the last block, each written
        just before its cycle's message (applied before that cycle's command), in the order
        given (those of later cycles after the block)."""
        q, qdot, current, command, fault, q_d = rows
        err = (q - q_d).tolist()
        ql, qdl = q.tolist(), q_d.tolist()
        qdot, curl = qdot.tolist(), current.tolist()
        cmd, faults = command.tolist(), fault.tolist()
        Tc = self.control_period_s
        names = self.joint_names
        add = self._writer.add_message
        ch = self._channel
        dumps = orjson.dumps
        x = self.extras
        if x is not None:
            effort = (self._h * current).tolist()  # h i per joint, the motor torque
            js, tf, tf_every = self._joint_states, self._tf, self._tf_every
        p, n_params = 0, len(params)
        for r in range(len(ql)):
            c = start + r
            while p < n_params and params[p][0]["cycle"] <= c:
                self.param(*params[p])
                p += 1
            t = c * Tc
            ns = int(round(t * 1e9))
            add(ch, ns, dumps({"cycle": c, "t": t, "joints": names, "q": ql[r], "qdot": qdot[r],
                               "current": curl[r], "q_d": qdl[r], "error": err[r],
                               "command": cmd[r], "fault": faults[r]}), ns, c)
            if x is not None:
                add(js, ns, dumps(
                    {"header": {"stamp": _stamp(ns), "frame_id": ""}, "name": names,
                     "position": ql[r], "velocity": qdot[r], "effort": effort[r]}), ns, c)
                if c % tf_every == 0:
                    add(tf, ns, dumps({"transforms": x.kinematics.transforms(q[r], ns)}),
                        ns, c)
        for change, sequence in params[p:]:
            self.param(change, sequence)
        self._stream.flush()

    def param(self, change: dict, sequence: int) -> None:
        """A live gain change on ``/apac/params`` (its channel opened with the first)."""
        w = self._writer
        if self._params is None:
            sid = w.register_schema(PARAMS_SCHEMA["title"], "jsonschema",
                                    json.dumps(PARAMS_SCHEMA).encode())
            self._params = w.register_channel(PARAMS_TOPIC, "json", sid)
        ns = int(round(change["cycle"] * self.control_period_s * 1e9))
        w.add_message(self._params, ns, orjson.dumps(change), ns, sequence=sequence)

    def cut(self) -> None:
        """Write the chunk being filled, without summary (the run died: the file is read
        record by record, ``read_mcap_stream``)."""
        self._writer.close_chunk()
        self._stream.flush()

    def finish(self) -> None:
        """The last chunk, the summary, the footer."""
        self._writer.finish()
        self._stream.flush()


class _InlineSink:
    """The MCAP written by the recording thread itself (``writer = "inline"``)."""

    def __init__(self, stream: Any, encoder_args: tuple) -> None:
        self._stream = stream
        self._encoder = _Encoder(stream, *encoder_args)

    def cycles(self, start: int, stop: int, arrays: tuple[np.ndarray, ...],
               params: list[tuple[dict, int]]) -> None:
        self._encoder.cycles(start, tuple(a[start:stop] for a in arrays), params)

    def close(self) -> None:
        try:
            self._encoder.finish()
        finally:
            self._stream.close()

    def abort(self) -> None:
        with contextlib.suppress(OSError):  # what failed before is the error to report
            self._stream.close()


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if isinstance(exc, OSError) else f"{type(exc).__name__}: {text}"


def _writer_main(commands: Any, status: Any, stream: Any, encoder_args: tuple,
                 arrays: tuple[np.ndarray, ...]) -> int:
    """The writer process: encode what the recorder says, report each block; returns the
    exit code (0: file finished, 3: the recorder's end of the pipe closed without a word,
    the chunk being filled written and no summary, as a killed inline writer would leave)."""
    encoder = _Encoder(stream, *encoder_args)
    while True:
        try:
            msg = commands.recv()
        except EOFError:
            encoder.cut()
            stream.close()
            return 3
        if msg[0] == "cycles":
            start, stop, params = msg[1:]
            encoder.cycles(start, tuple(a[start:stop] for a in arrays), params)
            status.send(("written", stop))
        else:  # "finish"
            encoder.finish()
            stream.close()
            status.send(("closed", 0))
            return 0


class _ProcessSink:
    """The MCAP written by a forked writer process (``writer = "process"``).

    The recorder's arrays are in an anonymous shared mapping made before the fork; the pipe
    carries only ``("cycles", start, stop, gain changes)`` (rows below ``stop`` are complete
    and never change again) and ``("finish",)``. The writer reports
    every block and its close on a second pipe; an error there, a writer gone, or no word for
    ``WRITER_TIMEOUT_S`` raises a one-line :class:`contract.errors.RunError` (the writer
    killed and reaped by its PID). When the recorder's process dies, its end of the pipe
    closes: the writer writes what it was given and exits (it never outlives the run).
    """

    def __init__(self, stream: Any, encoder_args: tuple, arrays: tuple[np.ndarray, ...]
                 ) -> None:
        from multiprocessing import Pipe

        self.path = str(stream.name)
        commands_r, commands_w = Pipe(duplex=False)
        status_r, status_w = Pipe(duplex=False)
        pid = os.fork()
        if pid == 0:  # pragma: no cover - the writer process (covered by its file)
            code = 1
            try:
                commands_w.close()
                status_r.close()
                signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C: the run's to handle
                code = _writer_main(commands_r, status_w, stream, encoder_args, arrays)
            except BaseException as exc:  # noqa: BLE001 - reported, one line
                with contextlib.suppress(BaseException):
                    status_w.send(("error", _one_line(exc)))
            finally:
                os._exit(code)
        commands_r.close()
        status_w.close()
        stream.close()  # the writer's now (nothing was written here)
        self.pid: int | None = pid
        self._commands = commands_w
        self._status = status_r
        self._closed = False
        self.written = 0
        """Cycles the writer reported written."""

    def cycles(self, start: int, stop: int, arrays: tuple[np.ndarray, ...],
               params: list[tuple[dict, int]]) -> None:
        self._send(("cycles", start, stop, params))
        self._read(0.0)

    def close(self) -> None:
        try:
            self._send(("finish",))
            while not self._closed:
                if not self._read(WRITER_TIMEOUT_S):
                    raise self._failure(f"no word in {WRITER_TIMEOUT_S:g} s (killed)")
        finally:
            self._reap()

    def abort(self) -> None:
        self._reap(kill=True)

    def _send(self, msg: tuple) -> None:
        try:
            self._commands.send(msg)
        except OSError:  # the writer is gone: its last word says why
            self._read(1.0)
            raise self._failure("exited") from None

    def _read(self, timeout: float) -> bool:
        """Take in what the writer reported (waiting up to ``timeout`` s for a first word);
        True if anything came."""
        got = False
        while True:
            try:
                if not self._status.poll(0.0 if got else timeout):
                    return got
                kind, value = self._status.recv()
            except (EOFError, OSError):
                kind, value = "error", "exited"
            got = True
            if kind == "error":
                raise self._failure(value)
            if kind == "closed":
                self._closed = True
                return got
            self.written = value

    def _failure(self, text: str) -> RunError:
        pid = self.pid
        self._reap(kill=True)
        return RunError(f"telemetry writer (pid {pid}) of {self.path}: {text}")

    def _reap(self, kill: bool = False) -> None:
        """Wait for the writer's exit (SIGKILL first with ``kill``, or past 5 s)."""
        pid, self.pid = self.pid, None
        if pid is None:
            return
        if kill:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        deadline = time.monotonic() + 5.0
        with contextlib.suppress(ChildProcessError):  # reaped already
            while os.waitpid(pid, os.WNOHANG)[0] == 0:
                if time.monotonic() > deadline:
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(pid, signal.SIGKILL)
                    os.waitpid(pid, 0)
                    break
                time.sleep(0.001)
        self._commands.close()
        self._status.close()


def _shared_arrays(cycles: int, n: int) -> tuple[np.ndarray, ...]:
    """q, qdot, current, command, q_d (float64) and fault (int64) arrays of ``cycles`` rows
    in one anonymous shared mapping (seen by a process forked after)."""
    size = cycles * n * 8
    buf = mmap.mmap(-1, max(1, 6 * size))  # MAP_SHARED | MAP_ANONYMOUS, zero-filled
    return tuple(np.frombuffer(buf, dtype=np.int64 if k == 5 else np.float64, count=cycles * n,
                               offset=k * size).reshape(cycles, n) for k in range(6))


class RunRecorder:
    """Records every cycle; flushes blocks of cycles to an MCAP file.

    Parameters
    ----------
    joint_names : list of str
    references : list
        The joints' references (``sample(t)``), to log ``q_d`` and the error.
    control_period_s : float
    cycles : int
        Number of cycles the run will have (array size).
    mcap_path : path-like or None
        Where to stream the telemetry (None: memory only).
    flush_cycles : int
        Cycles per MCAP block.
    extras : McapExtras, optional
        Metadata, units, joint states, frame transforms and the URDF (module doc).
    writer : {"inline", "process", "auto"}
        Where the MCAP is encoded (:data:`WRITERS`); the file is the same bytes. A
        ``process`` writer is forked here: make the recorder before starting threads. The
        choice made is :attr:`writer` (None without a file).
    create_time_ns : int, optional
        The URDF attachment's creation time (default: now).
    """

    def __init__(self, joint_names, references, control_period_s: float, cycles: int,
                 mcap_path=None, flush_cycles: int = 2000, extras: McapExtras | None = None,
                 writer: str = "inline", create_time_ns: int | None = None):
        if writer not in WRITERS:
            raise ValueError(f"writer = {writer!r}: must be one of {', '.join(WRITERS)}")
        if writer == "auto" and mcap_path is not None:
            writer = writer_for_host()
        n = len(joint_names)
        self.joint_names = list(joint_names)
        self.references = list(references)
        self.control_period_s = float(control_period_s)
        self.capacity = int(cycles)
        forked = mcap_path is not None and writer == "process"
        self.writer = writer if mcap_path is not None else None
        if forked:
            arrays = _shared_arrays(cycles, n)
        else:
            arrays = (*(np.zeros((cycles, n)) for _ in range(5)),
                      np.zeros((cycles, n), dtype=np.int64))
        self._q, self._qdot, self._current, self._command, self._q_d, self._fault = arrays
        # rows recorded with autoflush (one thread): (q, qdot, current, command, fault,
        # q_d or None) tuples, moved into the arrays in blocks
        self._pending: list[tuple] = []
        self._synced = 0  # rows in the arrays
        self.count = 0  # rows recorded
        self._q_d_count = 0  # q_d of cycles < _q_d_count are in _q_d, sampled once each
        self._flushed = 0
        self.flush_cycles = int(flush_cycles)
        # a writer process takes the rows as they come (every _PENDING_ROWS): the close
        # waits for little; the file is the same whatever the blocks
        self._block = min(self.flush_cycles, _PENDING_ROWS) if forked else self.flush_cycles
        self._params_out: deque[tuple[dict, int]] = deque()  # logged, not yet written
        self._sink: _InlineSink | _ProcessSink | None = None
        self.extras = extras
        self.param_changes: list[dict] = []
        if mcap_path is not None:
            Path(mcap_path).parent.mkdir(parents=True, exist_ok=True)
            f = open(mcap_path, "wb")  # noqa: SIM115 (closed by the sink)
            args = (self.joint_names, self.control_period_s, extras,
                    time.time_ns() if create_time_ns is None else int(create_time_ns))
            self._sink = None
            if forked:
                try:
                    self._sink = _ProcessSink(f, args, self._arrays())
                except OSError:  # no process to be had (fork: EAGAIN, ENOMEM): write inline
                    self.writer, self._block = "inline", self.flush_cycles
            if self._sink is None:
                self._sink = _InlineSink(f, args)
        self._limit = self._pending_limit()

    def _arrays(self) -> tuple[np.ndarray, ...]:
        return self._q, self._qdot, self._current, self._command, self._fault, self._q_d

    def _pending_limit(self) -> int:
        """Rows to keep pending before the next move into the arrays: at most
        ``_PENDING_ROWS``, and none past the next flush."""
        if self._sink is None:
            return _PENDING_ROWS
        return max(1, min(_PENDING_ROWS, self._flushed + self._block - self._synced))

    def record(self, q, qdot, current, command, fault, autoflush: bool = True,
               desired=None) -> None:
        """Record the next cycle (measurements the controllers saw, commands they sent).

        ``desired``: this cycle's ``q_d`` per joint when the caller has it (the in-process
        run: each core's ``reference_position``, the same ``reference.sample(cycle * Tc)``
        this recorder would compute); otherwise it is sampled here when needed (a ``q_d``
        given after a cycle without is not used: each cycle's is taken once, in order).

        With ``autoflush=False`` the owner calls :meth:`flush` (e.g. from another thread:
        rows below ``count`` are complete, the arrays never move)."""
        if not autoflush:  # straight into the arrays: another thread may flush them
            self._sync()
            c = self._synced
            self._q[c] = q
            self._qdot[c] = qdot
            self._current[c] = current
            self._command[c] = command
            self._fault[c] = fault
            if desired is not None and self._q_d_count == c:
                self._q_d[c] = desired
                self._q_d_count = c + 1
            self._synced = self.count = c + 1
            return
        pending = self._pending
        pending.append((q, qdot, current, command, fault, desired))
        self.count += 1
        if len(pending) >= self._limit:
            self._sync()
            if self._sink is not None and self._synced - self._flushed >= self._block:
                self.flush()

    def _sync(self) -> None:
        """Move the pending rows into the arrays (one conversion per block of rows)."""
        rows = self._pending
        k = len(rows)
        if not k:
            return
        start, stop = self._synced, self._synced + k
        n = len(self.joint_names)
        chain = itertools.chain.from_iterable
        columns = list(zip(*rows))
        for a, col in zip((self._q, self._qdot, self._current, self._command, self._fault),
                          columns):
            a[start:stop] = np.fromiter(chain(col), a.dtype, k * n).reshape(k, n)
        if self._q_d_count == start:  # the q_d given, up to the first cycle without
            q_d = columns[5]
            m = next((r for r, x in enumerate(q_d) if x is None), k)
            if m:
                self._q_d[start:start + m] = np.fromiter(chain(q_d[:m]), float,
                                                         m * n).reshape(m, n)
                self._q_d_count = start + m
        rows.clear()
        self._synced = stop
        self._limit = self._pending_limit()

    @property
    def q(self) -> np.ndarray:
        """Joint positions the controllers saw, one row per cycle (``count`` rows valid)."""
        self._sync()
        return self._q

    @property
    def qdot(self) -> np.ndarray:
        """Joint velocities, one row per cycle."""
        self._sync()
        return self._qdot

    @property
    def current(self) -> np.ndarray:
        """Armature currents, one row per cycle."""
        self._sync()
        return self._current

    @property
    def command(self) -> np.ndarray:
        """The commands in force, one row per cycle."""
        self._sync()
        return self._command

    @property
    def fault(self) -> np.ndarray:
        """The drives' fault bits, one row per cycle."""
        self._sync()
        return self._fault

    def record_param(self, change: dict) -> None:
        """Log a live gain change ``{"cycle", "joint", "name", "value"}`` (``/apac/params``)."""
        self.param_changes.append(dict(change))
        if self._sink is not None:  # written with its cycle's block (the next flush or so)
            self._params_out.append((dict(change), len(self.param_changes) - 1))

    def pending(self) -> int:
        """Cycles recorded but not yet written."""
        return self.count - self._flushed if self._sink is not None else 0

    def desired(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """``q_d`` of cycles ``start .. stop-1`` (rows) for every joint (columns).

        Each cycle's references are sampled once (at ``t = cycle * Tc``, as the agents do), or
        taken from :meth:`record`'s ``desired``, and kept: the MCAP flush, the metrics and the
        plots read the same rows."""
        self._sync()
        stop = self.count if stop is None else stop
        have = self._q_d_count
        if stop > have:
            Tc = self.control_period_s
            samplers = [ref.sample for ref in self.references]
            self._q_d[have:stop] = [[f(c * Tc)[0] for f in samplers]
                                    for c in range(have, stop)]
            self._q_d_count = stop
        return self._q_d[start:stop]

    def flush(self, max_cycles: int | None = None, _last: bool = False) -> None:
        """Write the cycles recorded since the last flush (at most ``max_cycles`` of them: a
        real-time loop writes a few per cycle, in its slack, instead of stalling), and the
        gain changes logged for them (``_last``: all of them)."""
        sink = self._sink
        if sink is None:
            return
        start, stop = self._flushed, self.count
        if max_cycles is not None:
            stop = min(stop, start + max_cycles)
        waiting = self._params_out
        params = []
        while waiting and (_last or waiting[0][0]["cycle"] < stop):
            params.append(waiting.popleft())
        if start >= stop and not params:
            return
        self.desired(start, stop)  # every row of the block in the arrays, q_d too
        try:
            sink.cycles(start, stop, self._arrays(), params)
        except BaseException:  # the file is given up: a later flush or close does nothing
            self._sink = None
            sink.abort()
            raise
        self._flushed = stop
        self._limit = self._pending_limit()

    def close(self) -> None:
        """Flush and finish the MCAP file (idempotent).

        Raises
        ------
        RunError
            The writer process failed (one line: its error, e.g. the disk is full).
        """
        sink = self._sink
        if sink is None:
            return
        self.flush(_last=True)  # (on an error, the sink is given up)
        self._sink = None
        sink.close()

    @classmethod
    def from_mcap(cls, path, references, control_period_s: float) -> RunRecorder:
        """Rebuild a (memory-only) recorder from a telemetry file (plots of a bus run)."""
        msgs = read_mcap_cycles(path)
        names = msgs[0]["joints"] if msgs else []
        rec = cls(names, references, control_period_s, len(msgs))
        for m in msgs:
            rec.record(m["q"], m["qdot"], m["current"], m["command"], m["fault"])
        return rec

    # -- summaries ----------------------------------------------------------------------------
    def errors(self) -> np.ndarray:
        """Position errors ``q - q_d`` of every recorded cycle."""
        return self.q[: self.count] - self.desired()


def read_mcap_cycles(path) -> list[dict]:
    """Every ``/apac/joints`` message of an MCAP file, decoded (for tests and tools).

    A file that a killed process left without its summary and footer is read record by
    record up to its last complete chunk (:func:`read_mcap_stream`): what was lost is at most
    the chunk being filled (256 KiB) and the cycles not yet flushed."""
    from mcap.reader import make_reader

    out = []
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            for _s, _c, message in reader.iter_messages(topics=[TOPIC]):
                out.append(json.loads(message.data))
    except Exception:  # noqa: BLE001 - no footer / truncated: the tolerant stream reader
        return read_mcap_stream(path)
    return out


def read_mcap_stream(path) -> list[dict]:
    """The ``/apac/joints`` messages of an MCAP file read as a stream, record by record,
    stopping at the first incomplete or unreadable record (a file without footer)."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    out: list[dict] = []
    channels: set[int] = set()
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, record_size_limit=64 * 1024 * 1024).records:
                if isinstance(record, Channel) and record.topic == TOPIC:
                    channels.add(record.id)
                elif isinstance(record, Message) and record.channel_id in channels:
                    out.append(json.loads(record.data))
        except Exception:  # noqa: BLE001,S110 - the end of what a dead writer left
            pass
    return out


def recover_mcap(src, dst) -> int:
    """``apac recover``: rewrite what is readable of a telemetry file without footer (a
    killed run) as a complete MCAP file ``dst``; returns the number of cycles kept."""
    cycles = read_mcap_stream(src)
    names = cycles[0]["joints"] if cycles else []
    with open(dst, "wb") as f:
        w = Writer(f, chunk_size=256 * 1024, compression=CompressionType.NONE)
        w.start(profile="", library="apac-bus recover")
        sid = w.register_schema(SCHEMA_NAME, "jsonschema", _schema(len(names)))
        ch = w.register_channel(TOPIC, "json", sid)
        for m in cycles:
            ns = int(round(m["t"] * 1e9))
            w.add_message(ch, ns, orjson.dumps(m), ns, sequence=m["cycle"])
        w.finish()
    return len(cycles)
