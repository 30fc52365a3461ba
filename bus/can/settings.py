"""CAN settings: the ``[transport.can]`` table (:class:`CanSettings`) and its overrides.

Settings come in resolved and typed; the configuration loader derives the
``[transport.can]`` schema from this dataclass. Errors go out as
:class:`bus.errors.BusConfigError` (exit code 2). The other jobs are beside it: the bus-load
check (:mod:`bus.can.load_check`), opening a bus (:mod:`bus.can.buses`) and the supervisor's
environment (:mod:`bus.can.supervisor`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from contract.settings import setting

from ..errors import BusConfigError
from .load import DEFAULT_LIMIT

__all__ = ["CAN_INTERFACES", "DEFAULT_CHANNELS", "CanSettings", "with_overrides"]

CAN_INTERFACES = ("socketcan", "virtual", "zenoh_can")
"""python-can interfaces a run can use: ``socketcan`` (vcan0 or a real can0), ``virtual`` (the
buses of one process: tests), ``zenoh_can`` (raw frames between processes over Zenoh)."""
DEFAULT_CHANNELS = {"socketcan": "vcan0", "virtual": "apac", "zenoh_can": "apac"}


@dataclass(frozen=True)
class CanSettings:
    """The ``[transport.can]`` table (with the command-line overrides applied)."""

    interface: str = setting("zenoh_can", choices=CAN_INTERFACES,
                             doc="python-can interface")
    channel: str | None = setting(None, kind="str", optional=True,
                                  doc="channel (default: vcan0 for socketcan, apac otherwise)")
    bitrate: float = setting(1.0e6, exclusive_minimum=0.0, maximum=1.0e6,
                             doc="nominal (arbitration) bit rate [bit/s]")
    fd: bool = setting(False, doc="CAN-FD frames")
    data_bitrate: float | None = setting(None, exclusive_minimum=0.0, maximum=8.0e6,
                                         optional=True, doc="CAN-FD data-phase bit rate [bit/s]")
    allow_overload: bool = setting(False, doc="run although the bus load exceeds the limit")
    utilisation_limit: float = setting(DEFAULT_LIMIT, exclusive_minimum=0.0, maximum=1.0,
                                       doc="largest bus utilisation accepted (worst-case "
                                           "stuffing)")

    def __post_init__(self) -> None:
        if self.channel is not None and not self.channel.strip():
            raise BusConfigError("transport.can.channel = '': must be a non-empty name")
        rate = self.data_bitrate
        if rate is not None and not self.fd:
            raise BusConfigError(f"transport.can.data_bitrate = {rate:g}: needs "
                                 "transport.can.fd = true")
        if rate is not None and rate < self.bitrate:
            raise BusConfigError(f"transport.can.data_bitrate = {rate:g}: must be >= the nominal "
                                 f"transport.can.bitrate = {self.bitrate:g}")

    @property
    def channel_name(self) -> str:
        """The channel, or the interface's default one."""
        return self.channel or DEFAULT_CHANNELS[self.interface]

    @property
    def brs(self) -> bool:
        """Bit-rate switch: FD frames with a faster data phase."""
        return self.fd and self.data_bitrate is not None and self.data_bitrate != self.bitrate


def with_overrides(s: CanSettings, interface: str | None = None, channel: str | None = None,
                   allow_overload: bool = False) -> CanSettings:
    """``s`` with ``--can-interface``, ``--can-channel`` and ``--can-allow-overload`` applied.

    Raises
    ------
    BusConfigError
        An unknown interface or an empty channel.
    """
    if interface is not None and interface not in CAN_INTERFACES:
        raise BusConfigError(f"--can-interface = {interface!r}: must be one of "
                             f"{', '.join(repr(i) for i in CAN_INTERFACES)}")
    if channel is not None and not str(channel).strip():
        raise BusConfigError("--can-channel = '': must be a non-empty name")
    return dataclasses.replace(s, interface=interface or s.interface,
                               channel=channel or s.channel,
                               allow_overload=s.allow_overload or allow_overload)
