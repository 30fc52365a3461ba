"""Telemetry files read back: every ``/apac/joints`` message, also of a file a killed run
left without its summary (read record by record), and its recovery as a complete file."""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator

import orjson
from mcap.opcode import Opcode
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

from .schemas import SCHEMA_NAME, TOPIC, _schema


def _decode(data: bytes) -> dict:
    """One message (orjson: a quarter of ``json``'s time, the same floats; the encoder
    writes non-finite numbers as null, ``json`` reads another writer's NaN)."""
    try:
        return orjson.loads(data)
    except orjson.JSONDecodeError:
        return json.loads(data)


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
                out.append(_decode(message.data))
    except Exception:  # noqa: BLE001 - no footer / truncated: the tolerant stream reader
        return read_mcap_stream(path)
    return out


_MAGIC = MCAP0_MAGIC
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_CHANNEL, _MESSAGE, _CHUNK, _DATA_END = (int(Opcode.CHANNEL), int(Opcode.MESSAGE),
                                         int(Opcode.CHUNK), int(Opcode.DATA_END))
_MESSAGE_HEAD = 2 + 4 + 8 + 8  # channel id, sequence, log time, publish time


def _decompressor(compression: str):
    """``(data, size) -> bytes`` of a chunk's records (None: a compression not known here)."""
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress
    if compression == "lz4":
        import lz4.frame

        return lambda data, _size: lz4.frame.decompress(data)
    if compression == "":
        return lambda data, _size: data
    return None


class _Walk:
    """Where a walk over a file's records stopped: ``known`` (False: a record this reader
    does not know how to read), ``consumed`` (bytes of complete records read), ``ended``
    (the data section's end was reached)."""

    __slots__ = ("consumed", "ended", "known")

    def __init__(self) -> None:
        self.known, self.consumed, self.ended = True, 0, False


def _walk(buf, channels: set[int], out: list[dict], chunks: bool) -> _Walk:
    """The ``/apac/joints`` messages of the records in ``buf`` (the data section, or a
    chunk's records) appended to ``out``, in the order written, up to the first incomplete
    record (a killed writer's, or one still being written) or the data's end."""
    w = _Walk()
    pos, end = 0, len(buf)
    while pos + 9 <= end:
        op = buf[pos]
        body = pos + 9
        stop = body + _U64.unpack_from(buf, pos + 1)[0]
        if stop > end:
            break  # cut short: what came before is kept
        if op == _MESSAGE:
            if _U16.unpack_from(buf, body)[0] in channels:
                out.append(_decode(bytes(buf[body + _MESSAGE_HEAD:stop])))
        elif op == _CHANNEL:
            size = _U32.unpack_from(buf, body + 4)[0]
            if bytes(buf[body + 8:body + 8 + size]) == TOPIC.encode():
                channels.add(_U16.unpack_from(buf, body)[0])
        elif op == _CHUNK and chunks:
            if not _chunk(buf, body, stop, channels, out):
                w.known = False
                return w
        elif op == _DATA_END:
            w.ended = True
            w.consumed = stop
            return w
        pos = w.consumed = stop
    return w


def _chunk(buf, body: int, end: int, channels: set[int], out: list[dict]) -> bool:
    size = _U64.unpack_from(buf, body + 16)[0]
    at = body + 28  # past the start and end times, the uncompressed size and its CRC
    name_len = _U32.unpack_from(buf, at)[0]
    decompress = _decompressor(bytes(buf[at + 4:at + 4 + name_len]).decode())
    at += 4 + name_len
    records_len = _U64.unpack_from(buf, at)[0]
    if decompress is None or at + 8 + records_len > end:
        return False
    records = decompress(bytes(buf[at + 8:at + 8 + records_len]), size)
    inner = _walk(memoryview(records), channels, out, chunks=False)
    return inner.known and inner.consumed == len(records)


def read_cycles_fast(path) -> list[dict]:
    """The ``/apac/joints`` messages of an MCAP file in the order written, read straight from
    its records (no summary, no reordering: half the ``mcap`` library reader's time on
    the files ``ChunkedWriter`` writes, whose order is the cycles'); a file cut short is
    read up to its last complete record, as :func:`read_mcap_stream` does. Anything this
    reader does not know (another magic, a compression, a chunk that does not decompress)
    is read by :func:`read_mcap_cycles`."""
    with open(path, "rb") as f:
        data = f.read()
    out: list[dict] = []
    try:
        if data.startswith(_MAGIC) and _walk(memoryview(data)[len(_MAGIC):], set(), out,
                                            chunks=True).known:
            return out
    except Exception:  # noqa: BLE001,S110 - e.g. a chunk that does not decompress: the library's
        pass
    return read_mcap_cycles(path)


