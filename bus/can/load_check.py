"""The bus-load check of every protocol: per-cycle frames, the report, the refusal.

Per control cycle:

- ``apac`` (:mod:`bus.can.apac`): classical CAN: SYNC (4 bytes) + per joint
  Get_Encoder_Estimates, Get_Iq and one command (8 bytes each); CAN-FD: a classical SYNC +
  per joint State_FD (20 bytes) and Command_FD (12 bytes).
- ``odrive`` (classical CAN): the run frame (extended id, 8 bytes) + per joint
  Get_Encoder_Estimates, Get_Iq and Set_Input_Torque (8 bytes each, 11-bit ids) + a
  heartbeat per joint every :data:`bus.can.odrive.codec.HEARTBEAT_PERIOD_S`.
- ``moteus`` (CAN-FD, extended ids): the run frame (classical) + per joint our agent's
  command with its query and the servo's reply (:func:`bus.can.moteus.codec.frames_sizes`).

An extended (29-bit) id adds 20 bits to the arbitration field (SRR, IDE, 18 id bits) and
up to 5 worst-case stuff bits, all at the nominal rate. Frame times are
:mod:`bus.can.load`'s (worst-case bit stuffing). A bus that does not fit
``utilisation_limit`` is refused (:class:`bus.errors.BusConfigError`, one line, exit 2)
unless ``allow_overload``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from ..errors import BusConfigError
from . import load as bl
from .moteus import codec as mt
from .odrive import codec as od
from .settings import CanSettings

__all__ = ["apac_frames", "bus_load_report", "check_bus_load", "vendor_frames", "vendor_load",
           "vendor_bus_load", "check_vendor_bus"]

EXTENDED_EXTRA_BITS = 25
FD_DATA_BITRATE_HINT = 8.0e6  # the CAN-FD figure reported next to a classical bus


# ----------------------------------------------------------------------------- apac


def apac_frames(n_joints: int, fd: bool = False) -> dict:
    """Per-cycle frames of the APAC protocol (``bus/can/apac/apac_can.dbc``) for ``n_joints``.

    Classical: SYNC (4 bytes) + per joint Get_Encoder_Estimates, Get_Iq and one command
    (8 bytes each). CAN-FD: classical SYNC + per joint State_FD (20 bytes) and Command_FD
    (12 bytes). Heartbeats and capabilities are not periodic per cycle and are left out.

    Returns
    -------
    dict
        Keyword arguments for :func:`bus_load`: ``frames_per_cycle_by_dlc``, ``fd`` and
        ``classical_on_fd``.
    """
    if not isinstance(n_joints, int) or n_joints < 1:
        raise ValueError(f"n_joints must be an int >= 1, got {n_joints!r}")
    if fd:
        return {"frames_per_cycle_by_dlc": {20: n_joints, 12: n_joints}, "fd": True,
                "classical_on_fd": {4: 1}}
    return {"frames_per_cycle_by_dlc": {8: 3 * n_joints, 4: 1}, "fd": False,
            "classical_on_fd": None}


def _load(n_joints: int, control_period_s: float, bitrate: float, fd: bool,
          data_bitrate: float | None) -> dict:
    return bl.bus_load(**apac_frames(n_joints, fd), control_rate_hz=1.0 / control_period_s,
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
    frames = apac_frames(n_joints, s.fd)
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


# ----------------------------------------------------------------------------- vendors


def vendor_frames(protocol: str, n_joints: int, control_period_s: float) -> dict[str, Any]:
    """Per-cycle frames: ``standard`` / ``extended`` lists of ``(bytes, fd, count)``."""
    hb = 1.0 / od.heartbeat_every(control_period_s)
    if protocol == "odrive":
        return {"standard": [(8, False, 3.0 * n_joints + hb * n_joints)],
                "extended": [(8, False, 1.0)], "fd": False}
    sizes = mt.frames_sizes()
    return {"standard": [], "extended": [(8, False, 1.0), (sizes["command"], True, n_joints),
                                         (sizes["reply"], True, n_joints)], "fd": True}


def vendor_load(protocol: str, n_joints: int, control_period_s: float, nominal_bitrate: float,
             data_bitrate: float | None, limit: float) -> dict[str, Any]:
    """The ``bus_load`` entry of a vendor profile (utilisation, frames/s, bits/s, fits)."""
    rate = 1.0 / control_period_s
    table = vendor_frames(protocol, n_joints, control_period_s)
    cycle_time = bits = count = 0.0
    brs = data_bitrate is not None and data_bitrate != nominal_bitrate
    for ext, rows in ((False, table["standard"]), (True, table["extended"])):
        for n_bytes, fd, k in rows:
            extra = EXTENDED_EXTRA_BITS if ext else 0
            if fd:
                nb, db = bl.fd_frame_bits(n_bytes, brs=brs)
                t = (nb + extra) / nominal_bitrate + (db / data_bitrate if brs and data_bitrate
                                                      else 0.0)
                bits += k * (nb + db + extra)
            else:
                b = bl.classical_frame_bits(n_bytes) + extra
                t = b / nominal_bitrate
                bits += k * b
            cycle_time += k * t
            count += k
    util = cycle_time * rate
    fits = util <= limit
    bus = "CAN-FD" if table["fd"] else "classical CAN"
    rates = (f"{nominal_bitrate / 1e6:g}/{(data_bitrate or nominal_bitrate) / 1e6:g} Mbit/s"
             if table["fd"] else f"{nominal_bitrate / 1e6:g} Mbit/s")
    msg = (f"{protocol} profile, {n_joints} joints at {rate:g} Hz on {bus} {rates}: "
           f"{100 * util:.1f} % of the bus (limit {100 * limit:.0f} %)")
    return {"profile": protocol, "bus": bus, "control_rate_hz": rate, "limit": limit,
            "worst_case_stuffing": True, "frames_per_cycle": count,
            "frames_per_s": count * rate, "bits_per_s": bits * rate, "utilisation": util,
            "nominal_bitrate": nominal_bitrate,
            "data_bitrate": data_bitrate if table["fd"] else None, "fits": fits,
            "max_control_rate_hz": math.floor(limit / cycle_time), "message": msg}


def vendor_bus_load(protocol: str, n_joints: int, control_period_s: float,
                    s: CanSettings) -> dict[str, Any]:
    """The bus load of a vendor profile on ``s``; ``configured`` as in ``bus_load_report``."""
    load = vendor_load(protocol, n_joints, control_period_s, s.bitrate,
                          s.data_bitrate if s.fd else None, s.utilisation_limit)
    return {**load, "configured": load, "overload_allowed": s.allow_overload,
            "interface": s.interface}


def check_vendor_bus(protocol: str, n_joints: int, control_period_s: float, s: CanSettings,
                     warn: Any = None) -> dict[str, Any]:
    """Refuse a bus that cannot carry the profile (one line, exit 2) unless allowed."""
    if protocol == "moteus" and not s.fd:
        raise BusConfigError("joints: drive.protocol = 'moteus' needs CAN-FD: set "
                             "transport.can.fd = true (and data_bitrate, e.g. 5e6)")
    report = vendor_bus_load(protocol, n_joints, control_period_s, s)
    if not report["fits"]:
        if not s.allow_overload:
            raise BusConfigError(f"transport.can: {report['message']}: does not fit; set "
                                 "transport.can.allow_overload = true or pass "
                                 "--can-allow-overload to run anyway")
        if warn is not None:
            warn(f"apac: warning: CAN bus overloaded, run anyway: {report['message']}")
    return report
