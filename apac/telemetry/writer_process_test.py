"""The writer process: the inline writer's bytes, a killed run, a writer's errors, and the
choice between the two writers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader

from apac.config import load_config
from apac.runtime.inproc import run_inproc
from apac.telemetry import read_mcap_cycles
from tests.conftest import CONFIGS


def _rows(c: int) -> tuple:
    """Cycle ``c``'s rows: floats of every kind orjson writes (negative zero, subnormal,
    large, many digits) and fault bits."""
    x = math.sin(0.37 * c) * 10.0 ** (c % 7 - 3)
    q = [x, -0.0 if c % 5 == 0 else 1.0 / (c + 3)]
    qdot = [5e-324 * (c % 3), -x * 1e6]
    return q, qdot, [0.1 * c, -0.2], [x / 3.0, 1e300], [c % 4, 0], [0.5 * x, 0.25]


def _recorder(path, writer: str, cycles: int, extras=None, flush_cycles: int = 700):
    from apac.telemetry import RunRecorder

    return RunRecorder(["joint1", "joint2"], [], 0.00025, cycles, path, flush_cycles, extras,
                       writer=writer, create_time_ns=1_700_000_000_123_456_789)


def test_the_writer_process_writes_the_inline_writers_bytes(tmp_path):
    """``writer = "process"`` (the encoding in a forked process) and ``"inline"`` give the same
    file, byte for byte: extras (metadata, URDF, joint states, /tf), gain changes between
    blocks, a last partial block; the ``mcap`` reader and ``read_mcap_cycles`` read it."""
    from apac.telemetry import mcap_extras

    cfg = load_config(CONFIGS / "two_link.toml")
    extras = mcap_extras(cfg, ["torque", "torque"], "apac", "inproc", "lockstep")
    n = 5000
    files = {}
    for writer in ("inline", "process"):
        path = tmp_path / f"{writer}.mcap"
        rec = _recorder(path, writer, n, extras)
        for c in range(n):
            if c in (10, 1400, 4999):  # before, at and after block boundaries
                rec.record_param({"cycle": c, "joint": "joint2", "name": "K", "value": 0.5 * c})
            rec.record(*_rows(c)[:5], desired=_rows(c)[5])
        rec.record_param({"cycle": n, "joint": "joint1", "name": "Lambda", "value": 2.0})
        rec.close()
        files[writer] = path.read_bytes()
    assert files["process"] == files["inline"]  # though the blocks differ (256, 700 cycles)
    cycles = read_mcap_cycles(tmp_path / "process.mcap")
    assert [m["cycle"] for m in cycles] == list(range(n))
    for c in (0, 5, 1399, 4999):
        q, qdot, cur, cmd, fault, q_d = _rows(c)
        m = cycles[c]
        assert (m["q"], m["qdot"], m["current"], m["command"], m["fault"], m["q_d"]) \
            == (q, qdot, cur, cmd, fault, q_d)
        assert math.copysign(1.0, m["q"][1]) == math.copysign(1.0, q[1])
    with open(tmp_path / "process.mcap", "rb") as f:  # in the file's order
        msgs = [(ch.topic, json.loads(m.data))
                for _s, ch, m in make_reader(f).iter_messages(log_time_order=False)]
    topics = [t for t, _m in msgs]
    assert topics.count("/apac/params") == 4 and topics.count("/joint_states") == n
    # each gain change just before its cycle's messages (the last one after them all)
    after = [msgs[k + 1] for k, t in enumerate(topics) if t == "/apac/params"
             if k + 1 < len(msgs)]
    assert [(t, m["cycle"]) for t, m in after] == [("/apac/joints", 10), ("/apac/joints", 1400),
                                                   ("/apac/joints", 4999)]
    assert msgs[-1] == ("/apac/params", {"cycle": n, "joint": "joint1", "name": "Lambda",
                                         "value": 2.0})


def test_in_process_run_with_either_writer_gives_the_same_run(tmp_path):
    """The in-process run's metrics and every MCAP message are the same with either writer
    (at their simulated times: ``log_time = "sim"``; the wall clock's start differs from run
    to run)."""
    import dataclasses

    cfg = load_config(CONFIGS / "two_link.toml", duration_s=0.6)
    runs = {}
    for writer in ("inline", "process"):
        c = dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry,
                                                                    writer=writer,
                                                                    log_time="sim"))
        o = run_inproc(c, "apac", tmp_path / writer, progress=False, warn=lambda _: None)
        m = dict(o.metrics)
        for timed in ("wall_s", "real_time_factor", "phases_s", "loop_wall_clock_s"):
            m.pop(timed)
        with open(tmp_path / writer / "telemetry.mcap", "rb") as f:
            msgs = [(ch.topic, msg.log_time, msg.data)
                    for _s, ch, msg in make_reader(f).iter_messages()]
        runs[writer] = (m, msgs, o.recorder.q.copy(), o.recorder.desired().copy())
    (m1, msgs1, q1, qd1), (m2, msgs2, q2, qd2) = runs["inline"], runs["process"]
    assert m1 == m2 and msgs1 == msgs2 and len(msgs1) > 3 * cfg.cycles // 2
    assert np.array_equal(q1, q2) and np.array_equal(qd1, qd2)


_KILLED = """
import os, signal, sys
from apac.telemetry.writer_process_test import _recorder, _rows
rec = _recorder(sys.argv[1], "process", 10000, flush_cycles=1000)
for c in range(3500):
    rec.record(*_rows(c)[:5], desired=_rows(c)[5])
