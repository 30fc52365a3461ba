"""Declared settings: a dataclass field that also states its allowed values.

The objects that take parameters (gains, actuator, drive, loop timing, bus settings) are plain
frozen dataclasses in their own packages. Each field is declared with :func:`setting`, which
puts its default *and* its allowed range into the field, so that the configuration loader
(``apac.config``) derives the TOML schema, its checks, its error messages and its
documentation from the dataclasses: one source of defaults.

The declared range is also the one check of a value: :func:`check_ranges`, called by a
settings dataclass's ``__post_init__``, and the loader's own check of a TOML value use
:func:`out_of_range` and :func:`range_error`, so a value outside its range gives the same
one line wherever it comes from (``<field> = <value>: must be <allowed>``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

__all__ = ["MAGNITUDE", "SHOWN_CHARS", "Spec", "check_ranges", "cut", "describe", "out_of_range",
           "range_error", "setting", "shown", "spec_of"]

MAGNITUDE = 1e9
"""No setting is a physical quantity beyond +-1e9 in its own unit (s, Hz, deg, N m, ohm, ...):
a finite number outside it is out of range whatever its declared bounds (an infinite one is
the type check's business: only a setting whose default is infinite allows it)."""

SHOWN_CHARS = 60
"""An error line shows at most this many characters of the value it refuses."""


def cut(text: str, limit: int = SHOWN_CHARS) -> str:
    """``text`` cut to ``limit`` characters (``...`` marks the cut)."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


def shown(value: Any, limit: int = SHOWN_CHARS) -> str:
    """``repr(value)`` cut to ``limit`` characters: an error line names the value without
    echoing kilobytes of it."""
    return cut(repr(value), limit)


@dataclasses.dataclass(frozen=True)
class Spec:
    """What a setting allows.

    Attributes
    ----------
    kind : str
        ``float`` | ``int`` | ``bool`` | ``str`` | ``floats`` | ``table``.
    minimum, exclusive_minimum, maximum : float or None
        Bounds of a number (``>=``, ``>``, ``<=``).
    choices : tuple
        The allowed values of a string.
    optional : bool
        ``None`` (absent) is allowed.
    length : int or None
        ``floats``: the required number of values.
    doc : str
        One line for the generated documentation.
    """

    kind: str = "float"
    minimum: float | None = None
    exclusive_minimum: float | None = None
    maximum: float | None = None
    choices: tuple = ()
    optional: bool = False
    length: int | None = None
    doc: str = ""


def setting(default: Any = dataclasses.MISSING, *, kind: str | None = None, **spec: Any) -> Any:
    """A dataclass field with its allowed values (see :class:`Spec`).

    Parameters
    ----------
    default : optional
        The default value (omit for a required field).
    kind : str, optional
        Inferred from the default when omitted (``float`` for ``None``).
    **spec
        :class:`Spec` attributes: ``minimum``, ``exclusive_minimum``, ``maximum``,
        ``choices``, ``optional``, ``length``, ``doc``.

    Returns
    -------
    dataclasses.Field
    """
    if kind is None:
        kind = {bool: "bool", int: "int", float: "float", str: "str",
                tuple: "floats"}.get(type(default), "float")
    meta = {"spec": Spec(kind=kind, **spec)}
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def spec_of(f: dataclasses.Field) -> Spec | None:
    """The :class:`Spec` of a field declared with :func:`setting` (None otherwise)."""
    return f.metadata.get("spec")


_NOUNS = {"float": "a number", "int": "an integer", "bool": "true or false", "str": "a string",
          "table": "a table"}


def describe(spec: Any) -> str:
    """What ``spec`` allows, in words (``a number > 0``, ``one of 'a', 'b'``, ...).

    ``spec`` is a :class:`Spec`, or anything with its attributes (the loader's schema of a
    key)."""
    if spec.choices:
        return "one of " + ", ".join(repr(c) for c in spec.choices)
    noun = (f"a list of {spec.length or 'N'} numbers" if spec.kind == "floats"
            else _NOUNS.get(spec.kind, "a value"))
    parts = [f"{op} {bound:g}" for op, bound in ((">", spec.exclusive_minimum),
                                                 (">=", spec.minimum), ("<=", spec.maximum))
             if bound is not None]
    return noun + (" " + " and ".join(parts) if parts else "")


def out_of_range(value: Any, spec: Any) -> bool:
    """Whether ``value`` is outside the choices or the bounds that ``spec`` declares (NaN is
    outside every bound; a value that is not a number has no bounds to be outside)."""
    if spec.choices and value not in spec.choices:
        return True
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    lo, above, hi = spec.minimum, spec.exclusive_minimum, spec.maximum
    return ((lo is not None and not value >= lo) or (above is not None and not value > above)
            or (hi is not None and not value <= hi) or _too_large(value))


def _too_large(value: float) -> bool:
    return abs(value) > MAGNITUDE and not (isinstance(value, float) and math.isinf(value))


def range_error(name: str, value: Any, spec: Any) -> str:
    """The one line of a value outside its range: the field, the value (cut to
    :data:`SHOWN_CHARS`), what is allowed (and the bound of every physical value,
    :data:`MAGNITUDE`, when that is the one it breaks)."""
    allowed = describe(spec)
    if (not isinstance(value, bool) and isinstance(value, (int, float))
            and _too_large(value)):
        allowed += f" (every setting within +-{MAGNITUDE:g})"
    return f"{name} = {shown(value)}: must be {allowed}"


def check_ranges(obj: Any, error: type[Exception] = ValueError, prefix: str = "") -> None:
    """Check every field of the dataclass ``obj`` declared with :func:`setting` against its
    declared range (``None`` passes an optional field).

    Parameters
    ----------
    obj : dataclass instance
    error : exception type
        Raised with :func:`range_error`'s line for the first field outside its range.
    prefix : str
        Put before the field's name in the message (e.g. ``"drive."``).
    """
    for f in dataclasses.fields(obj):
        sp = spec_of(f)
        if sp is None:
            continue
        value = getattr(obj, f.name)
        if value is None and sp.optional:
            continue
        if out_of_range(value, sp):
            raise error(range_error(prefix + f.name, value, sp))
