"""Worst-case CAN and CAN-FD bus load of periodic traffic (pure functions).

The per-cycle frames of each protocol and the check of a configured bus are
:mod:`bus.can.load_check`.

Frame lengths are counted for base-format (11-bit identifier) data frames, including the
3-bit interframe space, with worst-case bit stuffing unless ``worst_case=False``.

Classical CAN (ISO 11898-1)::

    bits(n) = 8 n + 47 + floor((34 + 8 n - 1) / 4)          # 135 bits at n = 8

47 = SOF 1 + id 11 + RTR 1 + IDE 1 + r0 1 + DLC 4 + CRC 15 + CRC delimiter 1 + ACK 1 +
ACK delimiter 1 + EOF 7 + IFS 3; the ``34 + 8 n`` bits from SOF to the end of the CRC are
subject to stuffing, worst case one stuff bit after the first 5 and then after every 4.

CAN-FD (ISO 11898-1:2015, ISO CRC with stuff count), with bit-rate switch (BRS):

- arbitration phase at the nominal bit rate: SOF 1 + id 11 + RRS 1 + IDE 1 + FDF 1 + res 1 +
  BRS 1 = 17 bits, plus their worst-case stuff bits floor((17 - 1) / 4) = 4, and the tail
  CRC delimiter 1 + ACK 1 + ACK delimiter 1 + EOF 7 + IFS 3 = 13 bits (the CRC delimiter and
  the stuff bit that can follow BRS are counted at the slower nominal rate: conservative);
- data phase at the data bit rate: ESI 1 + DLC 4 + 8 n data bits + the remaining dynamic
  stuff bits (worst case over the 22 + 8 n bits from SOF to the end of the data) +
  stuff count 4 + CRC (17 bits for n <= 16, 21 bits above) + fixed stuff bits
  ceil((4 + CRC) / 4) (one before the stuff count and one after every 4 bits: 6 or 7).

Without BRS (``data_bitrate`` None or equal to the nominal rate) the whole frame runs at the
nominal rate. Utilisation is bus time per second (a fraction of 1).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

CLASSICAL_MAX_DATA = 8
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
DEFAULT_LIMIT = 0.8


def _check_classical(n_bytes: int) -> None:
    if not isinstance(n_bytes, int) or not 0 <= n_bytes <= CLASSICAL_MAX_DATA:
        raise ValueError(f"classical CAN carries 0..8 data bytes, got {n_bytes!r}")


def _check_fd(n_bytes: int) -> None:
    if n_bytes not in FD_LENGTHS:
        raise ValueError(f"CAN-FD data length must be one of {FD_LENGTHS}, got {n_bytes!r}")


def classical_frame_bits(n_bytes: int, worst_case: bool = True) -> int:
    """Bits on the wire of a classical base-format data frame with ``n_bytes`` data bytes.

    Parameters
    ----------
    n_bytes : int
        Data length 0..8.
    worst_case : bool
        Include the worst-case number of stuff bits (default) or none.

    Returns
    -------
    int
        Frame length in bits including the interframe space (135 for 8 bytes, worst case).
    """
    _check_classical(n_bytes)
    stuff = (34 + 8 * n_bytes - 1) // 4 if worst_case else 0
    return 8 * n_bytes + 47 + stuff


def fd_crc_bits(n_bytes: int) -> int:
    """CRC length of a CAN-FD frame: 17 bits up to 16 data bytes, 21 bits above."""
    _check_fd(n_bytes)
    return 17 if n_bytes <= 16 else 21


def fd_frame_bits(n_bytes: int, brs: bool = True, worst_case: bool = True) -> tuple[int, int]:
    """Bits of a CAN-FD base-format data frame, split by bit-rate phase.

    Parameters
    ----------
    n_bytes : int
        Data length, one of :data:`FD_LENGTHS`.
    brs : bool
        Bit-rate switch on: the data phase runs at the data bit rate.
    worst_case : bool
        Include the worst-case number of dynamic stuff bits (fixed stuff bits always count).

    Returns
    -------
    tuple of (int, int)
        ``(nominal_bits, data_bits)``; with ``brs=False`` all bits are nominal.
    """
    crc = fd_crc_bits(n_bytes)
    arbitration, tail = 17, 13
    stuff_total = (22 + 8 * n_bytes - 1) // 4 if worst_case else 0
    stuff_arb = (arbitration - 1) // 4 if worst_case else 0
    fixed_stuff = -(-(4 + crc) // 4)
    data = 5 + 8 * n_bytes + (stuff_total - stuff_arb) + 4 + crc + fixed_stuff
    nominal = arbitration + stuff_arb + tail
    if not brs:
        return nominal + data, 0
    return nominal, data


def frame_time_s(n_bytes: int, nominal_bitrate: float, data_bitrate: float | None = None,
                 fd: bool = False, worst_case: bool = True) -> float:
    """Bus time of one frame in seconds.

    Parameters
    ----------
    n_bytes : int
        Data length.
    nominal_bitrate : float
        Arbitration (classical) bit rate [bit/s].
    data_bitrate : float or None
        CAN-FD data-phase bit rate [bit/s]; None or equal to nominal means no BRS.
    fd : bool
        CAN-FD frame (else classical).
    worst_case : bool
        Worst-case stuffing.
    """
    if not nominal_bitrate > 0:
        raise ValueError(f"nominal_bitrate must be > 0, got {nominal_bitrate!r}")
    if not fd:
        return classical_frame_bits(n_bytes, worst_case) / nominal_bitrate
    if data_bitrate is not None and not data_bitrate > 0:
        raise ValueError(f"data_bitrate must be > 0, got {data_bitrate!r}")
    brs = data_bitrate is not None and data_bitrate != nominal_bitrate
    nominal, data = fd_frame_bits(n_bytes, brs=brs, worst_case=worst_case)
    # (brs implies a data_bitrate: the second test only narrows its type)
    return nominal / nominal_bitrate + (data / data_bitrate if brs and data_bitrate is not None
                                        else 0.0)


def bus_load(frames_per_cycle_by_dlc: Mapping[int, int], control_rate_hz: float,
             nominal_bitrate: float, data_bitrate: float | None = None, fd: bool = False,
             classical_on_fd: Mapping[int, int] | None = None,
             worst_case: bool = True) -> dict:
    """Bus load of a periodic traffic pattern.

    Parameters
    ----------
    frames_per_cycle_by_dlc : mapping of int to int
        Data length in bytes -> frames per control cycle (CAN-FD frames if ``fd``).
    control_rate_hz : float
        Control cycles per second.
    nominal_bitrate : float
        Classical / arbitration bit rate [bit/s].
    data_bitrate : float or None
        CAN-FD data-phase bit rate [bit/s] (BRS), None for no bit-rate switch.
    fd : bool
        The frames of ``frames_per_cycle_by_dlc`` are CAN-FD frames.
    classical_on_fd : mapping of int to int or None
        Extra classical frames per cycle on the same bus (e.g. SYNC on a CAN-FD bus).
    worst_case : bool
        Worst-case bit stuffing (default).

    Returns
    -------
    dict
        ``frames_per_s``, ``bits_per_s`` (all bits, both rates), ``nominal_bits_per_s``,
        ``data_bits_per_s``, ``utilisation`` (bus time per second, 1.0 = saturated),
        ``cycle_time_s`` (bus time of one cycle), ``control_rate_hz``, ``nominal_bitrate``,
        ``data_bitrate``, ``fd``.
    """
    if not control_rate_hz > 0:
        raise ValueError(f"control_rate_hz must be > 0, got {control_rate_hz!r}")
    brs = fd and data_bitrate is not None and data_bitrate != nominal_bitrate
    frames = nominal_bits = data_bits = 0
    cycle_time = 0.0
    groups = [(frames_per_cycle_by_dlc, fd), (classical_on_fd or {}, False)]
    for table, is_fd in groups:
        for n_bytes, count in table.items():
            if not isinstance(count, int) or count < 0:
                raise ValueError(f"frame count for {n_bytes} bytes must be an int >= 0")
            if is_fd:
                nb, db = fd_frame_bits(n_bytes, brs=brs, worst_case=worst_case)
            else:
                nb, db = classical_frame_bits(n_bytes, worst_case), 0
            frames += count
            nominal_bits += count * nb
            data_bits += count * db
            cycle_time += count * frame_time_s(n_bytes, nominal_bitrate,
                                               data_bitrate if is_fd else None, is_fd,
                                               worst_case)
    return {
        "frames_per_s": frames * control_rate_hz,
        "bits_per_s": (nominal_bits + data_bits) * control_rate_hz,
        "nominal_bits_per_s": nominal_bits * control_rate_hz,
        "data_bits_per_s": data_bits * control_rate_hz,
        "utilisation": cycle_time * control_rate_hz,
        "cycle_time_s": cycle_time,
        "control_rate_hz": control_rate_hz,
        "nominal_bitrate": nominal_bitrate,
        "data_bitrate": data_bitrate if fd else None,
        "fd": fd,
    }


def max_control_rate_hz(load: Mapping, limit: float = DEFAULT_LIMIT) -> float:
    """Highest control rate at which the traffic of ``load`` stays within ``limit``."""
    return limit / load["cycle_time_s"]


def min_data_bitrate(load: Mapping, limit: float = DEFAULT_LIMIT) -> float | None:
    """Lowest CAN-FD data bit rate at which the traffic of ``load`` fits within ``limit``.

    The nominal-rate part of every frame (arbitration, tail, classical frames) is kept as
    it is. Returns None when that part alone exceeds the limit (no data rate helps), and
    0.0 for traffic without data-phase bits that already fits.
    """
    rate = load["control_rate_hz"]
    nominal_time = load["nominal_bits_per_s"] / rate / load["nominal_bitrate"]
    budget = limit / rate - nominal_time
    data_bits = load["data_bits_per_s"] / rate
    if budget <= 0:
        return None
    return data_bits / budget


class BusFit(NamedTuple):
    """Verdict of :func:`check_fit`: ``ok`` and a one-line ``message``."""

    ok: bool
    message: str


def _rate(bps: float) -> str:
    return f"{bps / 1e6:.3g} Mbit/s" if bps >= 1e6 else f"{bps / 1e3:.3g} kbit/s"


def check_fit(load: Mapping, limit: float = DEFAULT_LIMIT) -> BusFit:
    """Say whether a :func:`bus_load` result fits within ``limit`` utilisation.

    Parameters
    ----------
    load : mapping
        Output of :func:`bus_load`.
    limit : float
        Largest acceptable utilisation (default 0.8: margin for retransmissions, jitter
        and other traffic).

    Returns
    -------
    BusFit
        ``ok`` and a one-line message with frames/s, bit/s, utilisation and, when it does
        not fit, the highest control rate that would and a pointer to CAN-FD (or to a
        faster data phase when already on CAN-FD).
    """
    if not 0 < limit <= 1:
        raise ValueError(f"limit must be in (0, 1], got {limit!r}")
    util = load["utilisation"]
    rate = load["control_rate_hz"]
    if load["fd"]:
        bus = f"CAN-FD {_rate(load['nominal_bitrate'])}"
        if load["data_bitrate"]:
            bus += f" / {_rate(load['data_bitrate'])} data"
    else:
        bus = f"classical CAN {_rate(load['nominal_bitrate'])}"
    head = (f"{bus} at {rate:g} Hz: {load['frames_per_s']:,.0f} frames/s, "
            f"{load['bits_per_s']:,.0f} bit/s, utilisation {util:.1%} (limit {limit:.0%})")
    ok = util <= limit
    if ok:
        return BusFit(True, f"{head}: fits")
    if load["fd"] and load["data_bitrate"]:
        need = min_data_bitrate(load, limit)
        hint = ("fewer frames per cycle (the nominal-rate phases alone exceed the limit)"
                if need is None else f"a data bit rate >= {_rate(need)}")
    elif load["fd"]:
        hint = "a bit-rate switch (BRS) to a faster data phase"
    else:
        hint = ("CAN-FD (one State_FD + one Command_FD frame per joint, see "
                "bus/can/apac/apac_can.dbc)")
    return BusFit(False, f"{head}: does not fit; needs a control rate <= "
                         f"{max_control_rate_hz(load, limit):,.0f} Hz or {hint}")
