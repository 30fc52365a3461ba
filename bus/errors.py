"""The bus's own errors (both are :class:`contract.ApacError`, so ``apac`` reports them in one
line with their exit code)."""

from __future__ import annotations

from contract.errors import InputError, RunError

__all__ = ["BusConfigError", "BusError"]


class BusConfigError(InputError):
    """A bus setting that cannot work: an unknown interface, an overloaded CAN bus, more
    joints than the DBC declares (exit code 2, before anything starts)."""


class BusError(RunError):
    """The bus failed at run time: a port that cannot be opened, a peer that diverged
    (exit code 1)."""
