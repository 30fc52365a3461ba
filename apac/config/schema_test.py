"""The loader's check of a value says what the settings dataclass itself says."""

from __future__ import annotations

import pytest

from apac.config.schema import ConfigError, _check_value, schema_of
from contract.settings_test import Example, RangeError


def test_the_loader_says_the_same_line():
    schema = schema_of(Example)
    for name, value in (("gain", -1.0), ("rate", 3.0), ("count", 0), ("kind", "z")):
        with pytest.raises(ConfigError) as loader:
            _check_value(f"example.{name}", value, schema[name])
        with pytest.raises(RangeError) as dataclass_:
            Example(**{name: value})
        assert str(loader.value) == str(dataclass_.value)
