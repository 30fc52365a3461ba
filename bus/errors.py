"""The bus's own errors (both are :class:`contract.ApacError`, so ``apac`` reports them in one
line with their exit code)."""

from __future__ import annotations

from contract.errors import DivergedError, InputError, RunError

__all__ = ["BusConfigError", "BusError", "BusDivergedError"]


class BusConfigError(InputError):
    """A bus setting that cannot work: an unknown interface, an overloaded CAN bus, more
    joints than the DBC declares (exit code 2, before anything starts)."""


class BusError(RunError):
    """The bus failed at run time: a port that cannot be opened, a peer that diverged
    (exit code 1)."""


class BusDivergedError(BusError, DivergedError):
    """A state the bus cannot carry (beyond float32 on CAN): the plant diverged (exit code 1,
    outcome ``diverged``)."""