class TelemetryTail:
    """The ``/apac/joints`` messages of a telemetry file read while its writer still writes
    it (:meth:`poll`, e.g. by ``apac run``'s supervisor, idle during a lockstep loop), the
    complete records each time; :meth:`cycles` once the writer has closed it. The file is
    only ever appended to (``ChunkedWriter`` counts its positions, it never seeks)."""

    def __init__(self, path) -> None:
        self.path = path
        self._pos = 0  # the file's bytes read, up to the last complete record
        self._channels: set[int] = set()
        self._out: list[dict] = []
        self._usable = True
        self._ended = False

    def poll(self) -> None:
        """Read the records completed since the last call (nothing if the file is not
        there yet)."""
        if not self._usable or self._ended:
            return
        try:
            with open(self.path, "rb") as f:
                if self._pos == 0:
                    head = f.read(len(_MAGIC))
                    if len(head) < len(_MAGIC):
                        return
                    if head != _MAGIC:
                        self._usable = False
                        return
                    self._pos = len(_MAGIC)
                f.seek(self._pos)
                data = f.read()
        except FileNotFoundError:
            return
        except OSError:  # unreadable now: read whole at the end (or not at all)
            self._usable = False
            return
        try:
            w = _walk(memoryview(data), self._channels, self._out, chunks=True)
        except Exception:  # noqa: BLE001 - not ours to read as it goes: read at the end
            w = _Walk()
            w.known = False
        self._usable, self._ended = w.known, w.ended
        self._pos += w.consumed

    @property
    def messages(self) -> list[dict]:
        """The messages read so far (complete records only), in the order written."""
        return self._out

    def cycles(self) -> list[dict] | None:
        """Every message of the closed file, in the order written; None when it is not a
        file this reader read to its end (read it whole instead)."""
        self.poll()
        return self._out if self._usable and self._ended else None


def iter_mcap_cycles(path) -> Iterator[dict]:
    """The ``/apac/joints`` messages of an MCAP file one at a time, in the order written,
    record by record up to the first incomplete one (memory: one chunk at a time)."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    channels: set[int] = set()
    with open(path, "rb") as f:
        records = iter(StreamReader(f, record_size_limit=64 * 1024 * 1024).records)
        while True:
            try:
                record = next(records)
            except Exception:  # noqa: BLE001 - the end, or of what a dead writer left
                return
            if isinstance(record, Channel) and record.topic == TOPIC:
                channels.add(record.id)
            elif isinstance(record, Message) and record.channel_id in channels:
                yield _decode(record.data)


def read_mcap_stream(path) -> list[dict]:
    """The ``/apac/joints`` messages of an MCAP file read as a stream, record by record,
    stopping at the first incomplete or unreadable record (a file without footer); the
    chunks compressed or not."""
    return [m for _t, m in _stream_cycles(path)]


def _stream_cycles(path) -> list[tuple[int, dict]]:
    """``(log time, message)`` of every ``/apac/joints`` message :func:`read_mcap_stream`
    reads."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    out: list[tuple[int, dict]] = []
    channels: set[int] = set()
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, record_size_limit=64 * 1024 * 1024).records:
                if isinstance(record, Channel) and record.topic == TOPIC:
                    channels.add(record.id)
                elif isinstance(record, Message) and record.channel_id in channels:
                    out.append((record.log_time, _decode(record.data)))
        except Exception:  # noqa: BLE001,S110 - the end of what a dead writer left
            pass
    return out


def recover_mcap(src, dst) -> int:
    """``apac recover``: rewrite what is readable of a telemetry file without footer (a
    killed run) as a complete, zstd-compressed MCAP file ``dst`` (each message at its log
    time); returns the number of cycles kept."""
    cycles = _stream_cycles(src)
    names = cycles[0][1]["joints"] if cycles else []
    with open(dst, "wb") as f:
        w = Writer(f, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
        w.start(profile="", library="apac-bus recover")
        sid = w.register_schema(SCHEMA_NAME, "jsonschema", _schema(len(names)))
        ch = w.register_channel(TOPIC, "json", sid)
        for ns, m in cycles:
            w.add_message(ch, ns, orjson.dumps(m), ns, sequence=m["cycle"])
        w.finish()
    return len(cycles)
