"""What the vendor-protocol runs share: the run frame (cycle tick, stop) and the shape of
the protocols' port logic (:mod:`bus.can.odrive.port`, :mod:`bus.can.moteus.port`). Sans-IO.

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
from typing import Any, NamedTuple

from .errors import CanFrameError

__all__ = ["RUN_FRAME_ID", "RUN_TICK", "RUN_STOP_COMPLETE", "RUN_STOP_ERROR",
           "encode_run_frame", "decode_run_frame", "Action", "Reading"]

Action = tuple[str, int, Any]
"""What the plant's protocol logic asks of its port: ``(kind, joint index, value)`` with kind
``send`` / ``answer`` (a frame out, the value the argument tuple of
:meth:`bus.can.shell.CanShell._send`; ``answer`` counts a request answered), ``ready``,
``clear`` or ``command`` (the value of the drive's command)."""


class Reading(NamedTuple):
    """What one received frame tells a client: the drive answered, and / or a whole state
    ``(q, q', i, fault)``."""

    alive: bool = False
    state: tuple[float, float, float | None, int] | None = None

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
    CanFrameError
        Wrong length or kind.
    """
    if len(data) != 8:
        raise CanFrameError("wrong_length", f"run frame needs 8 data bytes, got {len(data)}")
    cycle, kind = _RUN.unpack(bytes(data))
    if kind > RUN_STOP_ERROR:
        raise CanFrameError("out_of_range", f"run frame kind {kind} is not 0, 1 or 2")
    return cycle, kind
