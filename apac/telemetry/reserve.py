"""The telemetry file of a run whose disk may fill: the output folder's reserve (a file of
``apac.metrics.RESERVE_BYTES`` the run keeps there) is given up once, at the first
``ENOSPC``, so that what was recorded up to then, the file's summary and ``metrics.json`` are
still written (:class:`ReserveFile`)."""

from __future__ import annotations

import contextlib
import errno
import os
from pathlib import Path

from contract.errors import RunError

BUFFER_BYTES = 64 * 1024
"""Bytes gathered before a write to the file (the encoder writes many small records)."""


class DiskFull(RunError):  # noqa: N818 - reads as what happened
    """The disk filled during the run: the telemetry holds every cycle before (one line)."""


class ReserveFile:
    """A binary file for the MCAP encoder; a write that finds the disk full is undone (the
    file truncated to its last complete write), the folder's reserve removed, and the write
    made again, once. :attr:`reserve_used` then tells the writer to finish the file (its
    summary and footer fit in the reserve's room) and stop.

    Parameters
    ----------
    path : path-like
        The file (created, truncated).
    reserve : path-like or None
        The output folder's reserve file; None: no reserve (a full disk fails the write).
    """

    def __init__(self, path: str | os.PathLike[str], reserve: str | os.PathLike[str] | None
                 ) -> None:
        self.name = str(path)
        self._raw = open(path, "wb", buffering=0)  # noqa: SIM115 - closed by close()
        self._reserve = None if reserve is None else Path(reserve)
        self._buf = bytearray()
        self._good = 0  # bytes of the file written whole
        self.reserve_used = False

    def write(self, data: bytes | bytearray | memoryview) -> int:
        self._buf += data
        if len(self._buf) >= BUFFER_BYTES:
            self._drain()
        return len(data)

    def flush(self) -> None:
        self._drain()

    def tell(self) -> int:
        return self._good + len(self._buf)

    @property
    def closed(self) -> bool:
        return self._raw.closed

    def close(self) -> None:
        if self._raw.closed:
            return
        try:
            self._drain()
        finally:
            self._raw.close()

    def _put(self, data: bytearray) -> None:
        done = self._raw.write(data) or 0  # (no memoryview held: the buffer stays resizable)
        while done < len(data):
            done += self._raw.write(data[done:]) or 0

    def _drain(self) -> None:
        if not self._buf:
            return
        try:
            self._put(self._buf)
        except OSError as exc:
            self._undo()
            if (exc.errno != errno.ENOSPC or self.reserve_used or self._reserve is None
                    or not self._reserve.exists()):
                self._buf.clear()  # given up: the file ends at its last complete write
                raise
            self.reserve_used = True
            self._reserve.unlink()
            try:
                self._put(self._buf)
            except OSError:  # the reserve's room was not enough
                self._undo()
                self._buf.clear()
                raise
        self._good += len(self._buf)
        self._buf.clear()

    def _undo(self) -> None:
        """Cut the file back to its last complete write (a reader sees whole records)."""
        with contextlib.suppress(OSError):
            self._raw.truncate(self._good)
            self._raw.seek(self._good)


def disk_full(stream: object, stop: int) -> str | None:
    """The one line of a telemetry file whose writer used the reserve (None otherwise): the
    writer has then finished the file with the cycles below ``stop``."""
    if not getattr(stream, "reserve_used", False):
        return None
    name = getattr(stream, "name", "telemetry.mcap")
    return (f"the disk filled during the run: {name} holds cycles 0 to {stop - 1}, "
            f"finished in the output folder's reserve")
