"""A lean MCAP writer of compressed chunks (zstd by default), for the recorder's many small
messages."""

from __future__ import annotations

import struct
import zlib
from typing import Any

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
from mcap.writer import MCAP0_MAGIC

_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, times
_MESSAGE_FIELDS = 2 + 4 + 8 + 8
_message_head = _MESSAGE_HEAD.pack
_HEAD_BYTES = _MESSAGE_HEAD.size
_MESSAGE = int(Opcode.MESSAGE)
COMPRESSIONS = ("zstd", "lz4", "")
"""A chunk's ``compression`` (the MCAP spec's names; "": none)."""


def _compressor(compression: str) -> Any:
    """``bytes -> bytes`` of a chunk's records compressed as ``compression`` says."""
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdCompressor(level=1).compress
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.compress
    if compression == "":
        return bytes
    raise ValueError(f"compression = {compression!r}: must be one of zstd, lz4 or ''")


class ChunkedWriter:
    """A lean MCAP writer for the recorder's many small messages.

    The file is the one :class:`mcap.writer.Writer` writes (same records, chunks, message
    indexes and summary; read back by ``mcap``'s readers in ``apac/telemetry/``), but a
    message costs one ``struct.pack`` into the chunk buffer instead of the library's record
    builder (3.5 us a message, 30 % of a two-link run's wall time with the library's writer). Every
    record but the messages and their indexes is written by ``mcap.records``. Schemas and
    channels go into the data section before any chunk that uses them, so a file a killed run
    left without its summary is still read record by record (``read_mcap_stream``).

    Parameters
    ----------
    stream : binary file
        Open for writing (positions are counted here, not asked of the file).
    chunk_size : int
        A chunk is closed once its records (uncompressed) exceed this many bytes.
    compression : {"zstd", "lz4", ""}
        How a chunk's records are compressed (the spec's way: the chunk's ``compression``,
        its ``uncompressed_size`` and the CRC-32 of the uncompressed records); "": none.
        zstd (level 1: on these records smaller than level 3, and 3x faster) shrinks the
        two-link 4 s file from 11.4 MB to 3.1 MB for about 1.7 us a cycle.
    """

    def __init__(self, stream: Any, chunk_size: int = 256 * 1024,
                 compression: str = "zstd") -> None:
        self._compress = _compressor(compression)
        self._compression = compression
        self._f = stream
        self._pos = 0
        self._chunk_size = int(chunk_size)
        # the chunk being filled: its records' bytes, joined as it closes (a growing bytearray
        # was copied at every reallocation), and their length
        self._parts: list[bytes] = []
        self._size = 0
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

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        """A channel record; returns its id (1, 2, ...)."""
        channel = Channel(id=len(self._channels) + 1, topic=topic,
                          message_encoding=message_encoding, metadata=dict(metadata or {}),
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
        size = self._size
        index = self._index.get(channel_id)
        if index is None:
            index = self._index[channel_id] = []
        if not size:  # the chunk's first message (an empty chunk has an empty index)
            self._chunk_start = self._chunk_end = log_time
        elif log_time < self._chunk_start:
            self._chunk_start = log_time
        elif log_time > self._chunk_end:
            self._chunk_end = log_time
        index += (log_time, size)  # (counted in _counts as the chunk closes)
        parts = self._parts
        parts.append(_message_head(_MESSAGE, _MESSAGE_FIELDS + len(data), channel_id, sequence,
                                   log_time, publish_time))
        parts.append(data)
        self._size = size = size + _HEAD_BYTES + len(data)
        if size > self._chunk_size:
            self.close_chunk()

    def close_chunk(self) -> None:
        """Write the chunk being filled (if any) and its message indexes."""
        if not self._size:
            return
        data = b"".join(self._parts)
        counts = self._counts
        messages = 0
        for channel_id, entries in self._index.items():  # (log_time, offset) pairs, flat
            counts[channel_id] += len(entries) // 2
            messages += len(entries) // 2
        if self._messages == 0:
            self._start, self._end = self._chunk_start, self._chunk_end
        else:
            self._start = min(self._start, self._chunk_start)
            self._end = max(self._end, self._chunk_end)
        self._messages += messages
        start = self._pos
        packed = self._compress(data)
        length = self._record(Chunk(
            message_start_time=self._chunk_start, message_end_time=self._chunk_end,
            uncompressed_size=len(data), uncompressed_crc=zlib.crc32(data),
            compression=self._compression, data=packed))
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
            message_index_length=self._pos - index_start, compression=self._compression,
            compressed_size=len(packed), uncompressed_size=len(data)))
        self._parts = []
        self._size = 0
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
