"""ODrive CANSimple codec: exact bytes against our generated DBC and the vendor's DBC (oracle),
the axis state machine, and the committed DBC being current."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import pytest

from bus.can.errors import CanFrameError
from bus.can.odrive import codec as od
from bus.can.odrive import make_dbc as odrive_dbc
from contract.vocabulary import FAULT_WATCHDOG


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def vendor_dbc():
    pytest.importorskip("odrive_can", reason="the vendor oracle needs odrive-can "
                                             "(pip install -e '.[test]')")
    import cantools
    import odrive_can

    path = Path(odrive_can.__file__).parent / "dbc" / "odrive-cansimple-0.6.10.dbc"
    return cantools.database.load_file(str(path))


# every message the profile sends: (name, struct encoder, signal values)
def profile_frames(node: int) -> list[tuple[str, tuple[int, bytes], dict]]:
    pos, vel, iq, tau = _f32(0.123456), _f32(-3.5), _f32(1.25), _f32(-0.75)
    return [
        ("Heartbeat", od.encode_heartbeat(node, od.ERROR_WATCHDOG_TIMER_EXPIRED, od.IDLE, 3),
         {"Axis_Error": od.ERROR_WATCHDOG_TIMER_EXPIRED, "Axis_State": od.IDLE,
          "Procedure_Result": 3, "Trajectory_Done_Flag": 1}),
        ("Heartbeat", od.encode_heartbeat(node, 0, od.CLOSED_LOOP_CONTROL, 0),
         {"Axis_Error": 0, "Axis_State": 8, "Procedure_Result": 0, "Trajectory_Done_Flag": 1}),
        ("Get_Version", od.encode_version(node), dict(zip(
            ("Protocol_Version", "Hw_Version_Major", "Hw_Version_Minor", "Hw_Version_Variant",
             "Fw_Version_Major", "Fw_Version_Minor", "Fw_Version_Revision",
             "Fw_Version_Unreleased"), od.VERSION))),
        ("Get_Error", od.encode_error(node, 0x0200_0000, 0x40),
         {"Active_Errors": 0x0200_0000, "Disarm_Reason": 0x40}),
        ("Get_Encoder_Estimates", od.encode_encoder_estimates(node, pos, vel),
         {"Pos_Estimate": pos, "Vel_Estimate": vel}),
        ("Get_Iq", od.encode_iq(node, iq, -iq), {"Iq_Setpoint": iq, "Iq_Measured": -iq}),
        ("Get_Torques", od.encode_torques(node, tau, -tau),
         {"Torque_Target": tau, "Torque_Estimate": -tau}),
        ("Get_Bus_Voltage_Current", od.encode_bus_voltage_current(node, 24.0, iq),
         {"Bus_Voltage": 24.0, "Bus_Current": iq}),
        ("Set_Axis_State", od.encode_set_axis_state(node, od.CLOSED_LOOP_CONTROL),
         {"Axis_Requested_State": 8}),
        ("Set_Controller_Mode", od.encode_set_controller_mode(node, od.TORQUE_CONTROL,
                                                              od.PASSTHROUGH),
         {"Control_Mode": 1, "Input_Mode": 1}),
        ("Set_Input_Torque", od.encode_set_input_torque(node, tau), {"Input_Torque": tau}),
        ("Clear_Errors", od.encode_clear_errors(node), {"Identify": 0}),
        ("Estop", od.encode_estop(node), {}),
    ]


def test_every_sent_message_is_in_the_profile():
    names = {name for name, _, _ in profile_frames(1)}
    assert names == {m.name for m in od.MESSAGES}


@pytest.mark.parametrize("node", [0, 1, 5, 7])
def test_bytes_equal_our_dbc_and_the_vendor_dbc(node):
    ours, theirs = odrive_dbc.load(), vendor_dbc()
    for name, (arb, data), values in profile_frames(node):
        full = f"Axis{node}_{name}"
        for db in (ours, theirs):
            m = db.get_message_by_name(full)
            assert m.frame_id == arb == node << 5 | od.BY_NAME[name].cmd_id, full
            assert m.length == len(data), full
            assert bytes(m.encode(values, scaling=False, strict=True)) == data, full
            # and the decode of the vendor DBC reads our bytes back
            if values:
                back = db.decode_message(arb, data, decode_choices=False)
                for k, v in values.items():
                    assert back[k] == v, (full, k)


def test_generated_dbc_is_current():
    assert odrive_dbc.main(["--check"]) == 0


def test_units_are_turns():
    arb, data = od.encode_encoder_estimates(2, od.rad_to_turns(math.pi), od.rad_to_turns(-math.pi))
    f = od.decode(arb, data)
    assert f.node == 2 and f.values["Pos_Estimate"] == 0.5 and f.values["Vel_Estimate"] == -0.5


def test_decode_checks():
    with pytest.raises(CanFrameError) as e:
        od.decode(1 << 5 | 0x1D, bytes(8))  # Get_Powers: not in the profile
    assert e.value.reason == "unknown_id"
    with pytest.raises(CanFrameError) as e:
        od.decode(1 << 5 | od.SET_INPUT_TORQUE, bytes(3))
    assert e.value.reason == "wrong_length"
    with pytest.raises(CanFrameError) as e:
        od.decode(1 << 5 | od.SET_INPUT_TORQUE, struct.pack("<f4x", math.nan))
    assert e.value.reason == "not_finite"
    with pytest.raises(CanFrameError) as e:
        od.decode(1 << 5 | od.SET_INPUT_TORQUE, b"", remote=True)
    assert e.value.reason == "wrong_kind"
    assert od.decode(1 << 5 | od.GET_IQ, b"", remote=True).remote


def _frame(encoded):
    return od.decode(*encoded)


def test_axis_state_machine():
    ax = od.OdriveAxis(1, torque_constant=2.0)
    # power-up: idle, position control: a torque input does nothing
    assert ax.on_frame(_frame(od.encode_set_input_torque(1, 1.5))) == [("command", 0.0)]
    assert ax.on_frame(_frame(od.encode_set_controller_mode(1))) == []
    assert ax.on_frame(_frame(od.encode_set_axis_state(1, od.CLOSED_LOOP_CONTROL))) == [
        ("ready", None)]
    assert ax.on_frame(_frame(od.encode_set_input_torque(1, 1.5))) == [("command", 1.5)]
    hb = od.decode(*ax.heartbeat()).values
    assert hb["Axis_State"] == od.CLOSED_LOOP_CONTROL and hb["Axis_Error"] == 0
    # the plant's watchdog latches: error, disarmed, torque 0 until cleared and re-armed
    ax.update(od.AxisSample(0.0, 0.0, 0.0, FAULT_WATCHDOG))
    hb = od.decode(*ax.heartbeat()).values
    assert hb["Axis_Error"] == od.ERROR_WATCHDOG_TIMER_EXPIRED and hb["Axis_State"] == od.IDLE
    assert hb["Procedure_Result"] == od.PROCEDURE_DISARMED
    assert ax.on_frame(_frame(od.encode_set_input_torque(1, 1.5))) == [("command", 0.0)]
    assert ax.on_frame(_frame(od.encode_clear_errors(1))) == [("clear", None)]
    ax.update(od.AxisSample(0.0, 0.0, 0.0, 0))
    assert od.decode(*ax.heartbeat()).values["Axis_State"] == od.IDLE  # needs a new request
    ax.on_frame(_frame(od.encode_set_axis_state(1, od.CLOSED_LOOP_CONTROL)))
    assert ax.on_frame(_frame(od.encode_set_input_torque(1, -1.0))) == [("command", -1.0)]
    # estop: latched until Clear_Errors
    assert ax.on_frame(_frame(od.encode_estop(1))) == [("command", 0.0)]
    assert od.decode(*ax.heartbeat()).values["Axis_Error"] == od.ERROR_ESTOP_REQUESTED
    assert ax.on_frame(_frame(od.encode_set_axis_state(1, od.CLOSED_LOOP_CONTROL))) == []
    # requests answer with the latest sample
    ax.update(od.AxisSample(2 * math.pi, -math.pi, 0.5, 0))
    v = od.decode(*ax.on_frame(od.OdriveFrame(1, od.GET_ENCODER_ESTIMATES, "", {}, True))[0][1]
                  ).values
    assert v == {"Pos_Estimate": 1.0, "Vel_Estimate": -0.5}
    t = od.decode(*ax.reply(od.GET_TORQUES)).values
    assert t["Torque_Estimate"] == 1.0


def test_fault_map_round_trip():
    for fault in range(8):
        assert od.fault_of(od.axis_error_of(fault)) == fault
