"""The schema engine of the run configuration: the schema of a key (:class:`Field`), the schema
of a table derived from a settings dataclass (:func:`schema_of`), and the checks of a value and
of a table against them, each error one line naming the key and what is allowed."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import MISSING, dataclass, fields
from typing import Any

from contract.errors import InputError
from contract.settings import (
    MAGNITUDE,
    cut,
    describe,
    out_of_range,
    range_error,
    setting,
    spec_of,
)


class ConfigError(InputError):
    """A configuration error: one line naming the key and the allowed values (exit 2)."""


@dataclass(frozen=True)
class Field:
    """Schema of one config key."""

    kind: str  # float | int | bool | str | floats | table | any
    default: object = None
    minimum: float | None = None
    exclusive_minimum: float | None = None
    maximum: float | None = None
    choices: tuple = ()
    length: int | None = None
    optional: bool = False
    doc: str = ""

    def describe(self) -> str:
        """What is allowed, in words (:func:`contract.settings.describe`)."""
        return describe(self)


def _pos(default=None, **kw):
    return Field("float", default, exclusive_minimum=0.0, **kw)


def schema_of(cls, exclude: tuple[str, ...] = (), optional: bool = False) -> dict[str, Field]:
    """The TOML schema of a settings dataclass: one :class:`Field` per field declared with
    :func:`contract.settings.setting`, its default and allowed values taken from there (the
    one source of defaults).

    Parameters
    ----------
    cls : dataclass type
    exclude : tuple of str
        Fields that are not config keys.
    optional : bool
        Every key optional with default ``None`` (override tables such as ``[pd]``).
    """
    out = {}
    for f in fields(cls):
        sp = spec_of(f)
        if sp is None or f.name in exclude:
            continue
        default = None if optional or f.default is MISSING else f.default
        out[f.name] = Field(sp.kind, default, minimum=sp.minimum,
                            exclusive_minimum=sp.exclusive_minimum, maximum=sp.maximum,
                            choices=tuple(sp.choices), length=sp.length,
                            optional=optional or sp.optional, doc=sp.doc)
    return out


def like(cls, name: str, **kw):
    """A :func:`setting` with the default and the allowed values of ``cls.name`` (a value
    that appears in two places is declared once)."""
    f = next(f for f in fields(cls) if f.name == name)
    sp = spec_of(f)
    return setting(f.default, **{**{k: getattr(sp, k) for k in (
        "kind", "minimum", "exclusive_minimum", "maximum", "choices", "optional", "doc")}, **kw})



def _number(key: str, value: Any, spec: Field) -> Any:
    """A float key: an int or a float (not a bool), finite unless its default is inf."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(range_error(key, value, spec))
    try:
        value = float(value)
    except OverflowError:  # an integer beyond a float
        raise ConfigError(range_error(key, value, spec)) from None
    if math.isnan(value) or (math.isinf(value) and spec.default != math.inf):
        raise ConfigError(f"{range_error(key, value, spec)} (finite)")
    return value


def _numbers(key: str, value: Any, spec: Field) -> tuple[float, ...]:
    """A list of finite numbers (of ``spec.length`` when stated), as floats."""
    if not isinstance(value, (list, tuple)) or any(
            isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x)
            or abs(x) > MAGNITUDE for x in value):
        raise ConfigError(f"{range_error(key, value, spec)} (finite, within +-{MAGNITUDE:g})")
    if spec.length is not None and len(value) != spec.length:
        raise ConfigError(f"{key}: has {len(value)} numbers, must have {spec.length}")
    return tuple(float(x) for x in value)


def _of_type(*types: type) -> Callable[[str, Any, Field], Any]:
    """A key whose value must be one of ``types`` (a bool is no int)."""
    def check(key: str, value: Any, spec: Field) -> Any:
        if not isinstance(value, types) or (isinstance(value, bool) and bool not in types):
            raise ConfigError(range_error(key, value, spec))
        return value
    return check


_KINDS: dict[str, Callable[[str, Any, Field], Any]] = {
    "float": _number, "int": _of_type(int), "bool": _of_type(bool), "str": _of_type(str),
    "floats": _numbers, "table": _of_type(dict)}
"""The type check (and conversion) of a value of each kind of key."""


def _check_value(key: str, value: Any, spec: Field) -> Any:
    """``value`` checked against ``spec``: its type, then its declared choices or range
    (:func:`contract.settings.out_of_range`, the check of the settings dataclasses too)."""
    if value is None:
        if spec.optional:
            return None
        raise ConfigError(f"{key}: missing; must be {spec.describe()}")
    check = _KINDS.get(spec.kind)
    if check is not None:
        value = check(key, value, spec)
    if spec.kind not in ("floats", "table") and out_of_range(value, spec):
        raise ConfigError(range_error(key, value, spec))
    return value


def check_table(prefix: str, table: dict, schema: dict, fill_defaults: bool = True) -> dict:
    """Validate ``table`` against ``schema``; returns a new dict (defaults filled in)."""
    if not isinstance(table, dict):
        raise ConfigError(f"{prefix}: must be a table")
    unknown = [k for k in table if k not in schema]
    if unknown:
        name = cut(str(unknown[0]))
        where = f"{prefix}.{name}" if prefix else name
        raise ConfigError(f"{where}: unknown key; allowed: {', '.join(sorted(schema))}")
    out = {}
    for name, spec in schema.items():
        key = f"{prefix}.{name}" if prefix else name
        if name in table:
            out[name] = _check_value(key, table[name], spec)
        elif fill_defaults:
            if spec.default is None and not spec.optional:
                raise ConfigError(f"{key}: missing; must be {spec.describe()}")
            out[name] = spec.default
    return out

