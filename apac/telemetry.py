"""Per-cycle telemetry: in-memory arrays for metrics and plots, streamed to MCAP as the run goes.

MCAP with JSON schemas is what Foxglove Studio and PlotJuggler open. One message per control
cycle on topic ``/apac/joints`` (schema ``apac.JointsCycle``): ``cycle``, ``t``, and per-joint
lists ``q``, ``qdot``, ``current``, ``q_d``, ``error``, ``command``, ``fault``. Floats are
written in their shortest round-trip form (orjson), so the file is exact to the bit.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import orjson
from mcap.writer import CompressionType, Writer

TOPIC = "/apac/joints"
SCHEMA_NAME = "apac.JointsCycle"


def _schema(n: int) -> bytes:
    arr = {"type": "array", "items": {"type": "number"}, "minItems": n, "maxItems": n}
    iarr = {"type": "array", "items": {"type": "integer"}, "minItems": n, "maxItems": n}
    return json.dumps({
        "title": SCHEMA_NAME, "type": "object",
        "properties": {"cycle": {"type": "integer"}, "t": {"type": "number"},
                       "joints": {"type": "array", "items": {"type": "string"}},
                       "q": arr, "qdot": arr, "current": arr, "q_d": arr, "error": arr,
                       "command": arr, "fault": iarr},
        "required": ["cycle", "t", "q", "qdot", "current", "q_d", "error", "command", "fault"],
    }).encode()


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
    """

    def __init__(self, joint_names, references, control_period_s: float, cycles: int,
                 mcap_path=None, flush_cycles: int = 2000):
        n = len(joint_names)
        self.joint_names = list(joint_names)
        self.references = list(references)
        self.control_period_s = float(control_period_s)
        self.capacity = int(cycles)
        self.q = np.zeros((cycles, n))
        self.qdot = np.zeros((cycles, n))
        self.current = np.zeros((cycles, n))
        self.command = np.zeros((cycles, n))
        self.fault = np.zeros((cycles, n), dtype=np.int64)
        self.count = 0
        self._flushed = 0
        self.flush_cycles = int(flush_cycles)
        self._writer = None
        self._file = None
        if mcap_path is not None:
            Path(mcap_path).parent.mkdir(parents=True, exist_ok=True)
            self._file = open(mcap_path, "wb")  # noqa: SIM115 (closed in close())
            w = Writer(self._file, chunk_size=256 * 1024, compression=CompressionType.NONE)
            w.start(profile="", library="apac-bus")
            sid = w.register_schema(SCHEMA_NAME, "jsonschema", _schema(n))
            self._channel = w.register_channel(TOPIC, "json", sid)
            self._writer = w

    def record(self, q, qdot, current, command, fault, autoflush: bool = True) -> None:
        """Record the next cycle (measurements the controllers saw, commands they sent).

        With ``autoflush=False`` the owner calls :meth:`flush` (e.g. from another thread:
        rows below ``count`` are complete, the arrays never move)."""
        c = self.count
        self.q[c] = q
        self.qdot[c] = qdot
        self.current[c] = current
        self.command[c] = command
        self.fault[c] = fault
        self.count = c + 1
        if autoflush and self._writer is not None and \
                self.count - self._flushed >= self.flush_cycles:
            self.flush()

    def pending(self) -> int:
        """Cycles recorded but not yet written."""
        return self.count - self._flushed if self._writer is not None else 0

    def desired(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """``q_d`` of cycles ``start .. stop-1`` (rows) for every joint (columns)."""
        stop = self.count if stop is None else stop
        Tc = self.control_period_s
        out = np.empty((stop - start, len(self.references)))
        for r, c in enumerate(range(start, stop)):
            t = c * Tc
            out[r] = [ref.sample(t)[0] for ref in self.references]
        return out

    def flush(self, max_cycles: int | None = None) -> None:
        """Write the cycles recorded since the last flush (at most ``max_cycles`` of them: a
        real-time loop writes a few per cycle, in its slack, instead of stalling)."""
        start, stop = self._flushed, self.count
        if max_cycles is not None:
            stop = min(stop, start + max_cycles)
        if self._writer is None or start >= stop:
            return
        qd = self.desired(start, stop)
        q = self.q[start:stop]
        err = q - qd
        qdot, cur = self.qdot[start:stop], self.current[start:stop]
        cmd, fault = self.command[start:stop], self.fault[start:stop]
        Tc = self.control_period_s
        names = self.joint_names
        add = self._writer.add_message
        ch = self._channel
        dumps = orjson.dumps
        opt = orjson.OPT_SERIALIZE_NUMPY
        for r in range(stop - start):
            c = start + r
            t = c * Tc
            ns = int(round(t * 1e9))
            add(ch, ns, dumps({"cycle": c, "t": t, "joints": names, "q": q[r], "qdot": qdot[r],
                               "current": cur[r], "q_d": qd[r], "error": err[r],
                               "command": cmd[r], "fault": fault[r]}, option=opt), ns,
                sequence=c)
        self._flushed = stop
        assert self._file is not None  # open while there is a writer
        self._file.flush()

    def close(self) -> None:
        """Flush and finish the MCAP file (idempotent)."""
        if self._writer is not None:
            self.flush()
            self._writer.finish()
            assert self._file is not None  # open while there is a writer
            self._file.close()
            self._writer = None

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
