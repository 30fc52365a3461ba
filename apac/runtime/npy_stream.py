"""A one-dimensional float64 ``.npy`` file written block by block as a run goes (the plant's
``cycle_latency_s.npy``): the process keeps none of it in memory, and the file is a valid
array of the samples written so far whenever its header was last written (at the start: no
sample; :meth:`NpyStream.close`: all of them)."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

_MAGIC = b"\x93NUMPY\x01\x00"  # format version 1.0
_HEADER_BYTES = 128  # magic, length, dict and padding: a multiple of 64, room for any count


def npy_header(count: int) -> bytes:
    """The fixed-size ``.npy`` header of ``count`` little-endian float64 samples."""
    text = f"{{'descr': '<f8', 'fortran_order': False, 'shape': ({int(count)},), }}"
    pad = _HEADER_BYTES - len(_MAGIC) - 2 - len(text) - 1
    if pad < 0:
        raise ValueError(f"count = {count}: too large for the header")
    body = (text + " " * pad + "\n").encode("latin1")
    return _MAGIC + struct.pack("<H", len(body)) + body


class NpyStream:
    """Append float64 blocks to ``path`` (``write``); :meth:`close` writes the final count.

    A write that fails (the disk, the folder) stops the stream: the file keeps the samples
    written before it, and :attr:`failed` says so.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.count = 0
        self.failed = False
        self._f = open(self.path, "wb")  # noqa: SIM115 - closed by close()
        self._f.write(npy_header(0))
        self._f.flush()

    def write(self, block: np.ndarray) -> None:
        """Append ``block`` (float64 samples, in order)."""
        if self.failed or self._f.closed:
            return
        try:
            self._f.write(np.ascontiguousarray(block, dtype="<f8").tobytes())
        except OSError:
            self.failed = True
            return
        self.count += len(block)

    def close(self) -> None:
        """Write the header of every sample written, and close the file."""
        if self._f.closed:
            return
        try:
            if not self.failed:
                self._f.flush()
            self._f.seek(0)
            self._f.write(npy_header(self.count))
        except OSError:
            self.failed = True
        finally:
            try:
                self._f.close()
            except OSError:
                self.failed = True
