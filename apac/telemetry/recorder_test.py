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

