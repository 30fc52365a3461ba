"""CAN settings (``[transport.can]``), the bus-load check, and opening a python-can bus.

Settings come in resolved and typed (:class:`CanSettings`); the configuration loader derives
the ``[transport.can]`` schema from this dataclass. Errors go out as
:class:`bus.errors.BusConfigError` (exit code 2).
"""

from __future__ import annotations

import dataclasses
import os
import sys
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from contract.settings import setting

from ..errors import BusConfigError
from . import load as bl

if TYPE_CHECKING:
    import can

__all__ = ["CAN_INTERFACES", "DEFAULT_CHANNELS", "CanSettings", "with_overrides",
           "bus_load_report", "check_bus_load", "supervisor_env", "open_bus", "send_counted"]

CAN_INTERFACES = ("socketcan", "virtual", "zenoh_can")
"""python-can interfaces a run can use: ``socketcan`` (vcan0 or a real can0), ``virtual`` (the
buses of one process: tests), ``zenoh_can`` (raw frames between processes over Zenoh)."""
DEFAULT_CHANNELS = {"socketcan": "vcan0", "virtual": "apac", "zenoh_can": "apac"}
FD_DATA_BITRATE_HINT = 8.0e6  # the CAN-FD figure reported next to a classical bus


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
    utilisation_limit: float = setting(bl.DEFAULT_LIMIT, exclusive_minimum=0.0, maximum=1.0,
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


# ----------------------------------------------------------------------------- bus load


def _load(n_joints: int, control_period_s: float, bitrate: float, fd: bool,
          data_bitrate: float | None) -> dict:
    return bl.bus_load(**bl.protocol_frames(n_joints, fd), control_rate_hz=1.0 / control_period_s,
                       nominal_bitrate=bitrate, data_bitrate=data_bitrate if fd else None)


def _summary(load: dict, limit: float) -> dict:
    fit = bl.check_fit(load, limit)
    return {"frames_per_s": load["frames_per_s"], "bits_per_s": load["bits_per_s"],
            "utilisation": load["utilisation"], "nominal_bitrate": load["nominal_bitrate"],
            "data_bitrate": load["data_bitrate"], "fits": fit.ok,
            "max_control_rate_hz": bl.max_control_rate_hz(load, limit), "message": fit.message}


def bus_load_report(n_joints: int, control_period_s: float, s: CanSettings) -> dict:
    """The ``bus_load`` entry of ``metrics.json``.

    Returns
    -------
    dict
        ``configured`` (the bus of this run), ``classical`` (at the nominal bit rate) and
        ``fd`` (CAN-FD at the configured data bit rate, else 8 Mbit/s), each with frames/s,
        bits/s (worst-case stuffing), utilisation, whether it fits ``limit`` and the one-line
        verdict; ``fd_min_data_bitrate`` (the lowest data rate that fits), ``limit``,
        ``control_rate_hz``, ``frames_per_cycle`` and whether the overload was allowed.
    """
    limit = s.utilisation_limit
    classical = _load(n_joints, control_period_s, s.bitrate, False, None)
    fd_rate = s.data_bitrate if (s.fd and s.data_bitrate) else FD_DATA_BITRATE_HINT
    fd = _load(n_joints, control_period_s, s.bitrate, True, fd_rate)
    configured = _load(n_joints, control_period_s, s.bitrate, s.fd, s.data_bitrate)
    frames = bl.protocol_frames(n_joints, s.fd)
    per_cycle = sum(frames["frames_per_cycle_by_dlc"].values()) + sum(
        (frames["classical_on_fd"] or {}).values())
    return {
        "bus": "CAN-FD" if s.fd else "classical CAN", "interface": s.interface,
        "control_rate_hz": 1.0 / control_period_s, "limit": limit, "worst_case_stuffing": True,
        "frames_per_cycle": per_cycle, "overload_allowed": s.allow_overload,
        "configured": _summary(configured, limit), "classical": _summary(classical, limit),
        "fd": _summary(fd, limit), "fd_min_data_bitrate": bl.min_data_bitrate(fd, limit),
    }


def check_bus_load(n_joints: int, control_period_s: float, s: CanSettings,
                   warn: Callable[[str], Any] | None = None, clock: str = "lockstep") -> dict:
    """Refuse a bus that cannot carry the traffic, unless the overload is allowed.

    Returns
    -------
    dict
        :func:`bus_load_report`.

    Raises
    ------
    BusConfigError
        One line with the numbers when the configured bus does not fit and
        ``allow_overload`` is off.
    """
    report = bus_load_report(n_joints, control_period_s, s)
    conf = report["configured"]
    if conf["fits"]:
        return report
    if not s.allow_overload:
        raise BusConfigError(f"transport.can: {conf['message']}; set "
                             "transport.can.allow_overload = true or pass --can-allow-overload "
                             "to run anyway (lockstep time is simulated)")
    if warn is not None:
        extra = (" (a real bus could not keep this realtime clock)" if clock == "realtime"
                 else "")
        warn(f"apac: warning: CAN bus overloaded, run anyway (allow_overload){extra}: "
             f"{conf['message']}")
    return report


def supervisor_env(s: CanSettings, n_joints: int, control_period_s: float, clock: str,
                   warn: Callable[[str], Any] | None = None) -> dict[str, str]:
    """Checks and environment of a CAN run with one process per agent (the supervisor's).

    Refuses (BusConfigError, exit 2) the ``virtual`` interface (its buses connect one process
    only), a missing socketcan interface, and an overloaded bus; for ``zenoh_can`` returns
    ``{APAC_CAN_ZENOH_ENDPOINT: endpoint}`` for every child: the variable's value if it is
    already set (so that ``python -m can.logger -i zenoh_can`` can be attached), else a free
    loopback port.
    """
    if s.interface == "virtual":
        raise BusConfigError("--can-interface virtual: python-can's virtual bus connects the "
                             "buses of one process only, and apac run starts one process per "
                             "agent: use zenoh_can (the default) or socketcan")
    if s.interface == "socketcan" and not Path("/sys/class/net", s.channel_name).exists():
        raise BusConfigError(f"--can-interface socketcan: no network interface "
                             f"{s.channel_name!r} (a virtual one: modprobe vcan; ip link add dev "
                             "vcan0 type vcan; ip link set up vcan0)")
    check_bus_load(n_joints, control_period_s, s, warn, clock)
    if s.interface != "zenoh_can":
        return {}
    from bus.zenoh.session import endpoint, free_tcp_port

    from .zenoh_can import ENV_ENDPOINT

    return {ENV_ENDPOINT: os.environ.get(ENV_ENDPOINT) or endpoint(free_tcp_port())}


def open_bus(s: CanSettings, can_filters: list[dict] | None = None) -> can.BusABC:
    """Open the python-can bus of ``s``.

    Raises
    ------
    BusConfigError
        The interface cannot be opened (one line).
    """
    import can  # here, so that the settings are read (config load) without python-can

    channel = s.channel_name
    try:
        if s.interface == "zenoh_can":
            if "zenoh_can" in can.interfaces.BACKENDS:
                return can.Bus(interface="zenoh_can", channel=channel, fd=s.fd,
                               can_filters=can_filters)
            from .zenoh_can import ZenohCanBus  # the package is not installed: no entry point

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
    import can

    try:
        bus.send(msg)
    except can.CanError as exc:
        dropped["send_failed"] += 1
        if dropped["send_failed"] == 1:
            print(f"apac can: send failed: {exc}", file=sys.stderr, flush=True)
        return False
    return True
