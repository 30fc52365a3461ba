"""Bus load of the vendor profiles (worst-case bit stuffing, as :mod:`bus.can.load`).

Per control cycle:

- ``odrive`` (classical CAN): the run frame (extended id, 8 bytes) + per joint
  Get_Encoder_Estimates, Get_Iq and Set_Input_Torque (8 bytes each, 11-bit ids) + a
  heartbeat per joint every :data:`HEARTBEAT_PERIOD_S`.
- ``moteus`` (CAN-FD, extended ids): the run frame (classical) + per joint our agent's
  command with its query and the servo's reply (:func:`bus.can.protocols.moteus.frames_sizes`).

An extended (29-bit) id adds 20 bits to the arbitration field (SRR, IDE, 18 id bits) and
up to 5 worst-case stuff bits, all at the nominal rate.
"""

from __future__ import annotations

import math
from typing import Any

from .. import load as bl
from . import moteus as mt

HEARTBEAT_PERIOD_S = 0.1
"""ODrive's default heartbeat period (``can.heartbeat_msg_rate_ms`` = 100)."""
EXTENDED_EXTRA_BITS = 25


def heartbeat_every(control_period_s: float) -> int:
    """Cycles between two heartbeats of an axis."""
    return max(1, round(HEARTBEAT_PERIOD_S / control_period_s))


def frames(protocol: str, n_joints: int, control_period_s: float) -> dict[str, Any]:
    """Per-cycle frames: ``standard`` / ``extended`` lists of ``(bytes, fd, count)``."""
    hb = 1.0 / heartbeat_every(control_period_s)
    if protocol == "odrive":
        return {"standard": [(8, False, 3.0 * n_joints + hb * n_joints)],
                "extended": [(8, False, 1.0)], "fd": False}
    sizes = mt.frames_sizes()
    return {"standard": [], "extended": [(8, False, 1.0), (sizes["command"], True, n_joints),
                                         (sizes["reply"], True, n_joints)], "fd": True}


def bus_load(protocol: str, n_joints: int, control_period_s: float, nominal_bitrate: float,
             data_bitrate: float | None, limit: float) -> dict[str, Any]:
    """The ``bus_load`` entry of a vendor profile (utilisation, frames/s, bits/s, fits)."""
    rate = 1.0 / control_period_s
    table = frames(protocol, n_joints, control_period_s)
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
