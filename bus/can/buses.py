"""Opening the python-can bus of a :class:`~bus.can.settings.CanSettings`, and a counted send."""

from __future__ import annotations

import sys
from collections import Counter

import can

from ..errors import BusConfigError
from .settings import CanSettings

__all__ = ["open_bus", "send_counted"]


def open_bus(s: CanSettings, can_filters: list[dict] | None = None) -> can.BusABC:
    """Open the python-can bus of ``s``.

    Raises
    ------
    BusConfigError
        The interface cannot be opened (one line).
    """
    channel = s.channel_name
    try:
        if s.interface == "zenoh_can":
            if "zenoh_can" in can.interfaces.BACKENDS:
                return can.Bus(interface="zenoh_can", channel=channel, fd=s.fd,
                               can_filters=can_filters)
            from .interfaces.zenoh_can import ZenohCanBus  # not installed: no entry point

            return ZenohCanBus(channel=channel, fd=s.fd, can_filters=can_filters)
        if s.interface == "virtual":
            from can.bus import CanProtocol

            return can.Bus(interface="virtual", channel=channel, can_filters=can_filters,
                           protocol=CanProtocol.CAN_FD if s.fd else CanProtocol.CAN_20)
        return can.Bus(interface="socketcan", channel=channel, fd=s.fd,
                       can_filters=can_filters)
    except (can.CanError, OSError, ValueError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise BusConfigError(f"transport.can: cannot open {s.interface} channel {channel!r}: "
                             f"{first}") from None


def send_counted(bus: can.BusABC, msg: can.Message, dropped: Counter) -> bool:
    """Send ``msg`` on ``bus``; a failed send is counted (``send_failed``, the first one said on
    stderr) instead of raised. Returns whether the frame went out."""
    try:
        bus.send(msg)
    except can.CanError as exc:
        dropped["send_failed"] += 1
        if dropped["send_failed"] == 1:
            print(f"apac can: send failed: {exc}", file=sys.stderr, flush=True)
        return False
    return True
