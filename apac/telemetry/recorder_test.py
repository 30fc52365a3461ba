"""The recorder's rows: ``q_d`` handed over by the caller or sampled here, the same."""

from __future__ import annotations

import numpy as np


def test_q_d_given_to_record_equals_the_sampled_reference():
    """``record(desired=...)`` (the in-process run hands over each core's q_d) gives the same
    rows as sampling the references in the recorder, also when it starts late or stops."""
    from apac.telemetry import RunRecorder
    from joint_agent.trajectory import CosineReference

    refs = [CosineReference(0.5, 1.0), CosineReference(0.8, 1.0, phase_rad=0.3)]
    tc, n = 0.00025, 700
    plain = RunRecorder(["a", "b"], refs, tc, n)
    given = RunRecorder(["a", "b"], refs, tc, n)  # every cycle but the last 50
    late = RunRecorder(["a", "b"], refs, tc, n)  # from cycle 10 on: not a prefix, ignored
    for c in range(n):
        row = [0.001 * c, -0.002 * c]
        plain.record(row, row, row, row, [0, 0])
        q_d = [r.sample(c * tc)[0] for r in refs]
        given.record(row, row, row, row, [0, 0], desired=q_d if c < n - 50 else None,
                     autoflush=c % 3 != 0)
        late.record(row, row, row, row, [0, 0], desired=q_d if c >= 10 else None)
    for rec in (given, late):
        assert np.array_equal(rec.desired(), plain.desired())
        assert np.array_equal(rec.errors(), plain.errors())
        assert np.array_equal(rec.q[:n], plain.q[:n]) and rec.count == plain.count == n



def _streamed_and_kept(tmp_path, cycles, recorded, autoflush):
    """A streamed recorder (rows let go once written) and a kept one, fed the same random
    rows (velocities large enough that some errors pass the bound)."""
    from apac.telemetry import RunRecorder
    from apac.telemetry.recorder import _CHUNK_ROWS
    from joint_agent.trajectory import CosineReference

    refs = [CosineReference(0.5, 1.0), CosineReference(0.8, 1.0, phase_rad=0.3)]
    tc, bounds = 0.00025, [0.05, 0.02]
    streamed = RunRecorder(["a", "b"], refs, tc, cycles, tmp_path / "s.mcap", 500,
                           create_time_ns=0, bounds=bounds)
    kept = RunRecorder(["a", "b"], refs, tc, cycles, tmp_path / "k.mcap", 500,
                       create_time_ns=0)
    rng = np.random.default_rng(cycles)
    most = 0
    for c in range(recorded):
        q = [r.sample(c * tc)[0] + e for r, e in zip(refs, rng.normal(0.0, 0.01, 2))]
        row = rng.normal(0.0, 1.0, 2).tolist()
        for rec in (streamed, kept):
            rec.record(q, row, row[::-1], row, [0, 0], autoflush=autoflush)
            if not autoflush and rec.pending() >= 500:
                rec.flush()
        most = max(most, len(streamed._q._chunks))
    for rec in (streamed, kept):
        rec.close()
    assert most <= 2 and most * _CHUNK_ROWS < recorded  # memory: blocks, not the run
    return streamed, kept, bounds


def test_a_streamed_recorder_keeps_no_rows_and_gives_the_kept_figures(tmp_path):
    """The plant's recorder: its figures equal those of the arrays of the whole run, for a
    complete run (statistics kept as it wrote) and one that ended short (its second half
    read back from its side file); the MCAP is the same bytes, the side file has no name."""
    # 12,000 cycles: three chunks of rows if they were kept (the streamed one holds at most
    # two); the short run past the half (its second half from the side file)
    for recorded, autoflush in ((12000, False), (12000, True), (8801, False)):
        streamed, kept, bounds = _streamed_and_kept(tmp_path, 12000, recorded, autoflush)
        s, k = streamed.statistics(bounds), kept.statistics(bounds)
        assert s.count == k.count == recorded
        for name, value in vars(k).items():
            assert np.array_equal(getattr(s, name), value), (recorded, name)
        assert s.tracking_summary() == k.tracking_summary()
        assert (tmp_path / "s.mcap").read_bytes() == (tmp_path / "k.mcap").read_bytes()
        assert list(s.first_over) != [-1, -1]  # the bounds were crossed: first cycles compared
        assert sorted(p.name for p in tmp_path.iterdir()) == ["k.mcap", "s.mcap"]


def test_a_streamed_short_run_without_its_errors_has_no_rms(tmp_path):
    """A run that ended short reads its second half back from its side file: when that
    could not be kept (a full disk), its rms is NaN (unknown), never one of fewer cycles;
    the other figures stay."""
    import math

    streamed, kept, bounds = _streamed_and_kept(tmp_path, 12000, 8801, False)
    streamed._drop_errors_file()
    s, k = streamed.statistics(bounds), kept.statistics(bounds)
    assert all(math.isnan(x) for x in s.tracking_summary()["rms_error_rad"])
    assert s.tracking_summary()["max_error_rad"] == k.tracking_summary()["max_error_rad"]
    assert list(s.first_over) == list(k.first_over)
