"""Actuator-mode selection from a drive's advertised capabilities (``docs/DESIGN.md`` section 2).

| drive kind | servable agent modes | ``auto`` picks |
|---|---|---|
| torque  | torque, current (it has a current servo) | torque |
| current | current (torque constant unknown)        | current |
| voltage | voltage (bare H-bridge)                  | voltage |
"""

from __future__ import annotations

from contract.errors import InputError
from contract.messages import DriveCapabilities
from contract.vocabulary import MODES, SERVABLE_MODES


class ModeError(InputError):
    """The requested mode cannot be served by the drive (one-line message)."""


def select_mode(requested: str, capabilities: DriveCapabilities) -> str:
    """The agent mode for a drive.

    Parameters
    ----------
    requested : {"auto", "torque", "current", "voltage"}
        The mode asked for on the command line or in the config.
    capabilities : DriveCapabilities
        What the drive advertised.

    Returns
    -------
    str
        The selected mode.

    Raises
    ------
    ModeError
        If ``requested`` is unknown or the drive cannot serve it.
    """
    kind = capabilities.kind
    joint = capabilities.joint
    if kind not in SERVABLE_MODES:
        raise ModeError(f"drive of joint {joint}: unknown kind {kind!r}")
    if requested == "auto":
        return kind
    if requested not in MODES:
        raise ModeError(f"mode = {requested!r}: must be auto, {', '.join(MODES)}")
    if requested not in SERVABLE_MODES[kind]:
        raise ModeError(
            f"joint {joint}: {requested} mode refused: its {kind} drive serves only "
            f"{', '.join(SERVABLE_MODES[kind])}")
    return requested
