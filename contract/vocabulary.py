"""The words every package of APAC-bus shares, defined once.

Command modes, fault bits, command units, which drive kind serves which mode, and the rule
for robot and joint names. The law, the drives, the messages and both codecs import them from
here; nothing defines them again (``docs/DESIGN.md`` section 6).
"""

from __future__ import annotations

from enum import IntFlag, StrEnum
from typing import Any

__all__ = [
    "Mode",
    "CLOCKS",
    "MODES",
    "DRIVE_KINDS",
    "COMMAND_UNITS",
    "SERVABLE_MODES",
    "Fault",
    "FAULT_WATCHDOG",
    "FAULT_INVALID_COMMAND",
    "FAULT_STOPPED",
    "FAULT_MASK",
    "NAME_RULE",
    "MAX_NAME_LEN",
    "is_valid_name",
]


class Mode(StrEnum):
    """The three actuator modes of the paper: what a joint agent commands.

    A ``Mode`` compares and hashes as its string value (``Mode.TORQUE == "torque"``), so the
    wire formats and the configuration files keep plain strings.
    """

    TORQUE = "torque"  # joint torque tau in N m (Eq. 15)
    CURRENT = "current"  # armature current i_d in A, torque constant estimated (Eq. 24)
    VOLTAGE = "voltage"  # armature voltage u in V, armature dynamics (Eq. 31)


MODES = tuple(m.value for m in Mode)
"""The mode names, in the paper's order (``"torque"``, ``"current"``, ``"voltage"``)."""

DRIVE_KINDS: tuple[str, ...] = MODES
"""Kinds of emulated drive, each named by the mode it is built for: a ``torque`` drive (current
servo + known torque constant), a ``current`` drive (current servo, torque constant not
advertised) and a ``voltage`` drive (a bare H-bridge)."""

COMMAND_UNITS: dict[str, str] = {Mode.TORQUE: "N m", Mode.CURRENT: "A", Mode.VOLTAGE: "V"}
"""Unit of a command value in each mode."""

SERVABLE_MODES: dict[str, tuple[str, ...]] = {
    "torque": (Mode.TORQUE.value, Mode.CURRENT.value),  # it has a current servo
    "current": (Mode.CURRENT.value,),
    "voltage": (Mode.VOLTAGE.value,),
}
"""The modes a drive of each kind accepts (and an agent may select on it); ``auto`` picks the
mode of the drive's own name."""


class Fault(IntFlag):
    """Fault bits a drive reports with every measurement (0: healthy)."""

    WATCHDOG = 1 << 0  # no valid command for ``watchdog_s``: latched, zero output
    INVALID_COMMAND = 1 << 1  # the last command was refused (wrong mode, non-finite)
    STOPPED_BY_POLICY = 1 << 2  # another joint faulted and the policy is "stop"


# Plain-int forms of the bits: the hot path (drives, message fast paths) keeps exact ints.
FAULT_WATCHDOG = int(Fault.WATCHDOG)
FAULT_INVALID_COMMAND = int(Fault.INVALID_COMMAND)
FAULT_STOPPED = int(Fault.STOPPED_BY_POLICY)
FAULT_MASK = int(Fault.WATCHDOG | Fault.INVALID_COMMAND | Fault.STOPPED_BY_POLICY)
"""Every fault bit of schema version 1; other bits are rejected by the decoders."""

CLOCKS: tuple[str, ...] = ("lockstep", "realtime")
LIVE_GAINS: tuple[str, ...] = ("K", "Lambda")
"""The gains of a joint's law that may change between two cycles (``apac run --live``)."""
"""How a run keeps time: ``lockstep`` (a cycle is integrated when every command is in;
reproducible) or ``realtime`` (cycles start on the wall clock; late commands are held)."""

MAX_NAME_LEN = 128
_NAME_FORBIDDEN = frozenset("/*$?#")  # reserved in Zenoh key expressions

NAME_RULE = (
    f"a non-empty str of <= {MAX_NAME_LEN} printable characters without "
    "whitespace or any of / * $ ? #"
)
"""What :func:`is_valid_name` accepts, for error messages."""


def is_valid_name(x: Any) -> bool:
    """Whether ``x`` is a valid robot or joint name.

    A name is one chunk of a Zenoh key expression (``apac/<robot>/<joint>/state``): a
    non-empty ``str`` of at most 128 printable characters without whitespace and without the
    characters reserved by key expressions (``/ * $ ? #``).

    Parameters
    ----------
    x : Any
        The candidate.

    Returns
    -------
    bool
        True when valid.
    """
    return (
        type(x) is str
        and 0 < len(x) <= MAX_NAME_LEN
        and x.isprintable()
        and not any(c in _NAME_FORBIDDEN or c.isspace() for c in x)
    )
