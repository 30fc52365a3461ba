"""Tests of :mod:`bus.can.load`: frame lengths, load of the APAC traffic, fit messages."""

from __future__ import annotations

import pytest

from bus.can import load as bl
from bus.can import load_check as lc
from bus.can.apac import codec as cc

MBIT = 1_000_000


def test_classical_frame_bits_formula():
    assert bl.classical_frame_bits(8) == 135
    assert bl.classical_frame_bits(8, worst_case=False) == 111
    assert bl.classical_frame_bits(0) == 47 + 8  # floor(33 / 4) stuff bits
    for n in range(9):
        assert bl.classical_frame_bits(n) == 8 * n + 47 + (34 + 8 * n - 1) // 4
    for bad in (-1, 9, 64, 2.0):
        with pytest.raises(ValueError):
            bl.classical_frame_bits(bad)


def test_classical_1mbit_carries_7000_to_8000_8_byte_frames_per_second():
    per_s = 1 / bl.frame_time_s(8, MBIT)
    assert 7_000 < per_s < 8_000  # docs: roughly 7,000-8,000
    assert per_s == pytest.approx(7407.4, abs=0.1)


def test_fd_frame_bits():
    # nominal phase: 17 arbitration + 4 stuff + 13 tail = 34 bits
    # data phase: ESI+DLC 5, 8n, dynamic stuff, stuff count 4, CRC, fixed stuff bits
    assert bl.fd_frame_bits(20) == (34, 5 + 160 + ((22 + 160 - 1) // 4 - 4) + 4 + 21 + 7)
    assert bl.fd_frame_bits(20) == (34, 238)
    assert bl.fd_frame_bits(12) == (34, 5 + 96 + ((22 + 96 - 1) // 4 - 4) + 4 + 17 + 6)
    assert bl.fd_crc_bits(16) == 17 and bl.fd_crc_bits(20) == 21
    assert bl.fd_frame_bits(64, brs=False) == (34 + 678, 0)
    assert bl.fd_frame_bits(8, worst_case=False) == (30, 5 + 64 + 4 + 17 + 6)
    # an FD frame without BRS is longer than the classical frame with the same data
    assert sum(bl.fd_frame_bits(8, brs=False)) > bl.classical_frame_bits(8)
    with pytest.raises(ValueError):
        bl.fd_frame_bits(10)  # not a CAN-FD length
    # 64 bytes at 1/5 Mbit/s: 34 us + 135.6 us
    assert bl.frame_time_s(64, MBIT, 5 * MBIT, fd=True) == pytest.approx(169.6e-6)


def test_protocol_frames_match_the_dbc():
    db = cc.database()
    length = {m.name.split("_", 1)[1] if m.name.startswith("Node") else m.name: m.length
              for m in db.messages}
    classical = lc.apac_frames(6)
    assert classical["frames_per_cycle_by_dlc"] == {
        length["Get_Encoder_Estimates"]: 18, length["SYNC"]: 1}
    assert length["Get_Iq"] == length["Set_Input_Torque"] == 8
    fd = lc.apac_frames(6, fd=True)
    assert fd["frames_per_cycle_by_dlc"] == {length["State_FD"]: 6, length["Command_FD"]: 6}
    assert fd["classical_on_fd"] == {length["SYNC"]: 1}


def test_six_joints_three_classical_frames_at_1khz_do_not_fit_1mbit():
    load = bl.bus_load({8: 6 * 3}, 1000, MBIT)
    assert load["frames_per_s"] == 18_000
    assert load["bits_per_s"] == 18_000 * 135
    assert load["utilisation"] == pytest.approx(2.43)
    verdict = bl.check_fit(load)
    assert not verdict.ok
    assert "CAN-FD" in verdict.message and "\n" not in verdict.message
    assert "18,000 frames/s" in verdict.message and "243.0%" in verdict.message
    # with SYNC, as the protocol sends it
    full = bl.bus_load(control_rate_hz=1000, nominal_bitrate=MBIT, **lc.apac_frames(6))
    assert full["frames_per_s"] == 19_000 and not bl.check_fit(full).ok
    assert bl.max_control_rate_hz(full) == pytest.approx(0.8 / (18 * 135e-6 + 95e-6))


def test_fd_packing_at_1_5_mbit():
    """One State_FD + one Command_FD per joint + classical SYNC, 6 joints at 1 kHz.

    At 1 Mbit/s nominal the 34 nominal-rate bits of each FD frame dominate: 12 frames take
    408 us per cycle before any data bit. Worst case the cycle needs 972 us: below
    saturation, but above the default 80 % limit; 8 Mbit/s in the data phase fits.
    """
    fd = lc.apac_frames(6, fd=True)
    load = bl.bus_load(control_rate_hz=1000, nominal_bitrate=MBIT, data_bitrate=5 * MBIT, **fd)
    assert load["frames_per_s"] == 13_000
    expected = 6 * (34e-6 + 238 / 5e6) + 6 * (34e-6 + 153 / 5e6) + 95e-6
    assert load["cycle_time_s"] == pytest.approx(expected)
    assert load["utilisation"] == pytest.approx(0.9722, abs=1e-4)
    assert bl.check_fit(load, limit=1.0).ok  # fits the bus, no margin
    verdict = bl.check_fit(load)  # default limit 0.8
    assert not verdict.ok and "data bit rate >= 7.9 Mbit/s" in verdict.message
    assert bl.min_data_bitrate(load) == pytest.approx(2346 / (800e-6 - 503e-6))
    faster = bl.bus_load(control_rate_hz=1000, nominal_bitrate=MBIT, data_bitrate=8 * MBIT, **fd)
    assert bl.check_fit(faster).ok and faster["utilisation"] == pytest.approx(0.796, abs=1e-3)
    # FD cuts the bus time of the classical protocol by a factor of 2.6
    classical = bl.bus_load(control_rate_hz=1000, nominal_bitrate=MBIT, **lc.apac_frames(6))
    assert classical["utilisation"] / load["utilisation"] > 2.5
    # the same traffic at 800 Hz fits 1/5 Mbit/s with the default limit
    slower = bl.bus_load(control_rate_hz=800, nominal_bitrate=MBIT, data_bitrate=5 * MBIT, **fd)
    assert bl.check_fit(slower).ok


def test_fit_messages():
    ok = bl.check_fit(bl.bus_load({8: 1}, 100, MBIT))
    assert ok.ok and ok.message.endswith(": fits") and "1.4%" in ok.message
    no_brs = bl.bus_load({20: 6, 12: 6}, 1000, MBIT, fd=True)
    assert "bit-rate switch" in bl.check_fit(no_brs).message
    slow_nominal = bl.bus_load({20: 6, 12: 6}, 1000, 500_000, data_bitrate=8 * MBIT, fd=True)
    assert bl.min_data_bitrate(slow_nominal) is None
    assert "nominal-rate phases alone" in bl.check_fit(slow_nominal).message
    with pytest.raises(ValueError):
        bl.check_fit(ok and bl.bus_load({8: 1}, 100, MBIT), limit=0)
    with pytest.raises(ValueError):
        bl.bus_load({8: 1}, 0, MBIT)
    with pytest.raises(ValueError):
        bl.bus_load({8: -1}, 100, MBIT)
