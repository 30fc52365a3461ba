"""Which protocol each joint's drive speaks on CAN, and what each protocol can emulate.

``[drive] protocol`` (default and per joint) selects the frames of a joint's drive on a CAN
run: ``apac`` (our own protocol, :mod:`bus.can.apac`), ``odrive`` (ODrive CANSimple,
:mod:`bus.can.odrive`) or ``moteus`` (the moteus multiplex register protocol on CAN-FD,
:mod:`bus.can.moteus`). Read at config load: this module imports neither python-can nor a
codec.
"""

from __future__ import annotations

from dataclasses import dataclass

from contract.settings import setting
from contract.vocabulary import DRIVE_KINDS, MODES

__all__ = ["PROTOCOLS", "VENDOR_PROTOCOLS", "EMULATED_KINDS", "SERVED_MODES", "NODE_ID_RANGE",
           "DriveLink", "check_link"]

PROTOCOLS: tuple[str, ...] = ("apac", "odrive", "moteus")
"""The drive protocols a joint can speak on CAN."""
VENDOR_PROTOCOLS: tuple[str, ...] = ("odrive", "moteus")

EMULATED_KINDS: dict[str, tuple[str, ...]] = {
    "apac": DRIVE_KINDS,
    "odrive": ("torque",),  # CANSimple: Set_Input_Torque; no current or voltage command
    "moteus": DRIVE_KINDS,  # position mode (torque), d/q current, voltage d/q (or FOC)
}
"""The drive kinds each protocol can emulate (checked at config load)."""

SERVED_MODES: dict[str, tuple[str, ...]] = {
    "apac": MODES,
    "odrive": ("torque",),
    "moteus": MODES,
}
"""The agent modes each protocol can carry (an ODrive joint runs in torque mode only)."""

NODE_ID_RANGE: dict[str, tuple[int, int]] = {
    "odrive": (0, 0x3E),  # 6-bit node id, 0x3F is the broadcast address
    "moteus": (1, 0x7E),  # 7-bit id, 0 is the host, 0x7F the broadcast address
}


@dataclass(frozen=True)
class DriveLink:
    """``[drive] protocol`` and ``node_id``: how a joint's drive is reached on CAN."""

    protocol: str = setting("apac", choices=PROTOCOLS,
                            doc="frames of the drive on CAN runs: apac | odrive | moteus")
    node_id: int | None = setting(None, kind="int", optional=True, minimum=0, maximum=0x7E,
                                  doc="ODrive node id / moteus id (default: joint index + 1)")

    def node(self, index: int) -> int:
        """The node id of the joint with model index ``index``."""
        return index + 1 if self.node_id is None else self.node_id


def check_link(key: str, link: DriveLink, index: int, kind: str, mode: str) -> str | None:
    """The one-line refusal of a joint's protocol / kind / mode / node id, or None.

    Parameters
    ----------
    key : str
        ``joints.<name>`` (for the message).
    link : DriveLink
    index : int
        The joint's index in model order.
    kind : str
        The drive kind.
    mode : str
        The agent mode asked for (``auto`` or a mode).
    """
    p = link.protocol
    if kind not in EMULATED_KINDS[p]:
        return (f"{key}.drive.kind = {kind!r}: an {p} drive emulates only "
                f"{', '.join(EMULATED_KINDS[p])} drives")
    if mode != "auto" and mode not in SERVED_MODES[p]:
        return (f"{key}.mode = {mode!r}: refused, an {p} drive serves only "
                f"{', '.join(SERVED_MODES[p])} mode")
    if p == "apac":
        if link.node_id is not None and link.node_id != index + 1:
            return (f"{key}.drive.node_id = {link.node_id}: the apac protocol fixes node ids "
                    f"(joint index + 1 = {index + 1}); node ids are for odrive / moteus")
        return None
    lo, hi = NODE_ID_RANGE[p]
    n = link.node(index)
    if not lo <= n <= hi:
        return f"{key}.drive.node_id = {n}: an {p} node id must be in {lo}..{hi}"
    return None
