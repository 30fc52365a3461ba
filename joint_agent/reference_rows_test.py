"""The compiled reference rows equal each reference's ``sample`` to the bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from .reference_rows import block_sampler
from .trajectory import CosineReference, PeriodicSplineReference, QuinticReference

REFERENCES = [
    CosineReference(math.radians(30), 1.0),
    CosineReference(math.radians(-5), 2.0, math.radians(-2)),
    CosineReference(0.7, 0.37, -0.2, phase_rad=1.1),
    QuinticReference(0.1, -0.6, 1.3, start_time_s=0.4),
    QuinticReference(-0.3, 0.9, 0.05),
    PeriodicSplineReference([0.0, 0.3, -0.1, 0.25, -0.4, 0.05, 0.1], 1.0),
    PeriodicSplineReference([0.2, -0.5, 0.4], 0.7, start_time_s=0.15),
]


@pytest.mark.parametrize("ref", REFERENCES, ids=lambda r: r.kind)
@pytest.mark.parametrize("Tc", [0.00025, 0.001, 0.0003])
def test_the_rows_are_the_references_samples_to_the_bit(ref, Tc: float) -> None:
    """Blocks of 64 from several starts (including well past the first period and past the
    quintic's end), every value's bits equal to ``sample(c * Tc)``'s."""
    fill = block_sampler(ref, Tc)
    assert fill is not None
    block = np.full((64, 18), np.nan)  # a row wider than 3: the rest is left alone
    for start in (0, 1, 63, 4000, 12345, 60000):
        fill(block, 64, start)
        want = np.array([ref.sample(c * Tc) for c in range(start, start + 64)])
        assert block[:, :3].tobytes() == want.tobytes()
        assert np.isnan(block[:, 3:]).all()
    fill(block, 5, 7)  # a short block writes its rows only
    assert block[:5, :3].tobytes() == np.array([ref.sample(c * Tc)
                                                for c in range(7, 12)]).tobytes()


def test_other_references_are_sampled_in_python() -> None:
    """A subclass (its own ``sample``) or another object has no compiled rows."""
    class _Shifted(CosineReference):
        def sample(self, t: float) -> tuple[float, float, float]:
            q, v, a = super().sample(t)
            return q + 1.0, v, a

    assert block_sampler(_Shifted(0.1, 1.0), 0.001) is None
    assert block_sampler(object(), 0.001) is None
