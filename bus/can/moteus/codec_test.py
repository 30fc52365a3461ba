"""moteus multiplex codec: our frames against the moteus library's (oracle), scalings, the
emulated servo's modes and its reply."""

from __future__ import annotations

import math

import pytest

from bus.can.errors import CanFrameError
from bus.can.moteus import codec as mt
from contract.vocabulary import FAULT_WATCHDOG


def test_ids():
    assert mt.command_id(5) == 0x8005 and mt.command_id(5, reply=False) == 0x0005
    assert mt.split_id(0x0500) == (0, 5, 0, False)
    assert mt.split_id(mt.command_id(3, 0, True, 0x12)) == (0x12, 0, 3, True)


def test_frames_equal_the_moteus_library():
    moteus = pytest.importorskip("moteus", reason="needs moteus (pip install -e '.[test]')")
    c = moteus.Controller(id=1)
    lib = c.make_current(q_A=2.5, d_A=0.0, query=False).data
    assert mt.pad(lib) == mt.current_dq(2.5, 0.0, query=None)
    lib = c.make_position(position=None, velocity=None, feedforward_torque=-1.5,
                          kp_scale=0.0, kd_scale=0.0, query=False).data
    assert mt.pad(lib) == mt.position_torque(-1.5, query=None)
    assert mt.pad(c.make_stop().data) == mt.stop()
    # the library reads our reply
    servo = mt.MoteusServo(1, 2.0)
    servo.sample = mt.ServoSample(math.pi, -2 * math.pi, 0.25, 0)
    reply = moteus.protocol.parse_registers(servo.reply(
        {mt.MODE: mt.INT8, mt.POSITION: mt.F32, mt.VELOCITY: mt.F32, mt.TORQUE: mt.INT16,
         mt.Q_CURRENT: mt.INT32, mt.VOLTAGE: mt.INT8, mt.TEMPERATURE: mt.INT8,
         mt.FAULT: mt.INT8})).response
    R = moteus.Register
    assert reply[R.POSITION] == 0.5 and reply[R.VELOCITY] == -1.0
    assert reply[R.TORQUE] == pytest.approx(0.5) and reply[R.Q_CURRENT] == pytest.approx(0.25)
    assert reply[R.VOLTAGE] == 24.0 and reply[R.MODE] == 0 and reply[R.FAULT] == 0


@pytest.mark.parametrize("reg, res, value, raw", [
    (mt.POSITION, mt.INT16, 0.5, 5000), (mt.VELOCITY, mt.INT16, -1.0, -4000),
    (mt.TORQUE, mt.INT8, 1.0, 2), (mt.Q_CURRENT, mt.INT32, 0.25, 250),
    (mt.VOLTAGE, mt.INT16, 24.0, 240), (mt.COMMAND_TIMEOUT, mt.INT16, 0.1, 100),
])
def test_scalings(reg, res, value, raw):
    packed = mt.pack_value(reg, res, value)
    assert int.from_bytes(packed, "little", signed=True) == raw
    assert mt.unpack_value(reg, res, packed) == pytest.approx(value)


def test_nan_and_saturation():
    assert math.isnan(mt.unpack_value(mt.POSITION, mt.INT16, mt.pack_value(mt.POSITION, mt.INT16,
                                                                            math.nan)))
    assert mt.unpack_value(mt.TORQUE, mt.INT8, mt.pack_value(mt.TORQUE, mt.INT8, 1e9)) == 63.5
    assert mt.unpack_value(mt.TORQUE, mt.F32, mt.pack_value(mt.TORQUE, mt.F32, 1e300)) == math.inf


def test_servo_modes_and_timeout():
    s = mt.MoteusServo(1, 2.0)
    p = mt.parse(mt.position_torque(1.5))
    assert s.on_writes(p.writes) == [("command", ("torque", 1.5))]
    assert p.reads == mt.AGENT_QUERY
    assert s.on_writes(mt.parse(mt.current_dq(-2.0)).writes) == [("command", ("current", -2.0))]
    assert s.on_writes(mt.parse(mt.voltage_dq(3.0)).writes) == [("command", ("voltage", 3.0))]
    s.sample = mt.ServoSample(0, 0, 0, FAULT_WATCHDOG)
    assert mt.parse(s.reply({mt.MODE: mt.INT8})).replies[mt.MODE] == mt.TIMEOUT
    s.on_writes(mt.parse(mt.position_torque(1.0)).writes)  # ignored while latched
    assert s.register(mt.MODE) == mt.TIMEOUT
    assert s.on_writes(mt.parse(mt.stop()).writes)[0] == ("clear", None)
    s.sample = mt.ServoSample()
    assert s.register(mt.MODE) == mt.STOPPED
    with pytest.raises(CanFrameError) as e:
        s.on_writes({mt.MODE: 5.0})
    assert e.value.reason == "out_of_range"
    with pytest.raises(CanFrameError):
        mt.parse(bytes([0x0D]))  # truncated


def test_agent_frames_fit_24_bytes():
    assert mt.frames_sizes() == {"command": 24, "reply": 20}
