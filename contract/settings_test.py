"""A setting's declared range is its one check: the same one line from a dataclass's
``__post_init__`` (``check_ranges``) as from the configuration loader."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from contract.settings import check_ranges, describe, out_of_range, setting, spec_of


class RangeError(ValueError):
    pass


@dataclass(frozen=True)
class Example:
    gain: float = setting(1.0, exclusive_minimum=0.0)
    rate: float = setting(0.0, minimum=0.0, maximum=2.0)
    count: int = setting(3, minimum=1, maximum=10)
    kind: str = setting("a", choices=("a", "b"))
    period: float | None = setting(None, exclusive_minimum=0.0, optional=True)
    flag: bool = setting(False)

    def __post_init__(self) -> None:
        check_ranges(self, RangeError, "example.")


def test_values_in_range_pass():
    Example()
    Example(gain=1e-9, rate=2.0, count=10, kind="b", period=0.5, flag=True)
    Example(gain=math.inf)  # no upper bound declared


@pytest.mark.parametrize("kw,line", [
    ({"gain": 0.0}, "example.gain = 0.0: must be a number > 0"),
    ({"gain": -1}, "example.gain = -1: must be a number > 0"),
    ({"gain": math.nan}, "example.gain = nan: must be a number > 0"),
    ({"rate": -0.5}, "example.rate = -0.5: must be a number >= 0 and <= 2"),
    ({"rate": 2.5}, "example.rate = 2.5: must be a number >= 0 and <= 2"),
    ({"rate": math.nan}, "example.rate = nan: must be a number >= 0 and <= 2"),
    ({"count": 0}, "example.count = 0: must be an integer >= 1 and <= 10"),
    ({"count": 11}, "example.count = 11: must be an integer >= 1 and <= 10"),
    ({"kind": "c"}, "example.kind = 'c': must be one of 'a', 'b'"),
    ({"period": 0.0}, "example.period = 0.0: must be a number > 0"),
])
def test_a_value_outside_its_range_is_one_line_naming_the_field_and_range(kw, line):
    with pytest.raises(RangeError) as e:
        Example(**kw)
    assert str(e.value) == line


def test_describe_and_out_of_range():
    fields = {f.name: spec_of(f) for f in Example.__dataclass_fields__.values()}
    assert describe(fields["rate"]) == "a number >= 0 and <= 2"
    assert describe(fields["flag"]) == "true or false"
    assert not out_of_range("text", fields["gain"])  # a type error is not a range's to say
    assert not out_of_range(True, fields["count"])
