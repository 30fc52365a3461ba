"""A run's MCAP file, encoded in its order (the same bytes whichever process encodes it), and
the sink that encodes it in the recording thread itself."""

from __future__ import annotations

import contextlib
import json
from typing import Any

import numpy as np
import orjson

from .extras import McapExtras
from .reserve import DiskFull, disk_full
from .schemas import (
    FRAME_TRANSFORMS_SCHEMA,
    JOINT_STATES_SCHEMA,
    JOINT_STATES_TOPIC,
    LATCHED,
    METADATA_NAME,
    PARAMS_SCHEMA,
    PARAMS_TOPIC,
    SCHEMA_NAME,
    STRING_SCHEMA,
    TF_PERIOD_S,
    TF_STATIC_TOPIC,
    TF_TOPIC,
    TOPIC,
    URDF_TOPIC,
    _schema,
    _stamp,
    joint_states,
)
from .writer import ChunkedWriter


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
    log_time_offset_ns : int
        Added to a cycle's simulated time ``cycle * Tc`` to make its log time (and the
        stamps of its joint states and transforms): the run's start on the wall clock, or 0
        (``[telemetry] log_time``). The simulated time stays in ``/apac/joints``' ``cycle``
        and ``t`` and the offset in the ``apac.run`` metadata.
    compression : str
        The chunks' (:class:`ChunkedWriter`).
    """

    def __init__(self, stream: Any, joint_names: list[str], control_period_s: float,
                 extras: McapExtras | None, create_time_ns: int, log_time_offset_ns: int = 0,
                 compression: str = "zstd") -> None:
        self._stream = stream
        self._t0 = int(log_time_offset_ns)
        self.joint_names = list(joint_names)
        self.control_period_s = float(control_period_s)
        self.extras = extras
        self._tf_every = max(1, int(round(TF_PERIOD_S / self.control_period_s)))
        self._params: int | None = None
        w = ChunkedWriter(stream, chunk_size=256 * 1024, compression=compression)
        w.start(profile="", library="apac-bus")
        units = extras.command_units if extras is not None else None
        sid = w.register_schema(SCHEMA_NAME, "jsonschema", _schema(len(joint_names), units))
        self._channel = w.register_channel(TOPIC, "json", sid)
        self._writer = w
        if extras is not None:
            self._start_extras(w, extras, create_time_ns)

    def _start_extras(self, w: ChunkedWriter, x: McapExtras, now: int) -> None:
        schemas: dict[str, int] = {}

        def channel(topic: str, schema: dict, metadata: dict | None = None) -> int:
            sid = schemas.get(schema["title"])
            if sid is None:
                sid = schemas[schema["title"]] = w.register_schema(
                    schema["title"], "jsonschema", json.dumps(schema).encode())
            return w.register_channel(topic, "json", sid, metadata)

        t0 = self._t0
        w.add_metadata(METADATA_NAME, {**x.metadata, "log_time": "wall" if t0 else "sim",
                                       "log_time_offset_ns": str(t0)})
        w.add_attachment(now, t0, x.urdf_name, "application/xml", x.urdf_text.encode())
        self._joint_states = channel(JOINT_STATES_TOPIC, JOINT_STATES_SCHEMA)
        self._tf = channel(TF_TOPIC, FRAME_TRANSFORMS_SCHEMA)
        urdf = channel(URDF_TOPIC, STRING_SCHEMA, LATCHED)
        w.add_message(urdf, t0, orjson.dumps({"data": x.urdf_text}), t0)
        static = x.kinematics.static_transforms(t0)
        if static:  # the fixed joints, once
            tf_static = channel(TF_STATIC_TOPIC, FRAME_TRANSFORMS_SCHEMA, LATCHED)
            w.add_message(tf_static, t0, orjson.dumps({"transforms": static}), t0)
        self._h = np.asarray(x.torque_constants, dtype=float)

    def cycles(self, start: int, rows: tuple[np.ndarray, ...],
               params: list[tuple[dict, int]] | tuple = ()) -> int:
        """Cycles ``start``, ``start + 1``, ...: ``rows`` = q, qdot, current, command, fault
        and q_d, one row of each array a cycle; ``params``,
        the gain changes ``(change, sequence)`` logged since the last block, each written
        just before its cycle's message (applied before that cycle's command), in the order
        given (those of later cycles after the block).

        Returns the cycle after the last one written: ``start + len(rows[0])``, or less when
        the stream had to use the output folder's reserve (the disk is full: the rest of the
        block is not written, the room left is the file's summary's)."""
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
        t0 = self._t0
        stream = self._stream
        guarded = hasattr(stream, "reserve_used")  # a ReserveFile (apac.telemetry.reserve)
        stop = start + len(ql)
        # each cycle's t = c Tc and log time round(t 1e9) + t0, the block's at once (the
        # same doubles: one IEEE product each; rint rounds half to even as round does)
        ts = np.arange(start, stop) * Tc
        times = zip(range(len(ql)), range(start, stop), ts.tolist(),
                    np.rint(ts * 1e9).astype(np.int64).tolist())
        for r, c, t, ns in times:
            while p < n_params and params[p][0]["cycle"] <= c:
                self.param(*params[p])
                p += 1
            ns += t0
            add(ch, ns, dumps({"cycle": c, "t": t, "joints": names, "q": ql[r], "qdot": qdot[r],
                               "current": curl[r], "q_d": qdl[r], "error": err[r],
                               "command": cmd[r], "fault": faults[r]}), ns, c)
            if x is not None:
                add(js, ns, dumps(joint_states(names, ql[r], qdot[r], effort[r], _stamp(ns))),
                    ns, c)
                if c % tf_every == 0:
                    add(tf, ns, dumps(
                        {"transforms": x.kinematics.moving_transforms(q[r], ns)}), ns, c)
            if guarded and stream.reserve_used:  # the disk is full: no more cycles
                stop = c + 1
                break
        for change, sequence in params[p:]:
            self.param(change, sequence)
        self._stream.flush()
        return stop

    def param(self, change: dict, sequence: int) -> None:
        """A live gain change on ``/apac/params`` (its channel opened with the first)."""
        w = self._writer
        if self._params is None:
            sid = w.register_schema(PARAMS_SCHEMA["title"], "jsonschema",
                                    json.dumps(PARAMS_SCHEMA).encode())
            self._params = w.register_channel(PARAMS_TOPIC, "json", sid)
        ns = int(round(change["cycle"] * self.control_period_s * 1e9)) + self._t0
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
        stop = self._encoder.cycles(start, tuple(a[start:stop] for a in arrays), params)
        full = disk_full(self._stream, stop)
        if full is not None:  # the reserve's room: the summary, then no more cycles
            self.close()
            raise DiskFull(full)

    def close(self) -> None:
        try:
            self._encoder.finish()
        finally:
            self._stream.close()

    def abort(self) -> None:
        with contextlib.suppress(OSError):  # what failed before is the error to report
            self._stream.close()
