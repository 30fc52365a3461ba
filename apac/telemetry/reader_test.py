"""The telemetry read straight from its records (``read_cycles_fast``) gives what ``mcap``'s
readers give: for a complete file, a file cut anywhere, every compression, and the library's
own writer's layout (channels inside chunks)."""

from __future__ import annotations

import orjson
import pytest
from mcap.writer import CompressionType, Writer

from . import reader
from .reader import TelemetryTail, read_cycles_fast, read_mcap_cycles, read_mcap_stream
from .recorder import RunRecorder
from .schemas import SCHEMA_NAME, TOPIC, _schema


class _Still:
    kind = "still"

    def sample(self, t):
        return 0.1 * t, 0.1, 0.0


def _recorded(tmp_path, cycles=3000):
    """A streamed recorder's file (``ChunkedWriter``: zstd, several chunks)."""
    path = tmp_path / "run.mcap"
    rec = RunRecorder(["a", "b"], [_Still(), _Still()], 1e-3, cycles, path, 200)
    for c in range(cycles):
        rec.record([0.001 * c, -0.002 * c], [0.1, 0.2], [0.0, 0.5], [c * 1e-4, 2.0], [0, 0])
    rec.close()
    return path


def _no_fallback(monkeypatch):
    def refuse(path):
        raise AssertionError("read by the library's reader")

    monkeypatch.setattr(reader, "read_mcap_cycles", refuse)


def test_a_complete_file_reads_as_the_library_reads_it(tmp_path, monkeypatch):
    path = _recorded(tmp_path)
    expected = read_mcap_cycles(path)
    _no_fallback(monkeypatch)
    got = read_cycles_fast(path)
    assert len(got) == 3000 and [m["cycle"] for m in got] == list(range(3000))
    assert got == expected


@pytest.mark.parametrize("fraction", [0.0, 0.1, 0.37, 0.5, 0.83, 0.999])
def test_a_file_cut_short_reads_up_to_its_last_complete_record(tmp_path, fraction):
    data = _recorded(tmp_path).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(fraction * len(data))])
    assert read_cycles_fast(cut) == read_mcap_stream(cut) == read_mcap_cycles(cut)


@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.LZ4,
                                         CompressionType.NONE])
def test_the_librarys_own_files_read_alike(tmp_path, compression, monkeypatch):
    path = tmp_path / "lib.mcap"
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=4096, compression=compression)
        w.start(profile="", library="test")
        other = w.register_channel("/other", "json", w.register_schema("o", "jsonschema", b"{}"))
        ch = w.register_channel(TOPIC, "json", w.register_schema(SCHEMA_NAME, "jsonschema",
                                                                 _schema(1)))
        for c in range(500):
            w.add_message(other, c, orjson.dumps({"x": c}), c)
            w.add_message(ch, c, orjson.dumps({"cycle": c, "q": [c * 0.5]}), c, sequence=c)
        w.finish()
    expected = read_mcap_cycles(path)
    _no_fallback(monkeypatch)
    got = read_cycles_fast(path)
    assert [m["cycle"] for m in got] == list(range(500)) and got == expected


def test_what_is_not_mcap_goes_to_the_librarys_reader(tmp_path):
    path = tmp_path / "not.mcap"
    path.write_bytes(b"not an mcap file at all")
    assert read_cycles_fast(path) == read_mcap_cycles(path) == []


def test_a_file_read_as_it_grows_gives_the_whole_files_messages(tmp_path):
    """The tail reads the records completed between polls (a poll may see a record half
    written); once the file is closed it has every message, in order."""
    data = _recorded(tmp_path).read_bytes()
    growing = tmp_path / "growing.mcap"
    tail = TelemetryTail(growing)
    tail.poll()  # not there yet
    with open(growing, "wb") as f:
        for cut in range(0, len(data), 7919):  # a prime: records cut anywhere
            f.write(data[f.tell():cut])
            f.flush()
            tail.poll()
            if cut < len(data) // 2:
                assert tail.cycles() is None  # its data section is not ended yet
        f.write(data[f.tell():])
    got = tail.cycles()
    assert got is not None and got == read_mcap_cycles(growing)


def test_a_file_without_its_end_or_not_mcap_is_left_to_the_whole_read(tmp_path):
    data = _recorded(tmp_path).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    assert TelemetryTail(cut).cycles() is None
    other = tmp_path / "other.mcap"
    other.write_bytes(b"not an mcap file at all")
    assert TelemetryTail(other).cycles() is None


def test_a_file_that_cannot_be_read_as_it_grows_is_left_to_the_whole_read(tmp_path):
    folder = tmp_path / "a folder, not a file"
    folder.mkdir()
    tail = TelemetryTail(folder)
    tail.poll()  # IsADirectoryError: no exception out of the supervisor's watch
    assert tail.cycles() is None
