"""Actuator presets (``[actuator] preset = "<name>"``): motor + gear combinations from public
datasheets, in ``actuator_presets.toml`` beside this module, each value with its source."""

from __future__ import annotations

import tomllib
from functools import cache
from pathlib import Path

from .schema import ConfigError

PRESETS_FILE = Path(__file__).with_name("actuator_presets.toml")


@cache
def actuator_presets() -> dict[str, dict]:
    """The presets by name: the ``[actuator]`` keys each sets (``source`` left out)."""
    data = tomllib.loads(PRESETS_FILE.read_text())
    return {name: {k: v for k, v in table.items() if k != "source"}
            for name, table in data.items()}


def with_presets(key: str, *tables: dict) -> dict:
    """The actuator keys of ``tables`` (the schema's defaults, ``[actuator]``, then
    ``[joints.<j>.actuator]``), each table's ``preset`` expanded under that table's own keys
    (explicit keys override a preset; a later table's preset overrides an earlier table's
    keys). ``key`` names the joint's actuator in an error."""
    out: dict = {}
    for table in tables:
        table = dict(table)
        name = table.pop("preset", None)
        if name is not None:
            presets = actuator_presets()
            if name not in presets:
                raise ConfigError(f"{key}.preset = {name!r}: must be one of "
                                  f"{', '.join(repr(p) for p in presets)}")
            out.update(presets[name])
        out.update(table)
    return out