print(rec._sink.pid, flush=True)
while rec._sink.written < 3328:
    rec._sink._read(5.0)
os.kill(os.getpid(), signal.SIGKILL)
"""


@pytest.mark.system
def test_a_killed_run_leaves_what_its_writer_was_given_and_no_writer(tmp_path):
    """SIGKILL of the recording process: its writer process writes the rows it was given
    (handed over every 256 cycles: 3328 of the 3500 recorded; the rest is lost), without
    summary, and exits; ``read_mcap_stream`` and ``apac recover`` read the file record by
    record."""
    import contextlib
    import subprocess
    import sys
    import time

    from mcap.exceptions import EndOfFile
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    from apac.telemetry import read_mcap_stream, recover_mcap
    from tests.conftest import ROOT, alive

    path = tmp_path / "telemetry.mcap"
    proc = subprocess.run([sys.executable, "-c", _KILLED, str(path)], cwd=ROOT, timeout=120,
                          capture_output=True, text=True)
    assert proc.returncode == -9, proc.stderr
    writer = int(proc.stdout.split()[0])
    deadline = time.monotonic() + 30
    while alive(writer) and time.monotonic() < deadline:
        time.sleep(0.05)
    if alive(writer):  # pragma: no cover - a failure: do not leave it behind
        import os
        import signal

        os.kill(writer, signal.SIGKILL)
        pytest.fail(f"the writer process {writer} outlived its run")
    chunks = []
    with open(path, "rb") as f, contextlib.suppress(EndOfFile):  # no summary: cut short
        for r in StreamReader(f, emit_chunks=True).records:
            chunks += [r] if isinstance(r, Chunk) else []
    assert chunks and {c.compression for c in chunks} == {"zstd"}
    cycles = read_mcap_stream(path)
    assert [m["cycle"] for m in cycles] == list(range(3328))
    assert cycles[3327]["q"] == _rows(3327)[0]
    assert read_mcap_cycles(path) == cycles  # no footer: the stream reader
    assert recover_mcap(path, tmp_path / "recovered.mcap") == 3328
    assert read_mcap_cycles(tmp_path / "recovered.mcap") == cycles
    with open(tmp_path / "recovered.mcap", "rb") as f:  # complete, at the same log times
        reader = make_reader(f, validate_crcs=True)
        times = [m.log_time for _s, _c, m in reader.iter_messages()]
        assert {c.compression for c in reader.get_summary().chunk_indexes} == {"zstd"}
    t0 = 1_700_000_000_123_456_789  # the recorder's start: cycle 0's log time
    assert times == [t0 + round(c * 0.00025 * 1e9) for c in range(3328)]


def test_the_close_returns_with_the_file_whole_and_the_writer_is_reaped_after(tmp_path):
    """The close returns once the writer reports the file closed: its summary and every
    cycle are there; the writer's exit is reaped by a thread (no zombie is left, no wait in
    the close)."""
    import os

    from tests.conftest import wait_for

    rec = _recorder(tmp_path / "t.mcap", "process", 3000)
    pid = rec._sink.pid
    for c in range(3000):
        rec.record(*_rows(c)[:5], desired=_rows(c)[5])
    rec.close()
    with open(tmp_path / "t.mcap", "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == 3000
    assert [m["cycle"] for m in read_mcap_cycles(tmp_path / "t.mcap")] == list(range(3000))
    wait_for(lambda: not os.path.exists(f"/proc/{pid}"), 10, "the writer reaped")
    with pytest.raises(ChildProcessError):  # reaped already (by the recorder's thread)
        os.waitpid(pid, os.WNOHANG)


def test_a_writer_error_is_one_line_and_its_process_is_reaped():
    """The disk is full (``/dev/full``): a one-line RunError naming the file and the error,
    from the block after the writer failed or the close; the writer process is gone."""
    from apac.telemetry import RunError
    from tests.conftest import alive

    rec = _recorder("/dev/full", "process", 20000, flush_cycles=1000)
    pid = rec._sink.pid
    with pytest.raises(RunError) as err:
        for c in range(20000):
            rec.record(*_rows(c)[:5], desired=_rows(c)[5])
        rec.close()
    text = str(err.value)
    assert "\n" not in text and "/dev/full" in text and "No space left on device" in text
    assert not alive(pid)
    rec.close()  # idempotent after a failure


def test_a_writer_that_hangs_is_killed_and_fails_the_run(monkeypatch):
    """A writer that stops answering (SIGSTOP) fails the close after ``WRITER_TIMEOUT_S``
    instead of hanging it, and is killed."""
    import os
    import signal

    import apac.telemetry.writer_process as telemetry
    from tests.conftest import alive

    monkeypatch.setattr(telemetry, "WRITER_TIMEOUT_S", 0.5)
    rec = _recorder(os.devnull, "process", 3000, flush_cycles=1000)
    pid = rec._sink.pid
    os.kill(pid, signal.SIGSTOP)
    for c in range(3000):
        rec.record(*_rows(c)[:5], desired=_rows(c)[5])
    with pytest.raises(telemetry.RunError, match=r"no word in 0\.5 s \(killed\)"):
        rec.close()
    assert not alive(pid)


def test_no_process_to_be_had_writes_inline(tmp_path, monkeypatch):
    """When the writer process cannot be forked (EAGAIN), the recorder writes inline: the
    same file."""
    import os

    def no_fork():
        raise BlockingIOError(11, "Resource temporarily unavailable")

    files = []
    for k, patch in enumerate((False, True)):
        if patch:
            monkeypatch.setattr(os, "fork", no_fork)
        rec = _recorder(tmp_path / f"{k}.mcap", "process", 1000)
        assert rec.writer == ("inline" if patch else "process")
        for c in range(1000):
            rec.record(*_rows(c)[:5], desired=_rows(c)[5])
        rec.close()
        files.append((tmp_path / f"{k}.mcap").read_bytes())
    assert files[0] == files[1]


def test_auto_takes_a_writer_process_when_a_cpu_is_free(tmp_path, monkeypatch):
    import os

    from apac.telemetry import writer_for_host

    cases = [({0, 1}, "process"), ({0}, "inline"), ({0, 1, 2, 3}, "process")]
    for cpus, want in cases:
        monkeypatch.setattr(os, "sched_getaffinity", lambda _pid, c=cpus: c)
        assert writer_for_host() == want, cpus
        rec = _recorder(tmp_path / "auto.mcap", "auto", 10)
        assert rec.writer == want
        rec.close()
    assert _recorder(None, "auto", 10).writer is None  # no file: nothing to write


@pytest.mark.parametrize("compression", ["", "lz4", "zstd"])
def test_every_chunk_compression_reads_and_an_uncompressed_file_still_does(tmp_path,
                                                                           compression):
    """The chunk writer's files in each compression (``""``: the uncompressed files of
    earlier versions) are read by the ``mcap`` reader, CRCs checked, by ``read_mcap_cycles``
    and, without their summary, record by record."""
    from apac.telemetry import ChunkedWriter, read_mcap_stream
    from apac.telemetry.encoder import _Encoder

    path = tmp_path / "t.mcap"
    with open(path, "wb") as f:
        enc = _Encoder(f, ["joint1", "joint2"], 0.00025, None, 0, 0, compression)
        rows = [_rows(c) for c in range(3000)]
        arrays = tuple(np.array([r[k] for r in rows]) for k in (0, 1, 2, 3, 4, 5))
        enc.cycles(0, arrays)
        enc.finish()
    assert isinstance(enc._writer, ChunkedWriter)
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert {c.compression for c in reader.get_summary().chunk_indexes} == {compression}
        n = sum(1 for _ in reader.iter_messages())
    cycles = read_mcap_cycles(path)
    assert n == len(cycles) == 3000 and cycles[2999]["q"] == _rows(2999)[0]
    cut = path.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(cut[:cut.rindex(b"\x0f")])  # no summary, no footer
    assert read_mcap_stream(tmp_path / "cut.mcap")[:100] == cycles[:100]


def test_log_time_sim_starts_at_zero(tmp_path):
    """``log_time = "sim"``: the log times are the simulated times (from 0)."""
    from apac.telemetry import RunRecorder

    rec = RunRecorder(["joint1", "joint2"], [], 0.00025, 10, tmp_path / "t.mcap",
                      create_time_ns=1_700_000_000_000_000_000, log_time="sim")
    for c in range(10):
        rec.record(*_rows(c)[:5], desired=_rows(c)[5])
    rec.close()
    with open(tmp_path / "t.mcap", "rb") as f:
        times = [m.log_time for _s, _c, m in make_reader(f).iter_messages()]
    assert times == [round(c * 0.00025 * 1e9) for c in range(10)]
    with pytest.raises(ValueError, match="log_time = 'utc': must be one of wall, sim"):
        RunRecorder(["joint1"], [], 0.00025, 10, None, log_time="utc")
