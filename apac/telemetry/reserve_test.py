"""The telemetry file on a disk that fills: the folder's reserve is given up once, the file
keeps only whole writes, and the recorder ends with a readable MCAP of every cycle it says."""

import errno

import numpy as np
import pytest

from apac.metrics import RESERVE_BYTES, RESERVE_NAME
from joint_agent.trajectory import CosineReference

from .reader import read_mcap_cycles
from .recorder import RunRecorder
from .reserve import BUFFER_BYTES, DiskFull, ReserveFile


class _Disk:
    """A raw file on a disk with ``room`` bytes left (the reserve's bytes come back when it
    is removed); writes beyond fail with ENOSPC after a short write, as a file system does."""

    def __init__(self, raw, room: int, reserve) -> None:
        self.raw, self.room, self.reserve = raw, room, reserve
        self.had_reserve = reserve is not None and reserve.exists()
        self.closed = False

    def _free(self) -> int:
        back = RESERVE_BYTES if self.had_reserve and not self.reserve.exists() else 0
        return self.room + back - self.raw.tell()

    def write(self, data) -> int:
        free = self._free()
        if free <= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        return self.raw.write(bytes(data[:free]))

    def truncate(self, n):
        return self.raw.truncate(n)

    def seek(self, n):
        return self.raw.seek(n)

    def close(self):
        self.closed = True
        self.raw.close()


def _reserve_file(tmp_path, room: int, with_reserve: bool = True) -> ReserveFile:
    reserve = tmp_path / RESERVE_NAME
    if with_reserve:
        reserve.write_bytes(b"\0" * RESERVE_BYTES)
    f = ReserveFile(tmp_path / "t.bin", reserve if with_reserve else None)
    f._raw = _Disk(f._raw, room, reserve)
    return f


def test_a_full_disk_uses_the_reserve_once_and_keeps_whole_writes(tmp_path):
    f = _reserve_file(tmp_path, room=3 * BUFFER_BYTES + 100)
    for k in range(5):
        f.write(bytes([k]) * BUFFER_BYTES)  # the 4th write meets the full disk
    assert f.reserve_used and not (tmp_path / RESERVE_NAME).exists()
    f.close()
    data = (tmp_path / "t.bin").read_bytes()
    assert data == b"".join(bytes([k]) * BUFFER_BYTES for k in range(5))


def test_without_a_reserve_the_file_ends_at_its_last_whole_write(tmp_path):
    f = _reserve_file(tmp_path, room=2 * BUFFER_BYTES + 100, with_reserve=False)
    f.write(b"a" * BUFFER_BYTES)
    f.write(b"b" * BUFFER_BYTES)
    with pytest.raises(OSError) as e:
        f.write(b"c" * BUFFER_BYTES)
    assert e.value.errno == errno.ENOSPC
    f.close()
    assert (tmp_path / "t.bin").read_bytes() == b"a" * BUFFER_BYTES + b"b" * BUFFER_BYTES


@pytest.mark.parametrize("writer", ["inline", "process"])
def test_a_recorder_on_a_full_disk_ends_with_every_cycle_it_names(tmp_path, writer,
                                                                  monkeypatch):
    """The disk fills during the run: DiskFull names the cycles the MCAP holds, and the file
    is a finished MCAP (summary, footer) with exactly those cycles (a 12 KB file of 0 cycles
    was left, and the run ended with a traceback)."""
    import apac.telemetry.recorder as recorder_module

    room = 150_000
    real = recorder_module.ReserveFile

    def on_small_disk(path, reserve):
        f = real(path, reserve)
        f._raw = _Disk(f._raw, room, reserve)
        return f

    monkeypatch.setattr(recorder_module, "ReserveFile", on_small_disk)
    (tmp_path / RESERVE_NAME).write_bytes(b"\0" * RESERVE_BYTES)
    refs = [CosineReference(0.1, 1.0, 0.0, 0.0)] * 2
    cycles = 40_000
    rec = RunRecorder(["a", "b"], refs, 0.00025, cycles, tmp_path / "telemetry.mcap", 2000,
                      writer=writer)
    rng = np.random.default_rng(1)
    with pytest.raises(DiskFull) as e:
        for _ in range(cycles):
            rec.record(list(rng.random(2)), [0.2, 0.3], [0.1, 0.1], [0.5, 0.5], [0, 0])
        rec.close()
    rec.close()  # idempotent after the failure
    text = str(e.value)
    assert "\n" not in text and "the disk filled during the run" in text
    last = int(text.split("holds cycles 0 to ")[1].split(",")[0])
    msgs = read_mcap_cycles(tmp_path / "telemetry.mcap")
    assert last > 1000 and [m["cycle"] for m in msgs] == list(range(last + 1))
    from mcap.reader import make_reader
    with open(tmp_path / "telemetry.mcap", "rb") as fh:  # a finished file: its summary
        assert make_reader(fh).get_summary() is not None
