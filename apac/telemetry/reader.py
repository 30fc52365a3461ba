"""Telemetry files read back: every ``/apac/joints`` message, also of a file a killed run
left without its summary (read record by record), and its recovery as a complete file."""

from __future__ import annotations

import json
from collections.abc import Iterator

import orjson
from mcap.writer import CompressionType, Writer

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
