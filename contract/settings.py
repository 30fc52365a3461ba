"""Declared settings: a dataclass field that also states its allowed values.

The objects that take parameters (gains, actuator, drive, loop timing, bus settings) are plain
frozen dataclasses in their own packages. Each field is declared with :func:`setting`, which
puts its default *and* its allowed range into the field, so that the configuration loader
(``apac.config``) derives the TOML schema, its checks, its error messages and its
documentation from the dataclasses: one source of defaults.
"""

from __future__ import annotations

import dataclasses
from typing import Any

__all__ = ["Spec", "setting", "spec_of"]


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
