"""Vendor drive protocols on CAN: which protocol each joint's drive speaks, and what they share.

``[drive] protocol`` (default and per joint) selects the frames of a joint's drive on a CAN
run: ``apac`` (our own protocol, ``bus/can/apac_can.dbc``, what :mod:`bus.can.ports` speaks),
``odrive`` (ODrive CANSimple, :mod:`bus.can.protocols.odrive`) or ``moteus`` (the moteus
multiplex register protocol on CAN-FD, :mod:`bus.can.protocols.moteus`). The codecs are
sans-IO (pure functions from values to exact bytes, frames in, events out); the python-can
shell is :mod:`bus.can.vendor_ports`.

The vendors' frames carry no cycle number and no run control. Both sides of an APAC run
therefore add one frame of their own on an id the vendors leave free: :data:`RUN_FRAME_ID`,
a 29-bit extended id (ODrive CANSimple uses 11-bit ids only; a moteus with CAN prefix 0
ignores an extended id whose prefix bits 16-28 are 0x1FFF). It carries ``cycle`` (u32 LE,
bytes 0-3) and ``kind`` (u8, byte 4: 0 tick, 1 stop complete, 2 stop error), 8 bytes, classical.
The plant sends one tick before each cycle's state frames; a drive on a real bus would never
see it (a user's controller on real hardware runs on its own clock).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from contract.settings import setting
from contract.vocabulary import DRIVE_KINDS, MODES

__all__ = ["PROTOCOLS", "VENDOR_PROTOCOLS", "EMULATED_KINDS", "SERVED_MODES", "NODE_ID_RANGE",
           "DriveLink", "check_link", "RUN_FRAME_ID", "RUN_TICK", "RUN_STOP_COMPLETE",
           "RUN_STOP_ERROR", "encode_run_frame", "decode_run_frame", "ProtocolError"]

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


class ProtocolError(ValueError):
    """A frame a receiver must drop; ``reason`` is the drop counter's key."""

    def __init__(self, reason: str, text: str) -> None:
        super().__init__(text)
        self.reason = reason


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


# ----------------------------------------------------------------------------- run frame

RUN_FRAME_ID = 0x1FFF_FFA0
"""Extended id of the APAC run frame (tick / stop), free in both vendors' id spaces."""
RUN_TICK = 0
RUN_STOP_COMPLETE = 1
RUN_STOP_ERROR = 2
_RUN = struct.Struct("<IB3x")


def encode_run_frame(cycle: int, kind: int = RUN_TICK) -> tuple[int, bytes]:
    """The run frame: ``(arbitration id, 8 data bytes)`` (cycle mod 2^32, kind)."""
    if kind not in (RUN_TICK, RUN_STOP_COMPLETE, RUN_STOP_ERROR):
        raise ValueError(f"run frame kind must be 0, 1 or 2, got {kind!r}")
    return RUN_FRAME_ID, _RUN.pack(cycle & 0xFFFFFFFF, kind)


def decode_run_frame(data: bytes) -> tuple[int, int]:
    """``(cycle32, kind)`` of a run frame.

    Raises
    ------
    ProtocolError
        Wrong length or kind.
    """
    if len(data) != 8:
        raise ProtocolError("wrong_length", f"run frame needs 8 data bytes, got {len(data)}")
    cycle, kind = _RUN.unpack(bytes(data))
    if kind > RUN_STOP_ERROR:
        raise ProtocolError("out_of_range", f"run frame kind {kind} is not 0, 1 or 2")
    return cycle, kind
