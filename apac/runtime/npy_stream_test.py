"""``cycle_latency_s.npy`` written block by block (``apac.runtime.npy_stream``)."""

from __future__ import annotations

import numpy as np
import pytest

from apac.runtime.npy_stream import NpyStream, npy_header


def test_blocks_read_back_as_one_array(tmp_path):
    p = tmp_path / "x.npy"
    s = NpyStream(p)
    assert np.load(p).shape == (0,)  # a valid, empty array from the start
    blocks = [np.random.default_rng(k).random(n) for k, n in enumerate((1, 4096, 0, 333))]
    for b in blocks:
        s.write(b)
    s.close()
    s.close()  # once
    got = np.load(p)
    assert got.dtype == np.float64 and np.array_equal(got, np.concatenate(blocks))


def test_the_header_has_one_size_for_any_count():
    sizes = {len(npy_header(n)) for n in (0, 1, 10**6, 10**15)}
    assert sizes == {128}
    with pytest.raises(ValueError):
        npy_header(10**80)


def test_a_failed_write_keeps_what_was_written(tmp_path):
    p = tmp_path / "x.npy"
    s = NpyStream(p)
    s.write(np.arange(5.0))

    class Full:
        closed = False

        def write(self, _b):
            raise OSError(28, "No space left on device")

    real, s._f = s._f, Full()  # noqa: SLF001 - the disk fills
    s.write(np.arange(3.0))
    s._f = real  # noqa: SLF001
    s.close()
    assert s.failed and np.array_equal(np.load(p), np.arange(5.0))
